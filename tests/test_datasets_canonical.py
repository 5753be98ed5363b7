"""The canonical trajectory CSV: round trips and clear errors for bad files."""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legibml.datasets import (
    Trajectory,
    TrajectoryDataset,
    load_dataset,
    read_canonical,
    shipped_datasets_dir,
    write_canonical,
)
from legibml.errors import ConfigError

GOALS_2D = "goal,x,y\ng1,0.0,1.0\ng2,1.0,0.0\n"
GOALS_3D = "goal,x,y,z\ng1,0.0,1.0,0.5\ng2,1.0,0.0,0.5\n"


def _dataset(dim: int) -> TrajectoryDataset:
    rng = np.random.default_rng(dim)
    goals = {"g1": rng.normal(size=dim), "goal 2": rng.normal(size=dim)}
    trajectories = tuple(
        Trajectory(
            id=f"{i:03d}",
            t=np.cumsum(rng.uniform(0.01, 1.0, size=n)),
            positions=rng.normal(scale=3.0, size=(n, dim)),
            goal=("g1", "goal 2")[i % 2],
            group=f"subject-{i // 2}",
        )
        for i, n in enumerate((2, 5, 17))
    )
    return TrajectoryDataset(
        "toy", trajectories, goals, frame="test frame", source="<memory>", test_groups={"subject-1"}
    )


def _write(tmp_path: Path, trajectories: str, goals: str = GOALS_2D) -> tuple[Path, Path]:
    trajectories_csv, goals_csv = tmp_path / "traj.csv", tmp_path / "goals.csv"
    trajectories_csv.write_text(trajectories)
    goals_csv.write_text(goals)
    return trajectories_csv, goals_csv


@pytest.mark.parametrize("dim", [2, 3])
def test_round_trip(tmp_path: Path, dim: int) -> None:
    dataset = _dataset(dim)
    write_canonical(dataset, tmp_path / "out" / "traj.csv", tmp_path / "out" / "goals.csv")
    back = read_canonical(
        tmp_path / "out" / "traj.csv",
        tmp_path / "out" / "goals.csv",
        name="toy",
        frame="test frame",
        test_groups={"subject-1"},
    )
    assert back == dataset
    assert back.dim == dim
    assert [t.id for t in back.split("test")] == ["002"]
    assert back.source == str(tmp_path / "out" / "traj.csv")


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=25, deadline=None)
@given(
    dim=st.sampled_from([2, 3]),
    lengths=st.lists(st.integers(min_value=2, max_value=6), min_size=1, max_size=4),
    data=st.data(),
)
def test_round_trip_is_exact_for_any_floats(dim: int, lengths: list[int], data: st.DataObject) -> None:
    trajectories = []
    for i, n in enumerate(lengths):
        steps = data.draw(st.lists(st.floats(min_value=1e-3, max_value=1e3), min_size=n, max_size=n))
        coords = data.draw(st.lists(finite, min_size=n * dim, max_size=n * dim))
        trajectories.append(
            Trajectory(str(i), np.cumsum(steps), np.reshape(coords, (n, dim)), goal="g", group=str(i % 2))
        )
    goal = np.array(data.draw(st.lists(finite, min_size=dim, max_size=dim)))
    dataset = TrajectoryDataset("d", tuple(trajectories), {"g": goal}, frame="f", source="<memory>")
    with tempfile.TemporaryDirectory() as folder:
        write_canonical(dataset, Path(folder) / "t.csv", Path(folder) / "g.csv")
        assert read_canonical(Path(folder) / "t.csv", Path(folder) / "g.csv", name="d", frame="f") == dataset


def test_without_group_column_each_trajectory_is_its_own_group(tmp_path: Path) -> None:
    paths = _write(tmp_path, "trajectory_id,t,x,y,goal\n007,0,0,0,g1\n007,1,0,1,g1\nb,0,1,1,g2\nb,0.5,1,0,g2\n")
    dataset = read_canonical(*paths)
    assert [(t.id, t.group) for t in dataset] == [("007", "007"), ("b", "b")]
    assert dataset.name == "traj"
    np.testing.assert_array_equal(dataset.trajectories[0].positions, [[0.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(dataset.goals["g2"], [1.0, 0.0])


def test_blank_lines_at_the_end_are_ignored(tmp_path: Path) -> None:
    paths = _write(tmp_path, "trajectory_id,t,x,y,goal\na,0,0,0,g1\na,1,0,1,g1\n\n\n", GOALS_2D + "\n")
    assert len(read_canonical(*paths)) == 1


def test_rows_of_a_trajectory_need_not_be_adjacent(tmp_path: Path) -> None:
    paths = _write(tmp_path, "trajectory_id,t,x,y,goal\na,0,0,0,g1\nb,0,5,5,g2\na,1,0,1,g1\nb,1,5,6,g2\n")
    dataset = read_canonical(*paths)
    np.testing.assert_array_equal(dataset.trajectories[0].t, [0.0, 1.0])
    np.testing.assert_array_equal(dataset.trajectories[1].positions, [[5.0, 5.0], [5.0, 6.0]])


def test_shipped_thor_magni_canonical_copy_is_up_to_date() -> None:
    folder = shipped_datasets_dir() / "thor-magni" / "canonical"
    dataset = load_dataset("thor-magni")
    shipped = read_canonical(
        folder / "trajectories.csv",
        folder / "goals.csv",
        name=dataset.name,
        frame=dataset.frame,
        test_groups=dataset.test_groups,
    )
    assert shipped == dataset


HEADER = "trajectory_id,t,x,y,goal\n"
BAD_TRAJECTORIES = {
    "missing column": ("trajectory_id,x,y,goal\na,0,0,g1\n", GOALS_2D, "traj.csv: header: missing column 't'"),
    "unexpected column": (
        "trajectory_id,t,x,y,goal,speed\na,0,0,0,g1,1\n",
        GOALS_2D,
        "traj.csv: header: unexpected column 'speed'",
    ),
    "repeated column": (
        "trajectory_id,t,x,x,y,goal\na,0,0,0,0,g1\n",
        GOALS_2D,
        "traj.csv: header: column 'x' appears more than once",
    ),
    "not a number": (HEADER + "a,0,0,0,g1\na,1,abc,0,g1\n", GOALS_2D, "traj.csv: row 3, column x: not a number: 'abc'"),
    "NaN": (HEADER + "a,0,0,0,g1\na,1,0,nan,g1\n", GOALS_2D, "traj.csv: row 3, column y: not a finite number: 'nan'"),
    "empty value": (HEADER + "a,,0,0,g1\na,1,0,0,g1\n", GOALS_2D, "traj.csv: row 2, column t: missing value"),
    "empty id": (HEADER + "a,0,0,0,g1\n,1,0,0,g1\n", GOALS_2D, "traj.csv: row 3, column trajectory_id: missing value"),
    "time repeats": (
        HEADER + "a,0,0,0,g1\na,1,0,1,g1\na,1,0,2,g1\n",
        GOALS_2D,
        "traj.csv: row 4, column t: time 1.0 s of trajectory 'a' does not increase",
    ),
    "time goes back": (
        HEADER + "a,0,0,0,g1\na,2,0,1,g1\na,1.5,0,2,g1\n",
        GOALS_2D,
        "traj.csv: row 4, column t: time 1.5 s of trajectory 'a' does not increase",
    ),
    "unknown goal": (
        HEADER + "a,0,0,0,g1\na,1,0,1,g1\nb,0,0,0,g9\nb,1,0,1,g9\n",
        GOALS_2D,
        "traj.csv: row 4, column goal: unknown goal 'g9' (goals in goals.csv: 'g1', 'g2')",
    ),
    "one sample": (
        HEADER + "a,0,0,0,g1\na,1,0,1,g1\nb,0,0,0,g2\n",
        GOALS_2D,
        "traj.csv: row 4, column trajectory_id: trajectory 'b' has 1 sample (at least 2 needed)",
    ),
    "goal changes": (
        HEADER + "a,0,0,0,g1\na,1,0,1,g1\na,2,0,2,g2\n",
        GOALS_2D,
        "traj.csv: row 4, column goal: goal 'g2' of trajectory 'a' differs from 'g1' in row 2",
    ),
    "group changes": (
        "trajectory_id,t,x,y,goal,group\na,0,0,0,g1,s1\na,1,0,1,g1,s2\n",
        GOALS_2D,
        "traj.csv: row 3, column group: group 's2' of trajectory 'a' differs from 's1' in row 2",
    ),
    "z in trajectories only": (
        "trajectory_id,t,x,y,z,goal\na,0,0,0,0,g1\na,1,0,1,0,g1\n",
        GOALS_2D,
        "traj.csv: header: has column 'z' but the goals file goals.csv is 2-D",
    ),
    "z in goals only": (
        HEADER + "a,0,0,0,g1\na,1,0,1,g1\n",
        GOALS_3D,
        "traj.csv: header: has no column 'z' but the goals file goals.csv is 3-D",
    ),
    "some rows without z": (
        "trajectory_id,t,x,y,z,goal\na,0,0,0,0,g1\na,1,0,1,,g1\n",
        GOALS_3D,
        "traj.csv: row 3, column z: missing value",
    ),
    "blank row": (HEADER + "a,0,0,0,g1\n\na,1,0,1,g1\n", GOALS_2D, "traj.csv: row 3: empty row"),
    "extra field": (HEADER + "a,0,0,0,g1\na,1,0,1,g1\na,2,0,2,g1,oops\n", GOALS_2D, "traj.csv: row 4: 6 fields, but the header has 5"),
    "header only": (HEADER, GOALS_2D, "traj.csv: no trajectories"),
    "empty file": ("", GOALS_2D, "traj.csv: empty file"),
    "goal repeats": (
        HEADER + "a,0,0,0,g1\na,1,0,1,g1\n",
        "goal,x,y\ng1,0,1\ng1,1,0\n",
        "goals.csv: row 3, column goal: goal 'g1' repeats (first in row 2)",
    ),
    "goal not a number": (
        HEADER + "a,0,0,0,g1\na,1,0,1,g1\n",
        "goal,x,y\ng1,zero,1\n",
        "goals.csv: row 2, column x: not a number: 'zero'",
    ),
    "goals missing column": (
        HEADER + "a,0,0,0,g1\na,1,0,1,g1\n",
        "goal,x\ng1,0\n",
        "goals.csv: header: missing column 'y'",
    ),
    "no goals": (HEADER + "a,0,0,0,g1\na,1,0,1,g1\n", "goal,x,y\n", "goals.csv: no goals"),
}


@pytest.mark.parametrize("case", list(BAD_TRAJECTORIES), ids=list(BAD_TRAJECTORIES))
def test_bad_input_names_file_and_row(tmp_path: Path, case: str) -> None:
    trajectories, goals, message = BAD_TRAJECTORIES[case]
    paths = _write(tmp_path, trajectories, goals)
    with pytest.raises(ConfigError, match=re.escape(message)):
        read_canonical(*paths)


@pytest.mark.parametrize("which", ["traj.csv", "goals.csv"])
def test_a_binary_file_is_named(tmp_path: Path, which: str) -> None:
    paths = _write(tmp_path, HEADER + "a,0,0,0,g1\na,1,0,1,g1\n")
    (tmp_path / which).write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe")
    with pytest.raises(ConfigError, match=re.escape(f"{which}: not a UTF-8 text file (byte ") + r"\d+: invalid start "
                       r"byte; expected a CSV table with columns"):
        read_canonical(*paths)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="goals.csv"):
        read_canonical(tmp_path / "traj.csv", tmp_path / "goals.csv")


def test_empty_dataset_cannot_be_written(tmp_path: Path) -> None:
    empty = TrajectoryDataset("empty", (), _dataset(2).goals, frame="f", source="<memory>")
    with pytest.raises(ValueError, match="no trajectories"):
        write_canonical(empty, tmp_path / "t.csv", tmp_path / "g.csv")


def test_split_rejects_unknown_name() -> None:
    with pytest.raises(ConfigError, match=r"split: unknown split 'valid' \(expected one of 'all', 'train', 'test'\)"):
        _dataset(2).split("valid")


def test_trajectory_arrays_are_read_only_copies() -> None:
    t = np.array([0.0, 1.0])
    trajectory = Trajectory("a", t, np.zeros((2, 2)), goal="g", group="a")
    t[0] = -1.0
    assert trajectory.t[0] == 0.0
    with pytest.raises(ValueError):
        trajectory.positions[0, 0] = 1.0


@pytest.mark.parametrize(
    ("t", "positions", "message"),
    [
        ([0.0], [[0.0, 0.0]], "n >= 2"),
        ([0.0, 1.0], [[0.0], [1.0]], "shape"),
        ([1.0, 1.0], [[0.0, 0.0], [1.0, 1.0]], "strictly increasing"),
        ([0.0, np.nan], [[0.0, 0.0], [1.0, 1.0]], "finite"),
    ],
)
def test_trajectory_rejects_bad_arrays(t: list[float], positions: list[list[float]], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Trajectory("a", np.array(t), np.array(positions), goal="g", group="a")


def test_dataset_rejects_inconsistent_trajectories() -> None:
    walk = Trajectory("a", np.array([0.0, 1.0]), np.zeros((2, 2)), goal="g", group="a")
    with pytest.raises(ValueError, match="unknown goal 'g'"):
        TrajectoryDataset("d", (walk,), {"h": np.zeros(2)}, frame="f", source="s")
    with pytest.raises(ValueError, match="repeats"):
        TrajectoryDataset("d", (walk, walk), {"g": np.zeros(2)}, frame="f", source="s")
    with pytest.raises(ValueError, match="2-D, goals are 3-D"):
        TrajectoryDataset("d", (walk,), {"g": np.zeros(3)}, frame="f", source="s")
