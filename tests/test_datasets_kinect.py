"""Kinect reaching: the take reaches, their goals, units and the valid split."""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from legibml.datasets import TrajectoryDataset, load_dataset, load_kinect, shared_datasets_dir
from legibml.datasets.kinect import SAMPLE_RATE_HZ, TAKE_ACTIONS
from legibml.errors import ConfigError

REAL_FILE = shared_datasets_dir() / "kinect-reaching" / "actor_a.csv"
HEADER = "split,segment,action,sample,x,y,z\n"


@pytest.fixture(scope="module")
def real() -> TrajectoryDataset:
    if not REAL_FILE.is_file():
        pytest.skip(f"{REAL_FILE} is absent (the Kinect data are not shipped)")
    return load_kinect(REAL_FILE)


def test_real_counts(real: TrajectoryDataset) -> None:
    assert len(real) == 297
    assert len(real.split("train")) == 260
    assert len(real.split("test")) == 37
    assert real.goal_ids == ("card", "red-sharpie", "baymax-card", "scissors", "glue-stick", "black-sharpie")
    assert Counter(t.goal for t in real) == {
        "card": 50,
        "red-sharpie": 50,
        "scissors": 50,
        "baymax-card": 49,
        "glue-stick": 49,
        "black-sharpie": 49,
    }
    assert Counter(t.goal for t in real.split("test")) == {
        "card": 8,
        "scissors": 8,
        "baymax-card": 6,
        "glue-stick": 6,
        "red-sharpie": 5,
        "black-sharpie": 4,
    }


def test_real_units_are_metres_and_seconds(real: TrajectoryDataset) -> None:
    positions = np.concatenate([t.positions for t in real])
    assert real.dim == 3
    assert np.ptp(positions, axis=0).max() < 1.0
    assert 0.4 < positions[:, 2].min() and positions[:, 2].max() < 1.0
    for trajectory in real:
        np.testing.assert_allclose(np.diff(trajectory.t), 1.0 / SAMPLE_RATE_HZ)
        assert trajectory.t[0] == 0.0
        assert np.linalg.norm(np.diff(trajectory.positions, axis=0), axis=1).max() < 0.05


def test_real_goals_are_the_mean_training_end_points(real: TrajectoryDataset) -> None:
    train = real.split("train")
    for goal in real.goal_ids:
        ends = np.array([t.positions[-1] for t in train if t.goal == goal])
        np.testing.assert_allclose(real.goals[goal], ends.mean(axis=0))
    for trajectory in real:
        assert np.linalg.norm(trajectory.positions[-1] - real.goals[trajectory.goal]) < 0.07


def test_real_split_is_the_files_own(real: TrajectoryDataset) -> None:
    train, test = real.split("train"), real.split("test")
    assert all(t.group.startswith("train/train-") for t in train)
    assert all(t.group.startswith("valid/valid-") for t in test)
    assert not {t.group for t in train} & {t.group for t in test}
    assert load_dataset("kinect", "test", root=REAL_FILE) == test


def _segment(split: str, segment: str, action: int, end: tuple[float, float, float], n: int = 5) -> str:
    start = np.array([-9.0, -6.0, 77.0])
    points = start + np.linspace(0.0, 1.0, n)[:, None] * (np.array(end) - start)
    return "".join(f"{split},{segment},{action},{i},{x},{y},{z}\n" for i, (x, y, z) in enumerate(points))


def _synthetic() -> str:
    text = HEADER
    for k, action in enumerate(TAKE_ACTIONS):
        for j, offset in enumerate((-1.0, 1.0)):
            text += _segment("train", f"train-{k}{j}", action, (10.0 * k + offset, 0.0, 60.0))
    text += _segment("train", "train-put", 11, (0.0, 0.0, 0.0))
    return text + _segment("valid", "valid-0", 4, (30.0, 0.0, 60.0), n=3)


def test_conversion_of_a_synthetic_file(tmp_path: Path) -> None:
    path = tmp_path / "actor_a.csv"
    path.write_text(_synthetic())
    dataset = load_kinect(path)
    assert len(dataset) == 13
    assert [t.id for t in dataset.split("test")] == ["valid-0"]
    assert dataset.test_groups == {"valid/valid-0"}
    np.testing.assert_allclose(dataset.goals["scissors"], [0.30, 0.0, 0.60])
    np.testing.assert_allclose(dataset.goals["card"], [0.0, 0.0, 0.60])
    valid = dataset.split("test").trajectories[0]
    assert valid.goal == "scissors" and valid.group == "valid/valid-0"
    np.testing.assert_allclose(valid.t, [0.0, 0.05, 0.10])
    np.testing.assert_allclose(valid.positions[0], [-0.09, -0.06, 0.77])


SECOND_ROW = "train,train-00,0,1,"
BAD_FILES: dict[str, tuple[Callable[[str], str], str]] = {
    "missing column": (lambda s: s.replace("split,", "part,", 1), "actor_a.csv: header: missing column 'split'"),
    "unknown split": (
        lambda s: s.replace(SECOND_ROW, "test,train-00,0,1,", 1),
        "actor_a.csv: row 3, column split: unknown split 'test'",
    ),
    "split changes": (
        lambda s: s.replace(SECOND_ROW, "valid,train-00,0,1,", 1),
        "actor_a.csv: row 3, column split: split 'valid' of segment 'train-00' differs from 'train' in row 2",
    ),
    "action changes": (
        lambda s: s.replace(SECOND_ROW, "train,train-00,2,1,", 1),
        "actor_a.csv: row 3, column action: action 2 of segment 'train-00' differs from 0 in row 2",
    ),
    "action out of range": (
        lambda s: s.replace(SECOND_ROW, "train,train-00,12,1,", 1),
        "actor_a.csv: row 3, column action: action 12 out of range",
    ),
    "sample repeats": (
        lambda s: s.replace(SECOND_ROW, "train,train-00,0,0,", 1),
        "actor_a.csv: row 3, column sample: sample 0 of segment 'train-00' does not follow 0",
    ),
    "not a number": (
        lambda s: s.replace(SECOND_ROW + "-", SECOND_ROW + "x", 1),
        "actor_a.csv: row 3, column x: not a number",
    ),
    "fractional sample": (
        lambda s: s.replace(SECOND_ROW, "train,train-00,0,1.5,", 1),
        "actor_a.csv: row 3, column sample: not a whole number",
    ),
    "no training reach": (
        lambda s: s.replace("train,train-5", "valid,valid-5"),
        "actor_a.csv: column action: no training reach of action 9 (black-sharpie)",
    ),
    "one sample": (
        lambda s: s + "train,lonely,0,0,1,1,1\n",
        "actor_a.csv: row 70, column segment: segment 'lonely' has 1 sample",
    ),
}


@pytest.mark.parametrize("case", list(BAD_FILES), ids=list(BAD_FILES))
def test_bad_file_names_file_and_row(tmp_path: Path, case: str) -> None:
    edit, message = BAD_FILES[case]
    path = tmp_path / "actor_a.csv"
    path.write_text(edit(_synthetic()))
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_kinect(path)
