"""How far recorded people stray from a model's optima, and a model's draws calibrated to match.

A human model's distribution of trajectories (:mod:`legibml.human.distribution`)
has one free scale, ``κ``. It is calibrated against recordings: the
**spread** at a fraction ``f`` of the way is the median, over trajectories,
of the distance between the point at ``f`` of arc length of a trajectory
and of the model's optimum between the same ends (planned from rest, as
:func:`legibml.evaluation.goal_costs` plans ``ξ*_{S→G}``), divided by the
chord. A recording's spread includes the model's bias as well as people's
variability: both are what an observer of the model sees. The median keeps
a few walks that loop or wander from deciding the figure (one such walk of
the 32 held-out THÖR-MAGNI walks has a deviation of 1.7 chords).

The draws' deviation grows in proportion to ``κ``, so ``κ`` is the ratio of
the recordings' spread to that of draws at ``κ = 1`` (the geometric mean
over the fractions). :func:`calibrate_spread` fits it on all recordings and
checks it by blocks: each block (a person, a helmet, a recording session)
is compared with draws calibrated without it, and the pooled ratio of the
draws' spread to the recordings' at each fraction is the figure a model
card records.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from legibml.datasets import Trajectory, TrajectoryDataset
from legibml.observation import data_scene
from legibml.geometry import points_at_arc_length, resample_polyline
from legibml.human import HumanModel
from legibml.human.distribution import Spread

#: The fractions of the way at which spreads are compared.
SPREAD_FRACTIONS = (0.1, 0.2, 0.3, 0.4)

#: Points each recording is resampled to, by arc length, before its points at the fractions are taken.
RESAMPLED = 65


@dataclass(frozen=True)
class SpreadCalibration:
    """A model's spread scale fitted on recordings, and its check on held-out blocks.

    Attributes:
        scale: ``κ`` fitted on every recording.
        modes: The model's ``J``.
        fractions: Where the spreads are compared.
        recorded: ``(F,)`` the recordings' spread at each fraction (pooled over blocks).
        drawn: ``(F,)`` the spread of draws calibrated without each recording's block.
        blocks: Number of blocks held out in turn.
        trajectories: Number of recordings.
        draws: Draws per recording.
    """

    scale: float
    modes: int
    fractions: tuple[float, ...]
    recorded: np.ndarray
    drawn: np.ndarray
    blocks: int
    trajectories: int
    draws: int

    @property
    def ratio(self) -> np.ndarray:
        """``(F,)`` drawn / recorded spread."""
        return self.drawn / self.recorded

    def to_json(self) -> dict[str, Any]:
        """The model card's ``spread`` entry."""
        return {
            "modes": self.modes,
            "scale": self.scale,
            "statistic": "median over trajectories of |point at the fraction - optimum's point| / chord",
            "check": f"each of {self.blocks} blocks against draws calibrated on the other blocks",
            "trajectories": self.trajectories,
            "draws_per_trajectory": self.draws,
            "fractions": [
                {"fraction": f, "recorded": float(r), "drawn": float(d), "ratio": float(d / r)}
                for f, r, d in zip(self.fractions, self.recorded, self.drawn)
            ],
        }


def with_spread(model: HumanModel, scale: float) -> HumanModel:
    """A shallow copy of ``model`` whose draws have scale ``κ = scale`` (its modes kept)."""
    if model.spread is None:
        raise ValueError(f"the {model.name} model has no spread")
    out = copy.copy(model)
    out.spread = Spread(model.spread.modes, float(scale))
    return out


def deviations(dataset: TrajectoryDataset, model: HumanModel, fractions: Sequence[float] = SPREAD_FRACTIONS,
               draws: int = 64, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Relative deviations from the model's optima of recordings and of the model's draws.

    Args:
        dataset: ``N`` recordings (in the model's frame).
        model: The human model, with a spread (its scale is used as it is).
        fractions: ``F`` fractions of the way.
        draws: Draws per recording ``K``.
        seed: Seed of the draws.

    Returns:
        ``(N, F)`` the recordings' and ``(N, K, F)`` the draws' deviations, in chords.
    """
    if len(dataset) == 0:
        raise ValueError(f"dataset {dataset.name!r} holds no trajectories")
    recorded = torch.stack([resample_polyline(torch.tensor(t.positions, dtype=torch.float64), RESAMPLED)
                            for t in dataset])  # (N, R, D)
    n, _, d = recorded.shape
    scene = data_scene(dataset).repeat(n)
    frac = torch.tensor(list(fractions), dtype=torch.float64)
    with torch.no_grad():
        paths = model.plan(scene, recorded[:, :1], recorded[:, -1:])  # (N, 1, 1, L, D)
        noise = torch.randn((1, 1, draws, model.bend_count(d)), generator=torch.Generator().manual_seed(seed),
                            dtype=torch.float64)
        drawn = model.draw(scene, paths, noise)[:, 0, 0]  # (N, K, L', D)
        optimum, _ = points_at_arc_length(paths.waypoints[:, 0, 0], frac)  # (N, F, D)
        seen, _ = points_at_arc_length(recorded, frac)
        bent, _ = points_at_arc_length(drawn, frac)  # (N, K, F, D)
    chord = (recorded[:, -1] - recorded[:, 0]).norm(dim=-1).clamp(min=1e-3)
    return (((seen - optimum).norm(dim=-1) / chord[:, None]).numpy(),
            ((bent - optimum[:, None]).norm(dim=-1) / chord[:, None, None]).numpy())


def _block_of(dataset: TrajectoryDataset) -> list[str]:
    """Each recording's block: its group when the dataset has two or more, else its own id."""
    if len({t.group for t in dataset}) >= 2:
        return [t.group for t in dataset]
    return [t.id for t in dataset]


def _fit(recorded: np.ndarray, unit: np.ndarray) -> float:
    """``κ`` matching the median deviations of draws at ``κ = 1`` to the recordings' (geometric mean over fractions)."""
    seen = np.median(recorded, axis=0)
    drawn = np.median(unit.reshape(-1, unit.shape[-1]), axis=0)
    if not (np.all(seen > 1e-9) and np.all(drawn > 1e-9)):
        raise ValueError("cannot calibrate a spread: a median deviation is zero (below 1e-9 chords)")
    return float(math.exp(np.mean(np.log(seen / drawn))))


def calibrate_spread(dataset: TrajectoryDataset, model: HumanModel, fractions: Sequence[float] = SPREAD_FRACTIONS,
                     draws: int = 64, seed: int = 0) -> SpreadCalibration:
    """Fit a model's spread scale ``κ`` on recordings and check it on each block held out in turn.

    Args:
        dataset: The recordings (in the model's frame), with groups as blocks.
        model: The human model (its modes are kept; its scale is not used).
        fractions: Fractions of the way compared.
        draws: Draws per recording.
        seed: Seed of the draws (the same for every recording).

    Returns:
        The calibration.

    Raises:
        ValueError: Fewer than two blocks, or a median deviation of zero.
    """
    recorded, unit = deviations(dataset, with_spread(model, 1.0), fractions, draws, seed)
    blocks = np.array(_block_of(dataset))
    names = sorted(set(blocks))
    if len(names) < 2:
        raise ValueError(f"calibrating a spread by blocks needs at least 2 blocks, got {len(names)}")
    scaled = np.empty_like(unit)
    for name in names:
        held = blocks == name
        scaled[held] = _fit(recorded[~held], unit[~held]) * unit[held]
    assert model.spread is not None  # with_spread checked it
    return SpreadCalibration(
        scale=_fit(recorded, unit), modes=model.spread.modes, fractions=tuple(float(f) for f in fractions),
        recorded=np.median(recorded, axis=0), drawn=np.median(scaled.reshape(-1, scaled.shape[-1]), axis=0),
        blocks=len(names), trajectories=len(dataset), draws=draws)


def planar(dataset: TrajectoryDataset) -> TrajectoryDataset:
    """The recordings' first two coordinates (a reach seen from above, as a planar model sees it)."""
    if dataset.dim == 2:
        return dataset
    return TrajectoryDataset(
        dataset.name, tuple(Trajectory(t.id, t.t, t.positions[:, :2], t.goal, t.group) for t in dataset),
        {k: np.asarray(v)[:2] for k, v in dataset.goals.items()}, dataset.frame, dataset.source,
        dataset.test_groups)
