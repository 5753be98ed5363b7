"""Observing recorded trajectories as a predictor does: how much a fraction observes, the recorded heading, the
scene a dataset implies.

For every trajectory of ``n`` samples and every fraction ``f``, the observer
sees the first ``k = ⌊f·(n−1) + 0.5⌋ + 1`` samples (at least 2)
(:func:`observed_samples`). The offline evaluation (:mod:`legibml.evaluation`)
and the online predictor (:mod:`legibml.predictor`) observe alike through
these functions.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from legibml.datasets import TrajectoryDataset
from legibml.scene import SceneBatch

#: The fractions observed by default (``legibml evaluate --fractions``).
DEFAULT_FRACTIONS = (0.1, 0.2, 0.3, 0.4, 0.6, 0.8)

#: Radians: the most a recorded heading is turned on by its ``lead`` (:func:`recorded_heading`), 20°.
LEAD_TURN_LIMIT = math.radians(20.0)


def observed_samples(n: int, fraction: float) -> int:
    """Number of samples observed at ``fraction`` of a trajectory of ``n`` samples.

    ``⌊f·(n−1) + 0.5⌋ + 1``, at least 2 and at most ``n``.
    """
    return int(min(n, max(2, np.floor(fraction * (n - 1) + 0.5) + 1)))


def data_scene(dataset: TrajectoryDataset, margin: float = 1.0) -> SceneBatch:
    """The scene a dataset implies: its goals as items, its extent as bounds, no obstacles.

    The start is the mean start point of the trajectories (the hand rest,
    for reaching data).

    Args:
        dataset: Recorded trajectories with goal positions.
        margin: Metres added around the extent of the data.

    Returns:
        A batch of one layout; items are the goals' ``(x, y)`` in
        ``dataset.goal_ids`` order (on the table, for 3-D reaching data).
    """
    goals = dataset.goal_positions()[:, :2]
    points = np.concatenate([goals] + [t.positions[:, :2] for t in dataset])
    lo, hi = points.min(0) - margin, points.max(0) + margin
    rest = np.mean([t.positions[0, :2] for t in dataset], axis=0)
    return SceneBatch.free(torch.tensor(np.stack([lo, hi]))[None], torch.tensor(rest)[None],
                           torch.tensor(goals)[None])


def recorded_heading(t: np.ndarray, positions: np.ndarray, k: int, window: float, rest_speed: float,
                     lead: float = 0.0) -> np.ndarray:
    """Unit direction of recent motion at sample ``k - 1`` of a recording, or zeros when at rest.

    The heading is the direction from the sample ``window`` seconds back
    (at least one step) to sample ``k - 1``. With a ``lead``, a person who
    is turning is taken to keep turning: the heading is rotated on, in the
    plane of its turn, by the turn rate times ``lead`` (at most
    :data:`LEAD_TURN_LIMIT`). The turn rate is the angle from the heading
    one window earlier to this one, over the time between their ends; it is
    taken only when that earlier heading is itself motion after the first
    sample (the first step leaves rest, and its direction is no heading to
    turn from).

    Args:
        t: ``(n,)`` sample times, seconds.
        positions: ``(n, D)`` metres.
        k: Number of samples observed.
        window: Seconds of motion to average over (at least one step).
        rest_speed: m/s; slower average motion counts as at rest.
        lead: Seconds ahead the heading is extrapolated at its turn rate (0: none).

    Returns:
        ``(D,)``.
    """
    last = k - 1
    heading, first = _motion(t, positions, last, window, rest_speed)
    if lead <= 0 or not heading.any():
        return heading
    # The last sample at most one window before this one (to a nanosecond: samples a window apart count).
    before = min(int(t.searchsorted(t[last] - window + 1e-9, side="right")) - 1, last - 1)
    if before < 1:
        return heading
    earlier, start = _motion(t, positions, before, window, rest_speed)
    if start < 1 or not earlier.any():
        return heading
    along = float(earlier.dot(heading))
    away = heading * along - earlier  # in the plane of the turn, orthogonal to the heading, away from `earlier`
    norm = math.sqrt(away.dot(away))
    if norm < 1e-12:
        return heading
    turn = math.atan2(norm, along) / max(t[last] - t[before], 1e-9)
    angle = min(turn * lead, LEAD_TURN_LIMIT)
    return math.cos(angle) * heading + math.sin(angle) * away / norm


def _motion(t: np.ndarray, positions: np.ndarray, last: int, window: float,
            rest_speed: float) -> tuple[np.ndarray, int]:
    """Unit direction ``(D,)`` of the motion over ``window`` seconds to sample ``last`` (zeros at rest), and its first sample."""
    first = int(t.searchsorted(t[last] - window, side="left"))
    first = min(max(first, 0), last - 1)
    step = positions[last] - positions[first]
    dist = math.sqrt(step.dot(step))  # as np.linalg.norm computes it
    if dist < rest_speed * max(t[last] - t[first], 1e-9):
        return np.zeros_like(step), first
    return step / dist, first
