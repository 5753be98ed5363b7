"""THÖR-MAGNI Scenario 5: segmentation, units, goals and the held-out split."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from legibml.datasets import (
    TrajectoryDataset,
    load_dataset,
    load_recordings,
    load_thor_magni,
    shared_datasets_dir,
    shipped_datasets_dir,
)
from legibml.datasets.thor_magni import (
    GOAL_RADIUS_M,
    GOALS_DAY,
    HELD_OUT_HELMETS,
    MAX_STEP_M,
    MAX_TIME_STEP_S,
    MIN_PATH_LENGTH_M,
    contiguous_pieces,
    recording_day,
)
from legibml.errors import ConfigError

SHIPPED = shipped_datasets_dir() / "thor-magni"
HELMETS = {"Helmet_1", "Helmet_3", "Helmet_6", "Helmet_8", "Helmet_9", "Helmet_10"}


@pytest.fixture(scope="module")
def dataset() -> TrajectoryDataset:
    return load_dataset("thor-magni")


def test_counts(dataset: TrajectoryDataset) -> None:
    assert len(dataset) == 140
    assert len(dataset.split("train")) == 108
    assert len(dataset.split("test")) == 32
    assert Counter(t.goal for t in dataset) == {"1": 26, "2": 29, "3": 32, "4": 6, "5": 11, "6": 14, "7": 22}
    assert Counter(t.group for t in dataset) == {
        "Helmet_3": 39,
        "Helmet_8": 39,
        "Helmet_10": 25,
        "Helmet_1": 20,
        "Helmet_9": 12,
        "Helmet_6": 5,
    }
    assert all(len(t) == 20 for t in dataset)


def test_units_are_metres(dataset: TrajectoryDataset) -> None:
    positions = np.concatenate([t.positions for t in dataset])
    extent = positions.max(axis=0) - positions.min(axis=0)
    assert dataset.dim == 2
    assert 5.0 < extent.min() and extent.max() < 15.0
    np.testing.assert_allclose(dataset.goals["1"], [6.064, 1.589])
    np.testing.assert_allclose(dataset.goals["5"], [-4.339, -1.001])
    assert dataset.goal_ids == ("1", "2", "3", "4", "5", "6", "7")
    speeds = np.concatenate([np.linalg.norm(np.diff(t.positions, axis=0), axis=1) / np.diff(t.t) for t in dataset])
    assert speeds.max() < 2.0


def test_segments_are_goal_directed(dataset: TrajectoryDataset) -> None:
    goals = dataset.goal_positions()
    for trajectory in dataset:
        distances = np.linalg.norm(goals - trajectory.positions[-1], axis=1)
        assert distances.min() <= GOAL_RADIUS_M
        assert dataset.goal_ids[int(distances.argmin())] == trajectory.goal
        assert trajectory.path_length > MIN_PATH_LENGTH_M


def test_no_segment_spans_a_jump_or_a_time_skip(dataset: TrajectoryDataset) -> None:
    for trajectory in dataset:
        assert np.linalg.norm(np.diff(trajectory.positions, axis=0), axis=1).max() <= MAX_STEP_M
        assert (np.diff(trajectory.t) > 0).all() and np.diff(trajectory.t).max() <= MAX_TIME_STEP_S


def test_split_is_by_helmet_deterministic_and_disjoint(dataset: TrajectoryDataset) -> None:
    train, test = dataset.split("train"), dataset.split("test")
    assert {t.group for t in test} == HELD_OUT_HELMETS == {"Helmet_1", "Helmet_9"}
    assert {t.group for t in train} == HELMETS - HELD_OUT_HELMETS
    assert {t.id for t in train} | {t.id for t in test} == {t.id for t in dataset}
    assert {t.goal for t in test} == set(dataset.goal_ids)
    assert load_dataset("thor-magni", "test") == test
    assert load_dataset("thor-magni", "all") == dataset == load_dataset("thor-magni", None)


def test_shipped_copy_equals_the_shared_source() -> None:
    source = shared_datasets_dir() / "thor-magni"
    if not source.is_dir():
        pytest.skip(f"{source} is absent")
    for name in ("Scenario_5.csv", "goals_positions.csv", "offsets.json", "LICENSE"):
        assert (SHIPPED / name).read_bytes() == (source / name).read_bytes()


def test_contiguous_pieces_cut_at_jumps_time_skips_and_clock_restarts() -> None:
    t = np.array([0.0, 0.4, 0.8, 1.2, 2.4, 2.8, 0.0, 0.4, 0.8])
    x = np.array([0.0, 0.3, 0.6, 1.7, 1.8, 2.0, 5.0, 5.2, 5.4])
    xy = np.stack([x, np.zeros_like(x)], axis=1)
    pieces = contiguous_pieces(t, xy)
    assert [(p.start, p.stop) for p in pieces] == [(0, 3), (3, 4), (4, 6), (6, 9)]


def _write_tracklets(folder: Path, rows: list[str]) -> Path:
    folder.mkdir(exist_ok=True)
    (folder / "Scenario_5.csv").write_text("Time,x,y,z,ag_id,tracklet_id\n" + "".join(f"{r}\n" for r in rows))
    (folder / "goals_positions.csv").write_text("day,goal,x,y\n1205,1,0,0\n3009,1,3000,0\n3009,2,0,3000\n")
    return folder


def test_a_tracklet_with_a_jump_becomes_separate_segments(tmp_path: Path) -> None:
    walk = [f"{0.4 * i:.1f},{0.5 * i},0,1.7,Helmet_2,7.0" for i in range(7)]
    jump = [f"{2.8 + 0.4 * i:.1f},0,{0.5 * i},1.7,Helmet_2,7.0" for i in range(7)]
    dataset = load_thor_magni(_write_tracklets(tmp_path, walk + jump))
    assert [(t.id, t.goal, len(t)) for t in dataset] == [("tracklet-7.0", "1", 7), ("tracklet-7.1", "2", 7)]
    np.testing.assert_allclose(dataset.goals["2"], [0.0, 3.0])


def test_short_or_far_pieces_are_dropped(tmp_path: Path) -> None:
    short = [f"{0.4 * i:.1f},{2.0 + 0.3 * i},0,1.7,H,1" for i in range(4)]
    far = [f"{0.4 * i:.1f},{-5.0 + 0.5 * i},0,1.7,H,2" for i in range(6)]
    assert len(load_thor_magni(_write_tracklets(tmp_path, short + far))) == 0


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        (["0.0,0,0,1.7,H,1", "0.4,zero,0,1.7,H,1"], "Scenario_5.csv: row 3, column x: not a number: 'zero'"),
        (["0.0,0,0,1.7,H,1", "0.4,0,0,1.7,H,1.5"], "Scenario_5.csv: row 3, column tracklet_id: not a whole number"),
        (["0.0,0,0,1.7,H,1", "0.4,0,0,1.7,G,1"], "Scenario_5.csv: row 3, column ag_id: tracklet 1 has helmet 'G'"),
    ],
)
def test_bad_tracklets_name_file_and_row(tmp_path: Path, rows: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_thor_magni(_write_tracklets(tmp_path, rows))


def test_goals_of_day_3009_are_required(tmp_path: Path) -> None:
    folder = _write_tracklets(tmp_path, ["0.0,0,0,1.7,H,1", "0.4,0,0,1.7,H,1"])
    (folder / "goals_positions.csv").write_text("day,goal,x,y\n1205,1,0,0\n")
    with pytest.raises(ConfigError, match=re.escape("goals_positions.csv: column day: no goals of day 3009")):
        load_thor_magni(folder)


def test_the_recording_day_comes_from_the_map_name_and_picks_that_days_goals(tmp_path: Path) -> None:
    folder = tmp_path / "day1205"
    folder.mkdir()
    walk = "".join(f"{0.4 * i:.1f},{2.25 - 0.25 * i},0,1.7,Helmet_2,1205_map.png,4\n" for i in range(10))
    tracklets = folder / "Scenario_2.csv"
    tracklets.write_text("Time,x,y,z,ag_id,map_name,tracklet_id\n" + walk)
    (folder / "goals_positions.csv").write_text("day,goal,x,y\n1205,1,0,0\n1205,2,5000,0\n3009,1,3000,0\n")
    assert recording_day(tracklets) == 1205
    dataset = load_thor_magni(tracklets)
    assert list(dataset.goals) == ["1", "2"] and [t.goal for t in dataset] == ["1"]
    np.testing.assert_allclose(dataset.goals["2"], [5.0, 0.0])
    data, note = load_recordings(tracklets, format="thor-magni")
    assert len(data) == 1 and "(day 1205, millimetres to metres)" in note
    assert recording_day(_write_tracklets(tmp_path / "plain", ["0.0,0,0,1.7,H,1"])) == GOALS_DAY  # no map_name
    assert recording_day(SHIPPED) == 3009


@pytest.mark.parametrize(
    ("maps", "message"),
    [
        (["1205_map.png", "1305_map.png"], "row 3, column map_name: map '1305_map.png' here and '1205_map.png' in row 2"),
        (["lab.png", "lab.png"], "row 2, column map_name: expected a map name that starts with the recording day"),
    ],
)
def test_bad_map_names_name_file_and_row(tmp_path: Path, maps: list[str], message: str) -> None:
    folder = _write_tracklets(tmp_path, [])
    (folder / "Scenario_5.csv").write_text("Time,x,y,ag_id,map_name,tracklet_id\n"
                                           + "".join(f"{0.4 * i},0,0,H,{m},1\n" for i, m in enumerate(maps)))
    with pytest.raises(ConfigError, match=re.escape(f"Scenario_5.csv: {message}")):
        load_thor_magni(folder)


def test_missing_column(tmp_path: Path) -> None:
    folder = _write_tracklets(tmp_path, [])
    (folder / "Scenario_5.csv").write_text("Time,x,y,ag_id\n0.0,0,0,H\n")
    with pytest.raises(ConfigError, match=re.escape("Scenario_5.csv: header: missing column 'tracklet_id'")):
        load_thor_magni(folder)
