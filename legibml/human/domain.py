"""The extent of a learned model's training data, and the test of whether a use lies inside it.

A learned cost is trustworthy only where its training data went. A
:class:`ModelDomain` records, from the training trajectories in the model's
frame (docs/architecture.md, "Frames and domains"):

* ``distance`` — the range of start-to-goal distances, metres;
* ``offset`` — per axis, the range of the goal relative to the start, metres;
* ``positions`` — per axis, the range of every sample relative to its start;
* ``reach`` — reaching only: the range of goal distances from the shoulder;
* ``speed`` — quantiles (1 %, 50 %, 99 %, max) of the sample speeds, m/s;
* ``direction`` — the arc of planar start-to-goal directions, degrees
  counter-clockwise from +x (``from`` to ``to``; the whole circle when the
  directions leave no gap wider than :data:`DIRECTION_GAP`).

:meth:`ModelDomain.outside` tests planned (source, target) pairs against the
distance, offset, reach and direction ranges widened by the margins below;
the command line warns and reports the share of pairs outside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from legibml.datasets import TrajectoryDataset
from legibml.errors import ConfigError

#: Relative widening of the distance and offset ranges (of their span) before a pair counts as outside.
MARGIN = 0.1

#: Metres a goal may lie beyond the farthest training goal from the shoulder.
REACH_MARGIN = 0.02

#: Degrees a direction may lie outside the training arc.
DIRECTION_MARGIN = 15.0

#: A gap between training directions wider than this (degrees) bounds the arc.
DIRECTION_GAP = 60.0


def _range(values: np.ndarray) -> list[float]:
    return [float(values.min()), float(values.max())]


@dataclass(frozen=True)
class ModelDomain:
    """The extent of a model's training data (see the module docstring).

    Attributes:
        trajectories: How many trajectories it was taken from.
        distance: ``[min, max]`` start-to-goal distance, metres.
        offset: ``D`` pairs ``[min, max]``: goal minus start per axis, metres.
        positions: ``D`` pairs ``[min, max]``: samples minus start per axis, metres.
        speed: Sample speed quantiles ``[1 %, 50 %, 99 %, max]``, m/s.
        direction: ``[from, to]`` degrees, or ``None`` for the whole circle.
        reach: ``[min, max]`` goal distance from the shoulder, metres, or ``None``.
    """

    trajectories: int
    distance: list[float]
    offset: list[list[float]]
    positions: list[list[float]]
    speed: list[float]
    direction: list[float] | None = None
    reach: list[float] | None = field(default=None)

    @classmethod
    def of(cls, dataset: TrajectoryDataset, shoulder_offset: tuple[float, float, float] | None = None) -> ModelDomain:
        """The domain of training trajectories (in the model's frame).

        Args:
            dataset: The training trajectories.
            shoulder_offset: Reaching: the shoulder relative to each
                trajectory's start, metres; ``None`` records no reach.
        """
        if len(dataset) == 0:
            raise ValueError("a domain needs at least one trajectory")
        starts = np.stack([t.positions[0] for t in dataset])
        goals = np.stack([dataset.goals[t.goal] for t in dataset])
        offsets = goals - starts
        rel = np.concatenate([t.positions - t.positions[0] for t in dataset])
        speeds = np.concatenate([np.linalg.norm(np.diff(t.positions, axis=0), axis=1) / np.diff(t.t) for t in dataset])
        angles = np.degrees(np.arctan2(offsets[:, 1], offsets[:, 0]))
        reach = None
        if shoulder_offset is not None and dataset.dim == 3:
            reach = _range(np.linalg.norm(goals - (starts + np.asarray(shoulder_offset)), axis=1))
        return cls(
            trajectories=len(dataset),
            distance=_range(np.linalg.norm(offsets, axis=1)),
            offset=[_range(offsets[:, d]) for d in range(dataset.dim)],
            positions=[_range(rel[:, d]) for d in range(dataset.dim)],
            speed=[float(v) for v in np.quantile(speeds, [0.01, 0.5, 0.99, 1.0])],
            direction=_arc(angles),
            reach=reach,
        )

    def outside(self, sources: Tensor, targets: Tensor, shoulder: Tensor | None = None) -> Tensor:
        """Which (source, target) pairs lie outside the domain.

        Args:
            sources: ``(..., D)`` start points, metres (planar points are on
                the table, ``z = 0``, for a 3-D domain).
            targets: ``(..., D)`` goals, broadcast with ``sources``.
            shoulder: ``(..., 3)`` the shoulder, for a domain with ``reach``.

        Returns:
            ``(...)`` boolean.
        """
        dim = len(self.offset)
        sources, targets = _lift(sources, dim), _lift(targets, dim)
        offset = (targets - sources).to(torch.float64)
        lo = torch.tensor([r[0] for r in self.offset], dtype=torch.float64)
        hi = torch.tensor([r[1] for r in self.offset], dtype=torch.float64)
        pad = MARGIN * (hi - lo)
        out = ((offset < lo - pad) | (offset > hi + pad)).any(-1)
        distance = offset.norm(dim=-1)
        span = MARGIN * self.distance[1]
        out = out | (distance < self.distance[0] - span) | (distance > self.distance[1] + span)
        if self.direction is not None:
            angle = torch.rad2deg(torch.atan2(offset[..., 1], offset[..., 0]))
            start, end = self.direction
            width = (end - start) % 360.0
            past = (angle - start + DIRECTION_MARGIN) % 360.0
            out = out | (past > width + 2 * DIRECTION_MARGIN)
        if self.reach is not None and shoulder is not None:
            reach = (targets.to(torch.float64) - shoulder.to(torch.float64)).norm(dim=-1)
            out = out | (reach > self.reach[1] + REACH_MARGIN)
        return out

    def to_json(self) -> dict[str, Any]:
        """JSON-compatible form (the model card's and the checkpoint's ``domain``)."""
        return {"trajectories": self.trajectories, "distance": self.distance, "offset": self.offset,
                "positions": self.positions, "speed": self.speed, "direction": self.direction, "reach": self.reach}

    @classmethod
    def from_json(cls, data: Any, where: str = "<checkpoint>") -> ModelDomain:
        """Read :meth:`to_json`'s form.

        Raises:
            ConfigError: A field is missing or not finite numbers of the right shape.
        """
        try:
            domain = cls(int(data["trajectories"]), _floats(data["distance"], 2),
                         [_floats(r, 2) for r in data["offset"]], [_floats(r, 2) for r in data["positions"]],
                         _floats(data["speed"], 4), None if data.get("direction") is None
                         else _floats(data["direction"], 2),
                         None if data.get("reach") is None else _floats(data["reach"], 2))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(where, "domain", f"expected the training data's extent ({type(exc).__name__}: {exc})") \
                from None
        if len(domain.offset) not in (2, 3) or len(domain.positions) != len(domain.offset):
            raise ConfigError(where, "domain.offset", "expected 2 or 3 axes")
        return domain


def _floats(values: Any, count: int) -> list[float]:
    out = [float(v) for v in values]
    if len(out) != count or not all(math.isfinite(v) for v in out):
        raise ValueError(f"expected {count} finite numbers, got {values!r}")
    return out


def _lift(points: Tensor, dim: int) -> Tensor:
    if points.shape[-1] == dim:
        return points
    if dim == 3 and points.shape[-1] == 2:
        return torch.cat([points, torch.zeros_like(points[..., :1])], -1)
    raise ValueError(f"a {dim}-D domain got {points.shape[-1]}-D points")


def _arc(angles: np.ndarray) -> list[float] | None:
    """The smallest arc ``[from, to]`` (degrees) holding every angle, or ``None`` if no gap exceeds :data:`DIRECTION_GAP`."""
    ordered = np.sort(np.mod(angles, 360.0))
    gaps = np.diff(np.concatenate([ordered, ordered[:1] + 360.0]))
    widest = int(np.argmax(gaps))
    if gaps[widest] <= DIRECTION_GAP:
        return None
    return [float(ordered[(widest + 1) % len(ordered)]), float(ordered[widest])]
