"""Kinect tabletop reaching: right-wrist reaches toward six items at fixed places.

``actor_a.csv`` (from ``human_kinect.pkl`` of "Adaptable Human Intention and
Trajectory Prediction for Human-Robot Collaboration", arXiv 1909.05089) holds
one segment per action of a card-making task, sampled at about 20 Hz, in the
camera frame, in centimetres. The six "take" actions reach items placed at
fixed positions: those are the goal-directed reaches legibml keeps. The file
has no licence and is not shipped; its path is given by the caller.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from legibml.datasets._table import (
    cell,
    parse_floats,
    parse_ints,
    parse_labels,
    read_table,
    require_constant,
)
from legibml.datasets.trajectory import Trajectory, TrajectoryDataset
from legibml.errors import ConfigError

TAKE_ACTIONS = {
    0: "card",
    1: "red-sharpie",
    3: "baymax-card",
    4: "scissors",
    6: "glue-stick",
    9: "black-sharpie",
}
"""The reaching ("take") actions (0-based action number) and the goal each reaches."""

N_ACTIONS = 12
"""Actions are numbered 0 to 11 (the source numbers them 1 to 12)."""

SAMPLE_RATE_HZ = 20.0
"""Approximate sampling rate; the file has no timestamps, so t = sample / 20 s."""

CM_PER_M = 100.0
"""Positions are in centimetres in the file, metres in legibml."""

FILE_SPLITS = {"train": False, "valid": True}
"""The file's own splits and whether each is held out (``"valid"`` is the ``"test"`` split)."""

FRAME = (
    "Kinect V2 camera frame of the recording (right wrist; x, y, z in metres = actor_a.csv "
    "centimetres / 100; z along the camera's optical axis)"
)
"""Description of the coordinate frame of `load_kinect`'s dataset."""


def load_kinect(path: str | Path) -> TrajectoryDataset:
    """Load the take reaches of the Kinect reaching data (``actor_a.csv``).

    Each goal's position is the mean of the end points (last samples) of the
    training split's reaches to that item. In ``actor_a.csv`` these end
    points cluster tightly (per-axis standard deviation 0.3 cm to 2.9 cm,
    each within 6.7 cm of its item's median, while the items are at least
    12.8 cm apart), so there are no outliers to guard against: the
    coordinate-wise median would move no goal by more than 3.4 mm, and the
    plain mean is used.
    Only training reaches are used, so no held-out reach informs the goals.

    Args:
        path: The ``actor_a.csv`` file (columns ``split, segment, action,
            sample, x, y, z``; others are ignored).

    Returns:
        A 3-D dataset named ``"kinect"``, one trajectory per take segment:
        id the segment id, t = sample / `SAMPLE_RATE_HZ` in seconds,
        positions in metres in the camera frame, goal the item's name
        (`TAKE_ACTIONS`), group ``"<split>/<segment>"``; test groups those
        of the ``valid`` split.

    Raises:
        FileNotFoundError: The file does not exist.
        ConfigError: A column is missing; a value is not a number; a split
            is not ``train`` or ``valid``; an action is not in 0..11; a
            segment changes split or action, has samples that do not
            strictly increase, or has fewer than 2 samples; an item has no
            training reach.
    """
    source = Path(path)
    columns = read_table(source, ("split", "segment", "action", "sample", "x", "y", "z"), strict=False)
    splits = parse_labels(source, "split", columns["split"])
    segments = parse_labels(source, "segment", columns["segment"])
    actions = parse_ints(source, "action", columns["action"])
    samples = parse_ints(source, "sample", columns["sample"])
    xyz = np.stack([parse_floats(source, a, columns[a]) for a in ("x", "y", "z")], axis=1) / CM_PER_M
    for row, split in enumerate(splits):
        if split not in FILE_SPLITS:
            raise ConfigError(source, cell(row, "split"), f"unknown split {split!r} (expected 'train' or 'valid')")
    out_of_range = np.flatnonzero((actions < 0) | (actions >= N_ACTIONS))
    if out_of_range.size:
        row = int(out_of_range[0])
        raise ConfigError(
            source, cell(row, "action"), f"action {actions[row]} out of range (expected 0 to {N_ACTIONS - 1}, 0-based)"
        )

    rows_of: dict[str, list[int]] = {}
    for row, segment in enumerate(segments):
        rows_of.setdefault(segment, []).append(row)
    per_segment = (("split", splits.tolist()), ("action", actions.tolist()))
    trajectories = []
    held_out: dict[str, bool] = {}
    for segment, rows in rows_of.items():
        first = rows[0]
        for label, values in per_segment:
            require_constant(source, rows, label, values, "segment", segment)
        if len(rows) < 2:
            raise ConfigError(source, cell(first, "segment"), f"segment {segment!r} has 1 sample (at least 2 needed)")
        steps = np.flatnonzero(np.diff(samples[rows]) <= 0)
        if steps.size:
            previous, row = rows[int(steps[0])], rows[int(steps[0]) + 1]
            raise ConfigError(
                source,
                cell(row, "sample"),
                f"sample {samples[row]} of segment {segment!r} does not follow {samples[previous]} "
                "(samples must strictly increase)",
            )
        action = int(actions[first])
        if action not in TAKE_ACTIONS:
            continue
        held_out[segment] = FILE_SPLITS[splits[first]]
        trajectories.append(
            Trajectory(
                id=segment,
                t=samples[rows] / SAMPLE_RATE_HZ,
                positions=xyz[rows],
                goal=TAKE_ACTIONS[action],
                group=f"{splits[first]}/{segment}",
            )
        )

    goals = {}
    for action, goal in TAKE_ACTIONS.items():
        ends = [t.positions[-1] for t in trajectories if t.goal == goal and not held_out[t.id]]
        if not ends:
            raise ConfigError(
                source,
                "column action",
                f"no training reach of action {action} ({goal}): its goal position cannot be derived",
            )
        goals[goal] = np.mean(ends, axis=0)
    test_groups = frozenset(t.group for t in trajectories if held_out[t.id])
    return TrajectoryDataset(
        name="kinect",
        trajectories=tuple(trajectories),
        goals=goals,
        frame=FRAME,
        source=str(source),
        test_groups=test_groups,
    )
