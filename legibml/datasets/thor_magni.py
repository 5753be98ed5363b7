"""THÖR-MAGNI Scenario 5: goal-directed walking between 7 fixed goals.

The recording (``Scenario_5.csv``, day 3009 of the THÖR-MAGNI benchmark)
comes as 8-second tracklets of 20 samples at 2.5 Hz from six helmets.
Other THÖR-MAGNI recordings in the same format load the same way: the
recording day comes from each file's ``map_name`` column (``3009_map.png``),
and the goals are that day's rows of ``goals_positions.csv``, which gives
every day's goals in the lab's one frame.
Consecutive tracklets of one helmet are not always contiguous: the file
concatenates 18 recordings (one helmet each) whose clocks restart at 0, and
within a recording the tracker loses people for 2 s to 46 s, after which
they reappear up to 8.8 m away. legibml therefore never joins tracklets, and cuts a tracklet
wherever time skips or the position jumps (no tracklet of Scenario 5 has
such a cut: within tracklets every step is 0.4 s and at most 0.71 m).

A piece is a goal-directed segment when it walks more than
`MIN_PATH_LENGTH_M` (path length) and ends within `GOAL_RADIUS_M` of a goal;
its goal is the goal nearest to its end. In Scenario 5, 140 of the 502
tracklets qualify.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from legibml.datasets._table import FIRST_DATA_ROW, cell, parse_floats, parse_ints, parse_labels, read_table
from legibml.datasets.trajectory import Trajectory, TrajectoryDataset
from legibml.errors import ConfigError

TRAJECTORY_FILE = "Scenario_5.csv"
"""The tracklets file in a THÖR-MAGNI directory."""

GOALS_FILE = "goals_positions.csv"
"""The goals file (all recording days, millimetres) in a THÖR-MAGNI directory."""

GOALS_DAY = 3009
"""Recording day of Scenario 5 in ``goals_positions.csv``: the day of a file without a ``map_name`` column."""

MM_PER_M = 1000.0
"""Goal positions are in millimetres; trajectories are in metres."""

SAMPLE_PERIOD_S = 0.4
"""Sampling period of the tracklets, seconds (2.5 Hz)."""

MAX_TIME_STEP_S = 1.5 * SAMPLE_PERIOD_S
"""A time step longer than this (0.6 s: a missing sample) or not positive
(a clock restart) is a time skip, and the tracklet is cut there."""

MAX_STEP_M = 1.0
"""A position change larger than this within one time step is a jump, and the
tracklet is cut there. 1.0 m in 0.4 s is 2.5 m/s, above walking speed; the
largest step in Scenario 5 is 0.71 m (1.8 m/s)."""

GOAL_RADIUS_M = 0.8
"""A goal-directed segment ends at most this far from its goal, metres."""

MIN_PATH_LENGTH_M = 2.0
"""A goal-directed segment walks more than this path length, metres."""

HELD_OUT_HELMETS = frozenset({"Helmet_1", "Helmet_9"})
"""Helmets (groups) of the ``"test"`` split: 32 of the 140 segments, all
7 goals, 2,160 of the 10,040 samples."""

FRAME = (
    "THÖR-MAGNI lab frame: x, y in metres as in the recordings' tracklet files (Scenario_5.csv); "
    "goals from goals_positions.csv (millimetres) divided by 1000"
)
"""Description of the coordinate frame of `load_thor_magni`'s dataset."""


def contiguous_pieces(t: np.ndarray, xy: np.ndarray) -> list[slice]:
    """Cut a sample sequence wherever time skips or the position jumps.

    Args:
        t: Sample times, shape (n,), seconds.
        xy: Positions, shape (n, 2), metres.

    Returns:
        Slices into the samples, in order, covering all n samples; a cut
        falls between samples i and i + 1 when ``t[i + 1] - t[i]`` is not in
        (0, `MAX_TIME_STEP_S`] or ``|xy[i + 1] - xy[i]|`` exceeds
        `MAX_STEP_M`. Pieces may have a single sample.
    """
    dt = np.diff(t)
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    cuts = np.flatnonzero((dt <= 0) | (dt > MAX_TIME_STEP_S) | (step > MAX_STEP_M)) + 1
    bounds = [0, *cuts.tolist(), len(t)]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


def recording_day(path: str | Path) -> int:
    """The recording day of a THÖR-MAGNI tracklets file (or a folder holding ``Scenario_5.csv``).

    Read from the first row's ``map_name`` (``3009_map.png`` is day 3009);
    `GOALS_DAY` when the file has no such column.

    Raises:
        FileNotFoundError: The file is missing.
        ConfigError: The first row's map name does not start with a day.
    """
    path = _tracklets_file(Path(path))
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with path.open(newline="") as handle:
        rows = csv.reader(handle)
        header, first = next(rows, []), next(rows, [])
    if "map_name" not in header or len(first) <= header.index("map_name"):
        return GOALS_DAY
    return _day(path, 0, first[header.index("map_name")])


def _tracklets_file(path: Path) -> Path:
    return path / TRAJECTORY_FILE if path.is_dir() else path


def _day(path: Path, row: int, map_name: str) -> int:
    """The day a map name starts with (``3009_map.png`` → 3009)."""
    match = re.match(r"\s*(\d+)_", map_name)
    if match is None:
        raise ConfigError(path, cell(row, "map_name"), f"expected a map name that starts with the recording day "
                          f"(as in 3009_map.png), got {map_name!r}")
    return int(match.group(1))


def load_thor_magni(path: str | Path, goals: str | Path | None = None) -> TrajectoryDataset:
    """Load the goal-directed walking segments of a THÖR-MAGNI recording (by default Scenario 5).

    Each tracklet is cut by `contiguous_pieces`; a piece of at least 2
    samples that walks more than `MIN_PATH_LENGTH_M` and ends within
    `GOAL_RADIUS_M` of a goal becomes one trajectory toward the nearest goal.

    Args:
        path: A tracklets file in the format of ``Scenario_5.csv``, or a
            folder holding ``Scenario_5.csv``.
        goals: The goals file (``goals_positions.csv`` format); by default
            ``goals_positions.csv`` beside the tracklets file. Its rows of
            the recording's day (:func:`recording_day`) are the goals.

    Returns:
        A 2-D dataset named ``"thor-magni"``: trajectory ids
        ``"tracklet-<tracklet_id>"`` (with ``".<k>"`` appended, k = 0, 1, ...,
        when a tracklet is cut into several pieces), ``t`` the recording's
        clock in seconds, positions (x, y) in metres, group the helmet
        (``ag_id``), goals ``"1"`` ... ``"7"`` in metres, test groups
        `HELD_OUT_HELMETS`.

    Raises:
        FileNotFoundError: A file is missing.
        ConfigError: A needed column is missing, a value is not a number, a
            tracklet mixes helmets, the file's map names name more than one
            day, or the goals file has no goal of the recording's day.
    """
    path = _tracklets_file(Path(path))
    columns = read_table(path, ("Time", "x", "y", "ag_id", "tracklet_id"), ("map_name",), strict=False)
    day = GOALS_DAY
    if "map_name" in columns and len(columns["map_name"]):
        maps = columns["map_name"]
        day = _day(path, 0, str(maps[0]))  # as recording_day reads it, from the table already read
        elsewhere = np.flatnonzero(maps != maps[0])
        if len(elsewhere):
            raise ConfigError(path, cell(int(elsewhere[0]), "map_name"), f"map {maps[elsewhere[0]]!r} here and "
                              f"{maps[0]!r} in row {FIRST_DATA_ROW}: a file holds one recording day")
    goal_points = _read_goals(path.parent / GOALS_FILE if goals is None else Path(goals), day)
    goal_ids = list(goal_points)
    goal_xy = np.stack(list(goal_points.values()))
    t = parse_floats(path, "Time", columns["Time"])
    xy = np.stack([parse_floats(path, "x", columns["x"]), parse_floats(path, "y", columns["y"])], axis=1)
    helmets = parse_labels(path, "ag_id", columns["ag_id"])
    tracklets = parse_ints(path, "tracklet_id", columns["tracklet_id"])

    rows_of: dict[int, list[int]] = {}
    for row, tracklet in enumerate(tracklets):
        rows_of.setdefault(int(tracklet), []).append(row)
    trajectories = []
    for tracklet, rows in rows_of.items():
        other = [r for r in rows if helmets[r] != helmets[rows[0]]]
        if other:
            raise ConfigError(
                path,
                cell(other[0], "ag_id"),
                f"tracklet {tracklet} has helmet {helmets[other[0]]!r} here and {helmets[rows[0]]!r} "
                f"in row {rows[0] + FIRST_DATA_ROW} (a tracklet belongs to one helmet)",
            )
        tracklet_rows = np.array(rows)
        pieces = [p for p in contiguous_pieces(t[tracklet_rows], xy[tracklet_rows]) if p.stop - p.start >= 2]
        for k, piece in enumerate(pieces):
            piece_rows = tracklet_rows[piece]
            positions = xy[piece_rows]
            distances = np.linalg.norm(goal_xy - positions[-1], axis=1)
            path_length = np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()
            if path_length <= MIN_PATH_LENGTH_M or distances.min() > GOAL_RADIUS_M:
                continue
            suffix = f".{k}" if len(pieces) > 1 else ""
            trajectories.append(
                Trajectory(
                    id=f"tracklet-{tracklet}{suffix}",
                    t=t[piece_rows],
                    positions=positions,
                    goal=goal_ids[int(distances.argmin())],
                    group=helmets[rows[0]],
                )
            )
    return TrajectoryDataset(
        name="thor-magni",
        trajectories=tuple(trajectories),
        goals=goal_points,
        frame=FRAME,
        source=str(path),
        test_groups=HELD_OUT_HELMETS,
    )


def _read_goals(path: Path, day: int) -> dict[str, np.ndarray]:
    """The goals of recording ``day``: goal id to (x, y), shape (2,), metres."""
    columns = read_table(path, ("day", "goal", "x", "y"))
    days = parse_ints(path, "day", columns["day"])
    names = parse_ints(path, "goal", columns["goal"])
    xy = np.stack([parse_floats(path, "x", columns["x"]), parse_floats(path, "y", columns["y"])], axis=1) / MM_PER_M
    goals: dict[str, np.ndarray] = {}
    for row in np.flatnonzero(days == day):
        goal = str(names[row])
        if goal in goals:
            raise ConfigError(path, cell(int(row), "goal"), f"goal {goal} of day {day} repeats")
        goals[goal] = xy[row]
    if not goals:
        raise ConfigError(path, "column day", f"no goals of day {day}, the recording's day"
                          + (" (Scenario 5)" if day == GOALS_DAY else ""))
    return goals
