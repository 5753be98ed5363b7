"""How recorded people move in time, and how they differ: what turns a simulated path into a stream.

A human model gives paths, not timing. A :class:`Timing` measured on
recordings gives it: the mean progress profile (the fraction of its arc
length a trajectory has covered at each fraction of its duration), the
median walking or reaching speed (path length over duration) and the rate
at which the recordings were sampled, which is the rate the simulated
stream reaches the predictor at. :class:`PersonVariation` measures how
people differ: the spread across recorded people (groups of at least
``MIN_GROUP`` trajectories) of their median speed and of how far their
trajectories bend from the straight line, the log-normal factors a
simulated person draws once (:func:`~legibml.study.people.person_factors`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from legibml.datasets import Trajectory, TrajectoryDataset

#: Points of the progress profile over normalised time.
PROFILE_POINTS = 101

#: The fewest trajectories a group needs to count as a person in :meth:`PersonVariation.from_dataset`.
MIN_GROUP = 3


def _arc_fraction(points: np.ndarray) -> np.ndarray:
    """``(n,)`` each sample's fraction of the polyline's arc length."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return cum / cum[-1] if cum[-1] > 0 else np.linspace(0.0, 1.0, len(points))


def _bend(trajectory: Trajectory) -> float:
    """The largest distance of a trajectory from its start–end chord, over the chord's length."""
    p = trajectory.positions
    chord = p[-1] - p[0]
    length = float(np.linalg.norm(chord))
    if length == 0:
        return math.nan
    u = chord / length
    offset = p - p[0]
    lateral = offset - np.outer(offset @ u, u)
    return float(np.linalg.norm(lateral, axis=1).max() / length)


@dataclass(frozen=True)
class Timing:
    """When recorded people are where along their way.

    Attributes:
        progress: ``(PROFILE_POINTS,)`` the mean fraction of arc length covered at
            ``linspace(0, 1, PROFILE_POINTS)`` of the duration (0 to 1, nondecreasing).
        speed: The median path length over duration, m/s.
        rate: The median sample interval, seconds.
        source: What it was measured on.
    """

    progress: np.ndarray
    speed: float
    rate: float
    source: str

    @classmethod
    def from_dataset(cls, dataset: TrajectoryDataset) -> Timing:
        """Measure the timing of a dataset's trajectories.

        Raises:
            ValueError: The dataset holds no trajectory that moves.
        """
        grid = np.linspace(0.0, 1.0, PROFILE_POINTS)
        profiles, speeds, rates = [], [], []
        for trajectory in dataset:
            duration = float(trajectory.t[-1] - trajectory.t[0])
            if trajectory.path_length <= 0 or duration <= 0:
                continue
            tau = (trajectory.t - trajectory.t[0]) / duration
            profiles.append(np.interp(grid, tau, _arc_fraction(trajectory.positions)))
            speeds.append(trajectory.path_length / duration)
            rates.append(float(np.median(np.diff(trajectory.t))))
        if not profiles:
            raise ValueError(f"{dataset.name}: no trajectory that moves, nothing to time simulated people by")
        progress = np.maximum.accumulate(np.mean(profiles, axis=0))
        progress = (progress - progress[0]) / (progress[-1] - progress[0])
        return cls(progress, float(np.median(speeds)), float(np.median(rates)), dataset.name)

    def stream(self, waypoints: np.ndarray, speed_factor: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Times and positions of a path walked with this timing, sampled at :attr:`rate`.

        Args:
            waypoints: ``(L, D)`` the path, metres.
            speed_factor: The person's speed as a multiple of :attr:`speed`.

        Returns:
            ``(n,)`` times from 0, seconds, and ``(n, D)`` positions; the last sample is the path's end.
        """
        fraction = _arc_fraction(waypoints)
        length = float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum())
        duration = max(length / (self.speed * speed_factor), self.rate)
        steps = max(int(math.ceil(duration / self.rate - 1e-9)), 1)
        t = np.minimum(np.arange(steps + 1) * self.rate, duration)
        covered = np.interp(t / duration, np.linspace(0.0, 1.0, PROFILE_POINTS), self.progress)
        points = np.stack([np.interp(covered, fraction, waypoints[:, j]) for j in range(waypoints.shape[1])], 1)
        return t, points

    def to_json(self) -> dict[str, object]:
        """``{"speed", "rate", "source"}``."""
        return {"speed": self.speed, "rate": self.rate, "source": self.source}


@dataclass(frozen=True)
class PersonVariation:
    """How much people differ: log-normal factors of speed and spread.

    Attributes:
        speed_sd: Standard deviation across people of the log of their median speed.
        spread_sd: Standard deviation across people of the log of their median bend from the chord.
        people: The people (groups) it was measured on.
        source: What it was measured on.
    """

    speed_sd: float
    spread_sd: float
    people: int
    source: str

    @classmethod
    def from_dataset(cls, dataset: TrajectoryDataset) -> PersonVariation:
        """Measure the variation across a dataset's groups of at least :data:`MIN_GROUP` trajectories.

        Raises:
            ValueError: Fewer than two such groups (nothing says how people differ).
        """
        groups: dict[str, list[Trajectory]] = {}
        for trajectory in dataset:
            groups.setdefault(trajectory.group, []).append(trajectory)
        speeds, bends = [], []
        for members in groups.values():
            moving = [m for m in members if m.path_length > 0 and m.t[-1] > m.t[0]]
            if len(moving) < MIN_GROUP:
                continue
            speeds.append(math.log(np.median([m.path_length / (m.t[-1] - m.t[0]) for m in moving])))
            bend = np.nanmedian([_bend(m) for m in moving])
            bends.append(math.log(max(float(bend), 1e-6)))
        if len(speeds) < 2:
            raise ValueError(f"{dataset.name}: {len(speeds)} groups of at least {MIN_GROUP} trajectories; "
                             "the variation across people needs two or more")
        return cls(float(np.std(speeds, ddof=1)), float(np.std(bends, ddof=1)), len(speeds), dataset.name)

    def to_json(self) -> dict[str, object]:
        """``{"speed_sd", "spread_sd", "people", "source"}``."""
        return {"speed_sd": self.speed_sd, "spread_sd": self.spread_sd, "people": self.people,
                "source": self.source}
