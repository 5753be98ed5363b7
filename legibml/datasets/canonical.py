"""The canonical trajectory CSV: the one file format every dataset converts to.

Two files (see ``datasets/README.md`` for the full description):

* trajectories: columns ``trajectory_id,t,x,y[,z],goal[,group]``, one row
  per sample, ``t`` in seconds, ``x, y, z`` in metres. The rows of one
  trajectory are in time order (they need not be adjacent); ``goal`` and
  ``group`` are the same on every row of a trajectory. Without a ``group``
  column each trajectory is its own group.
* goals: columns ``goal,x,y[,z]``, one row per goal, metres.

Both files are 2-D (no ``z`` column) or both 3-D (``z`` on every row).
Errors name the file and the row as a spreadsheet numbers it (the header is
row 1).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from legibml.datasets._table import FIRST_DATA_ROW, cell, parse_floats, parse_labels, read_table, require_constant
from legibml.datasets.trajectory import Trajectory, TrajectoryDataset
from legibml.errors import ConfigError

TRAJECTORY_COLUMNS = ("trajectory_id", "t", "x", "y", "goal")
"""Required columns of the trajectories file."""

GOAL_COLUMNS = ("goal", "x", "y")
"""Required columns of the goals file."""


def read_canonical(
    trajectories_csv: str | Path,
    goals_csv: str | Path,
    *,
    name: str | None = None,
    frame: str = "unspecified (canonical CSV)",
    test_groups: Iterable[str] = (),
) -> TrajectoryDataset:
    """Read and validate a dataset in the canonical CSV format.

    Args:
        trajectories_csv: The trajectories file.
        goals_csv: The goals file.
        name: Dataset name; defaults to the trajectories file's stem.
        frame: Description of the coordinate frame (the files do not say).
        test_groups: Groups held out as the ``"test"`` split.

    Returns:
        The dataset: trajectories in order of first appearance, goals in
        file order, ``source`` the trajectories file.

    Raises:
        FileNotFoundError: A file does not exist.
        ConfigError: A column is missing or unexpected; a value is missing,
            not a number or not finite; a goal repeats or is unknown; a
            trajectory has fewer than 2 samples, times that do not strictly
            increase, or a goal or group that changes between rows; the
            two files differ in dimension.
    """
    trajectories_path = Path(trajectories_csv)
    goals = read_goals(Path(goals_csv))
    dim = next(iter(goals.values())).size
    columns = read_table(trajectories_path, TRAJECTORY_COLUMNS, ("z", "group"))
    has_z = "z" in columns
    if has_z != (dim == 3):
        which = "has" if has_z else "has no"
        raise ConfigError(
            trajectories_path,
            "header",
            f"{which} column 'z' but the goals file {Path(goals_csv).name} is {dim}-D "
            "(both files must be 2-D or both 3-D)",
        )
    ids = parse_labels(trajectories_path, "trajectory_id", columns["trajectory_id"])
    goal_of_row = parse_labels(trajectories_path, "goal", columns["goal"])
    groups = parse_labels(trajectories_path, "group", columns["group"]) if "group" in columns else ids
    t = parse_floats(trajectories_path, "t", columns["t"])
    axes = ("x", "y", "z") if has_z else ("x", "y")
    positions = np.stack([parse_floats(trajectories_path, a, columns[a]) for a in axes], axis=1)

    known = ", ".join(repr(g) for g in goals)
    rows_of: dict[str, list[int]] = {}
    for row, trajectory_id in enumerate(ids):
        rows_of.setdefault(trajectory_id, []).append(row)
    trajectories = []
    for trajectory_id, rows in rows_of.items():
        first = rows[0]
        if goal_of_row[first] not in goals:
            raise ConfigError(
                trajectories_path,
                cell(first, "goal"),
                f"unknown goal {goal_of_row[first]!r} (goals in {Path(goals_csv).name}: {known})",
            )
        for label, values in (("goal", goal_of_row), ("group", groups)):
            require_constant(trajectories_path, rows, label, values, "trajectory", trajectory_id)
        if len(rows) < 2:
            raise ConfigError(
                trajectories_path,
                cell(first, "trajectory_id"),
                f"trajectory {trajectory_id!r} has 1 sample (at least 2 needed)",
            )
        times = t[rows]
        steps = np.flatnonzero(np.diff(times) <= 0)
        if steps.size:
            row = rows[int(steps[0]) + 1]
            raise ConfigError(
                trajectories_path,
                cell(row, "t"),
                f"time {float(times[steps[0] + 1])!r} s of trajectory {trajectory_id!r} does not increase "
                f"(previous sample at {float(times[steps[0]])!r} s; times must strictly increase)",
            )
        trajectories.append(
            Trajectory(
                id=trajectory_id,
                t=times,
                positions=positions[rows],
                goal=goal_of_row[first],
                group=groups[first],
            )
        )
    if not trajectories:
        raise ConfigError(trajectories_path, "", "no trajectories (the file has a header but no rows)")
    return TrajectoryDataset(
        name=trajectories_path.stem if name is None else name,
        trajectories=tuple(trajectories),
        goals=goals,
        frame=frame,
        source=str(trajectories_path),
        test_groups=frozenset(test_groups),
    )


def write_canonical(dataset: TrajectoryDataset, trajectories_csv: str | Path, goals_csv: str | Path) -> None:
    """Write a dataset as canonical CSV (with a ``group`` column).

    Numbers are written at full precision, so `read_canonical` reads back a
    dataset equal to the one written (given the same name, frame and test
    groups). Parent folders are created.

    Args:
        dataset: The dataset to write.
        trajectories_csv: Where to write the trajectories file.
        goals_csv: Where to write the goals file.

    Raises:
        ValueError: The dataset has no trajectories (the format has none).
    """
    if not dataset.trajectories:
        raise ValueError(f"dataset {dataset.name!r} has no trajectories to write")
    axes = ("x", "y", "z")[: dataset.dim]
    goals = dataset.goal_positions()
    goal_table = pd.DataFrame({"goal": list(dataset.goal_ids), **{a: goals[:, i] for i, a in enumerate(axes)}})
    pieces = []
    for trajectory in dataset.trajectories:
        n = len(trajectory)
        pieces.append(
            pd.DataFrame(
                {
                    "trajectory_id": [trajectory.id] * n,
                    "t": trajectory.t,
                    **{a: trajectory.positions[:, i] for i, a in enumerate(axes)},
                    "goal": [trajectory.goal] * n,
                    "group": [trajectory.group] * n,
                }
            )
        )
    table = pd.concat(pieces, ignore_index=True)
    for path, frame in ((Path(trajectories_csv), table), (Path(goals_csv), goal_table)):
        path.parent.mkdir(parents=True, exist_ok=True)
        frame.to_csv(path, index=False, lineterminator="\n")


def read_goals(path: str | Path) -> dict[str, np.ndarray]:
    """Read a canonical goals file (``goal,x,y[,z]``): goal id to position, shape (d,), metres."""
    path = Path(path)
    columns = read_table(path, GOAL_COLUMNS, ("z",))
    names = parse_labels(path, "goal", columns["goal"])
    axes = ("x", "y", "z") if "z" in columns else ("x", "y")
    positions = np.stack([parse_floats(path, a, columns[a]) for a in axes], axis=1)
    goals: dict[str, np.ndarray] = {}
    for row, goal in enumerate(names):
        if goal in goals:
            first = list(goals).index(goal)
            raise ConfigError(path, cell(row, "goal"), f"goal {goal!r} repeats (first in row {first + FIRST_DATA_ROW})")
        goals[goal] = positions[row]
    if not goals:
        raise ConfigError(path, "", "no goals (the file has a header but no rows)")
    return goals
