"""Simulated people: the trajectories a study's person walks or reaches along, with their timing.

Three kinds (``--humans``), each giving, for a layout and a goal, one
trajectory per (episode, step) as times and positions:

* ``model`` and ``cross``: draws of a human model's calibrated distribution
  about its optimum (:meth:`~legibml.human.HumanModel.draw`), walked with
  the recordings' timing (:class:`~legibml.study.timing.Timing`). Each
  simulated person (an episode) draws a speed and a spread factor once
  (:class:`~legibml.study.timing.PersonVariation`); the spread factor
  scales the draws' standard normal numbers, which is the distribution's
  scale ``κ`` (for the learned model also ``1/√β``: a person's rationality
  and spread are one factor here).
* ``recorded``: recordings of people no model was trained on, mapped into
  the layout (:class:`RecordedPeople`): each recording's deviation from its
  own start–goal chord, in the chord's frame (along, sideways, and up for
  reaches), carried onto the layout's shortest path around the obstacles
  (inflated by the clearance; lifted linearly between the model's start and
  goal heights for reaches), scaled by the ratio of the two chords'
  lengths, at its own timing stretched by the same ratio and resampled at
  its own rate. Where the carried deviation would cross an obstacle or
  leave the workspace it is scaled back, halving until free (what that
  leaves out: a person who would have swerved round the other side, or
  kept the recorded bend and slowed down).

The shortest path, not either model's optimum, is the base the recordings
are carried onto, so that the recorded people favour neither model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
import torch

from legibml.datasets import Trajectory
from legibml.human import HumanModel, ShortestPathModel
from legibml.human.distribution import PULL_BACK
from legibml.scene import Scene
from legibml.study.timing import Timing, _arc_fraction

#: A stream: ``(n,)`` times from 0 (seconds) and ``(n, D)`` positions (metres).
Stream = tuple[np.ndarray, np.ndarray]


def fit_dimension(points: np.ndarray, dim: int) -> np.ndarray:
    """Positions in the predictor's dimension: planar ones lifted onto the table (``z = 0``), 3-D ones projected."""
    if points.shape[1] == dim:
        return points
    if points.shape[1] == 2 and dim == 3:
        return np.concatenate([points, np.zeros((len(points), 1))], 1)
    return points[:, :dim]


@dataclass
class ModelPeople:
    """Draws of a human model, one per (episode, step) and goal, walked with a :class:`Timing`.

    Args:
        model: The model drawn from (with its spread set, e.g. by :func:`~legibml.human.resolve_human`).
        timing: How the draws are walked in time.
        speed: ``(E,)`` each person's speed factor.
        spread: ``(E,)`` each person's spread factor.
        steps: Steps (trajectories) per episode.
        seed: Seed of the draws' normal numbers: the same for every layout (paired conditions).
    """

    model: HumanModel
    timing: Timing
    speed: np.ndarray
    spread: np.ndarray
    steps: int
    seed: int

    def draws(self, scene: Scene) -> np.ndarray:
        """``(T, E · steps, L, D)`` every goal's draws in a layout (from its start), index ``e · steps + s``."""
        batch = scene.to_batch()
        goals = batch.items[:, scene.goal_indices()]
        with torch.no_grad():
            paths = self.model.plan(batch, batch.start[:, None], goals)
            dim = paths.waypoints.shape[-1]
            count = self.speed.size * self.steps
            generator = torch.Generator().manual_seed(int(self.seed))
            noise = torch.randn((1, goals.shape[1], count, self.model.bend_count(dim)), generator=generator,
                                dtype=torch.float64)
            factor = torch.as_tensor(np.repeat(self.spread, self.steps), dtype=torch.float64)
            drawn = self.model.draw(batch, paths, noise * factor[None, None, :, None])
        return drawn[0, 0].numpy()

    def stream(self, draws: np.ndarray, goal: int, episode: int, step: int) -> Stream:
        """The trajectory of ``episode``'s ``step`` to the ``goal``-th goal, from :meth:`draws`."""
        return self.timing.stream(draws[goal, episode * self.steps + step], float(self.speed[episode]))


class RecordedPeople:
    """Recorded trajectories carried into a layout (the module docstring).

    Args:
        recordings: The recordings (held-out people), in the frame of the layouts.
        choice: ``(E, steps)`` the recording each (episode, step) replays (indices into ``recordings``).
        clearance: Metres by which obstacles are inflated for the base path and the free-space check.
        model: For reaches: the model whose optima give the start's and goals' heights (``None`` for walks).
    """

    def __init__(self, recordings: Sequence[Trajectory], choice: np.ndarray, clearance: float,
                 model: HumanModel | None = None) -> None:
        if not recordings:
            raise ValueError("no recordings to carry into the layouts")
        self.recordings = list(recordings)
        self.choice = np.asarray(choice, dtype=np.int64)
        self.clearance = float(clearance)
        self.model = model
        self._deviations = [_chord_deviation(r) for r in self.recordings]

    def bases(self, scene: Scene) -> list[np.ndarray]:
        """Every goal's base path in a layout: ``(L, D)`` each, the shortest path (lifted for reaches)."""
        batch = scene.to_batch()
        goals = batch.items[:, scene.goal_indices()]
        with torch.no_grad():
            planar = ShortestPathModel(self.clearance).plan(batch, batch.start[:, None], goals).waypoints[0, 0]
            ends = None
            if self.model is not None and self.recordings[0].dim == 3:
                optimum = self.model.plan(batch, batch.start[:, None], goals).waypoints[0, 0]
                ends = optimum[:, 0, 2].numpy(), optimum[:, -1, 2].numpy()
        bases = []
        for g in range(goals.shape[1]):
            path = _distinct(planar[g].numpy())
            if ends is not None:
                s = _arc_fraction(path)
                path = np.concatenate([path, (ends[0][g] + s * (ends[1][g] - ends[0][g]))[:, None]], 1)
            bases.append(path)
        return bases

    def stream(self, scene: Scene, bases: list[np.ndarray], goal: int, episode: int, step: int) -> Stream:
        """The recording of ``(episode, step)`` carried onto the ``goal``-th base path of ``scene``."""
        recording = self.recordings[int(self.choice[episode, step])]
        along, offsets, chord = self._deviations[int(self.choice[episode, step])]
        base = bases[goal]
        base_chord = float(np.linalg.norm(base[-1] - base[0]))
        ratio = base_chord / chord if chord > 0 else 1.0
        point, normals = _frame_at(base, np.clip(along, 0.0, 1.0))
        shift = ratio * np.einsum("nc,ncd->nd", offsets, normals)
        obstacles = scene.obstacle_shapes(self.clearance)
        (low_x, low_y), (high_x, high_y) = scene.bounds.tolist()
        for scale in PULL_BACK:
            points = point + scale * shift
            inside = ((points[:, 0] >= low_x) & (points[:, 0] <= high_x) & (points[:, 1] >= low_y)
                      & (points[:, 1] <= high_y)).all()
            if inside and not any(shapely.contains_xy(o, points[:, 0], points[:, 1]).any() for o in obstacles):
                break
        t = (recording.t - recording.t[0]) * ratio
        rate = float(np.median(np.diff(recording.t)))
        times = np.arange(0.0, t[-1] + 1e-9, rate)
        if times[-1] < t[-1]:
            times = np.append(times, t[-1])
        samples = np.stack([np.interp(times, t, points[:, j]) for j in range(points.shape[1])], 1)
        return times, samples


def _distinct(path: np.ndarray) -> np.ndarray:
    """A planned polyline without its repeated last points."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-12])
    out = path[keep]
    return out if len(out) >= 2 else np.stack([path[0], path[-1]])


def _chord_basis(chord: np.ndarray) -> np.ndarray:
    """``(C, D)`` unit normals of a chord: the left normal in the plane; sideways and up in 3-D."""
    u = chord / np.linalg.norm(chord)
    if u.size == 2:
        return np.array([[-u[1], u[0]]])
    side = np.cross([0.0, 0.0, 1.0], u)
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-9 else np.array([0.0, 1.0, 0.0])
    return np.stack([side, np.cross(u, side)])


def _chord_deviation(recording: Trajectory) -> tuple[np.ndarray, np.ndarray, float]:
    """A recording's ``(n,)`` fraction along its chord, ``(n, C)`` deviation along the chord's normals
    (metres) and the chord's length."""
    p = recording.positions
    chord = p[-1] - p[0]
    length = float(np.linalg.norm(chord))
    if length == 0:
        return np.linspace(0.0, 1.0, len(p)), np.zeros((len(p), p.shape[1] - 1)), 0.0
    offset = p - p[0]
    along = offset @ chord / length**2
    return along, offset @ _chord_basis(chord).T, length


def _frame_at(path: np.ndarray, fraction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points of a polyline at fractions of its arc length and ``(n, C, D)`` its normals there (those of the
    segment holding each point, as :func:`_chord_basis` gives a chord's)."""
    s = _arc_fraction(path)
    points = np.stack([np.interp(fraction, s, path[:, j]) for j in range(path.shape[1])], 1)
    segment = np.clip(np.searchsorted(s, fraction, side="right") - 1, 0, len(path) - 2)
    normals = np.stack([_chord_basis(path[k + 1] - path[k]) if np.linalg.norm(path[k + 1] - path[k]) > 0
                        else _chord_basis(path[-1] - path[0]) for k in range(len(path) - 1)])
    return points, normals[segment]


def person_factors(count: int, speed_sd: float, spread_sd: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(E,)`` speed and ``(E,)`` spread factors of ``count`` people, log-normal with median 1."""
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((count, 2))
    return np.exp(speed_sd * z[:, 0]), np.exp(spread_sd * z[:, 1])


def recording_choice(count: int, steps: int, recordings: int, seed: int) -> np.ndarray:
    """``(E, steps)`` which recording each (episode, step) replays: every recording as evenly as possible,
    in a seeded order."""
    rng = np.random.default_rng(seed)
    total = count * steps
    order = np.concatenate([rng.permutation(recordings) for _ in range(math.ceil(total / recordings))])
    return order[:total].reshape(count, steps)
