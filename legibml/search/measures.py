"""Measures (behaviour descriptors) of layouts, exact and smooth.

Each measure maps decoded layouts (a :class:`~legibml.scene.SceneBatch`) and
their solution vectors to ``(B,)`` values: ``fn(batch, solutions, smooth)``.
``smooth=False`` gives the exact value stored in the archive; ``smooth=True``
a differentiable surrogate for the gradient emitters (docs/architecture.md, idea 6: a
piecewise-constant measure has zero gradient, so CMA-MEGA could never step
along it). Solution vectors follow :class:`~legibml.search.encoding.LayoutEncoding`'s
order: the barriers' switches are the last ``K`` columns.

Smoothing temperatures of length measures are fractions of the workspace
diagonal, so one setting suits a table and a warehouse.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from legibml.geometry import safe_norm
from legibml.scene import SceneBatch

#: Default smoothing temperature of length measures, as a fraction of the workspace diagonal.
LENGTH_TEMPERATURE = 0.005
#: Default temperature of the barrier switches (solution units).
SWITCH_TEMPERATURE = 0.5


def _diagonal(batch: SceneBatch) -> Tensor:
    """``(B,)`` workspace diagonals, metres."""
    return safe_norm(batch.bounds[:, 1] - batch.bounds[:, 0])


def _pair_distances(batch: SceneBatch) -> Tensor:
    """``(B, M(M-1)/2)`` item centre distances over pairs ``i < j``."""
    m = batch.items.shape[1]
    i, j = np.triu_indices(m, 1)
    return safe_norm(batch.items[:, i] - batch.items[:, j])


def min_item_distance(batch: SceneBatch, solutions: Tensor, smooth: bool = False, temperature: float | None = None) -> Tensor:
    """Minimum distance between item centres, metres (Tung et al. 2023, Sec. 3.3).

    Surrogate: the soft minimum ``-τ log Σ exp(-d/τ)`` with ``τ`` =
    ``temperature`` × the workspace diagonal (a lower bound within
    ``τ log(pairs)`` of the minimum).
    """
    d = _pair_distances(batch)
    if d.shape[1] == 0:
        return _diagonal(batch)
    if not smooth:
        return d.min(-1).values
    tau = (LENGTH_TEMPERATURE if temperature is None else temperature) * _diagonal(batch)[:, None]
    return -tau[:, 0] * torch.logsumexp(-d / tau, -1)


def mean_pairwise_distance(batch: SceneBatch, solutions: Tensor, smooth: bool = False, temperature: float | None = None) -> Tensor:
    """Mean distance between item centres over all pairs, metres (smooth already)."""
    d = _pair_distances(batch)
    if d.shape[1] == 0:
        return torch.zeros_like(batch.start[:, 0])
    return d.mean(-1)


def item_ordering(batch: SceneBatch, solutions: Tensor, smooth: bool = False, temperature: float | None = None) -> Tensor:
    """How far the items' left-to-right order is from the scene's item order, in ``[0, 1]`` (Tung et al. 2023, Sec. 3.3).

    The normalised Kendall-tau distance between the order of the items by
    ``x`` (ties: the larger ``y``, further from the person, first) and their
    order in the scene file (the baseline's, e.g. grouped by colour): the
    fraction of item pairs ``i < j`` with item ``j`` left of item ``i``.
    0: the file order; 1: reversed.

    Surrogate: soft ranks, each pair counting ``sigmoid((x_i - x_j)/τ)``
    with ``τ`` = ``temperature`` × the workspace diagonal.
    """
    m = batch.items.shape[1]
    if m < 2:
        return torch.zeros_like(batch.start[:, 0])
    i, j = np.triu_indices(m, 1)
    x, y = batch.items[..., 0], batch.items[..., 1]
    dx = x[:, i] - x[:, j]
    if smooth:
        tau = (LENGTH_TEMPERATURE if temperature is None else temperature) * _diagonal(batch)[:, None]
        discordant = torch.sigmoid(dx / tau)
    else:
        discordant = ((dx > 0) | ((dx == 0) & (y[:, i] < y[:, j]))).to(batch.dtype)
    return discordant.mean(-1)


#: Height of a row of the reading-order measure, metres: items in one band of this height, counted from
#: the far edge of the workspace, are read as one row.
ROW_HEIGHT = 0.1


def reading_order(batch: SceneBatch, solutions: Tensor, smooth: bool = False, temperature: float | None = None) -> Tensor:
    """How far the items' reading order is from the scene's item order, in ``[0, 1]`` (Tung et al.'s "ordering of
    the cubes from left to right and top to bottom").

    The items are read as text on the table seen by the person: in rows
    :data:`ROW_HEIGHT` high from the far edge of the workspace (band
    ``⌊(y_max − y) / h⌋``), each row left to right. The measure is the
    normalised Kendall-tau distance between that order and the order of the
    items in the scene file (for the shipped tabletop, the baseline's own
    reading order: red square, red circle, blue square, …): the fraction of
    item pairs ``i < j`` read with ``j`` first. 0: the file's order; 1: reversed.

    Surrogate: the reading key ``row · 2W + x`` (``W`` the workspace's
    width, so one row outweighs any move along a row) with the row's floor
    made soft (a sum of sigmoids, one per band edge), each pair counting
    ``sigmoid((key_i − key_j) / τ)``; ``τ`` = ``temperature`` × the workspace
    diagonal, in metres along ``y`` for the band edges and along ``x`` for the key.
    """
    m = batch.items.shape[1]
    if m < 2:
        return torch.zeros_like(batch.start[:, 0])
    i, j = np.triu_indices(m, 1)
    x, y = batch.items[..., 0], batch.items[..., 1]
    top = batch.bounds[:, 1, 1:2]
    depth = (top - y) / ROW_HEIGHT  # rows from the far edge, continuous
    if smooth:
        tau = (LENGTH_TEMPERATURE if temperature is None else temperature) * _diagonal(batch)[:, None]
        height = float((batch.bounds[:, 1, 1] - batch.bounds[:, 0, 1]).max())
        edges = torch.arange(1, math.ceil(height / ROW_HEIGHT) + 1, dtype=batch.dtype)
        row = torch.sigmoid((depth[..., None] - edges) * ROW_HEIGHT / tau[..., None]).sum(-1)
        width = (batch.bounds[:, 1, 0] - batch.bounds[:, 0, 0])[:, None]
        key = row * 2 * width + x
        return torch.sigmoid((key[:, i] - key[:, j]) / tau).mean(-1)
    row = torch.floor(depth)
    later = (row[:, i] > row[:, j]) | ((row[:, i] == row[:, j]) & (x[:, i] > x[:, j]))
    return later.to(batch.dtype).mean(-1)


def angular_gap_spread(batch: SceneBatch, solutions: Tensor, smooth: bool = False, temperature: float | None = None) -> Tensor:
    """Unevenness of the items' directions seen from the start, in ``[0, 1]``.

    The items' bearings from the start, sorted, split the full circle into
    ``M`` gaps (the wrap-around gap included) that sum to ``2π``; the
    measure is the gaps' (population) standard deviation divided by its
    largest possible value ``2π √(M-1) / M`` (every item in one direction).
    0: the items surround the start evenly; near 1: all in one direction.
    The value is continuous and differentiable almost everywhere (the sort's
    permutation held fixed), so it is its own surrogate.
    """
    m = batch.items.shape[1]
    if m < 2:
        return torch.zeros_like(batch.start[:, 0])
    rel = batch.items - batch.start[:, None]
    theta = torch.atan2(rel[..., 1], rel[..., 0])
    order = torch.argsort(theta.detach(), -1)
    sorted_theta = torch.gather(theta, -1, order)
    gaps = sorted_theta[:, 1:] - sorted_theta[:, :-1]
    wrap = 2 * math.pi - (sorted_theta[:, -1] - sorted_theta[:, 0])
    gaps = torch.cat([gaps, wrap[:, None]], -1)
    var = (gaps - 2 * math.pi / m).square().mean(-1)
    pos = var > 0
    std = torch.where(pos, torch.sqrt(torch.where(pos, var, torch.ones_like(var))), torch.zeros_like(var))
    return std / (2 * math.pi * math.sqrt(m - 1) / m)


def active_barriers(batch: SceneBatch, solutions: Tensor, smooth: bool = False, temperature: float | None = None) -> Tensor:
    """Number of barriers shown.

    Surrogate: ``Σ sigmoid(s_k / τ)`` over the switch variables ``s_k`` (the
    solution's last ``K`` columns), ``τ`` = ``temperature``.
    """
    k = batch.barrier_centers.shape[1]
    if k == 0:
        return torch.zeros_like(batch.start[:, 0])
    if not smooth:
        if batch.barrier_active is None:
            return torch.full_like(batch.start[:, 0], float(k))
        return batch.barrier_active.to(batch.dtype).sum(-1)
    x = torch.as_tensor(solutions)
    if x.ndim == 1:
        x = x[None]
    tau = SWITCH_TEMPERATURE if temperature is None else temperature
    return torch.sigmoid(x[:, -k:].to(batch.dtype) / tau).sum(-1)


@dataclass(frozen=True)
class Measure:
    """A named measure with its default archive range.

    Attributes:
        name: Registry key.
        description: One line, with units.
        range: Default ``(lo, hi)`` of the archive axis; a length measure's
            is sized for a 1.2 m × 0.8 m workspace and scaled to a scene's
            by :meth:`range_for`.
        fn: ``fn(batch, solutions, smooth, temperature=None) -> (B,)``.
        scale: How the range scales: ``"length"`` with the workspace
            diagonal, ``"barriers"`` with the number of barrier slots,
            ``"none"``.
    """

    name: str
    description: str
    range: tuple[float, float]
    fn: Callable[..., Tensor] = field(repr=False)
    scale: str = "none"

    def __call__(
        self, batch: SceneBatch, solutions: Tensor, smooth: bool = False, temperature: float | None = None
    ) -> Tensor:
        return self.fn(batch, solutions, smooth, temperature)

    def range_for(self, encoding) -> tuple[float, float]:
        """The default range for a :class:`~legibml.search.encoding.LayoutEncoding`'s scene.

        Length measures scale ``range`` by the scene's diagonal over
        :data:`REFERENCE_DIAGONAL`; ``active_barriers`` spans ``[0, K]``.
        """
        lo, hi = self.range
        if self.scale == "length":
            bounds = encoding.scene.bounds
            f = float(np.hypot(*(bounds[1] - bounds[0]))) / REFERENCE_DIAGONAL
            return (lo * f, hi * f)
        if self.scale == "barriers":
            return (0.0, float(encoding.barriers))
        return (lo, hi)


#: Diagonal of the workspace the length measures' default ranges are sized for (1.2 m × 0.8 m), metres.
REFERENCE_DIAGONAL = math.hypot(1.2, 0.8)

MEASURES: dict[str, Measure] = {
    m.name: m
    for m in [
        Measure(
            "min_item_distance",
            "minimum distance between item centres, metres (Tung et al.)",
            (0.0, 0.5),
            min_item_distance,
            "length",
        ),
        Measure(
            "item_ordering",
            "normalised Kendall-tau distance of the items' left-to-right order from the file order, [0, 1] "
            "(Tung et al.)",
            (0.0, 1.0),
            item_ordering,
        ),
        Measure(
            "reading_order",
            "normalised Kendall-tau distance of the items' reading order (rows from the far edge, each left to "
            "right) from the file order, [0, 1] (Tung et al.)",
            (0.0, 1.0),
            reading_order,
        ),
        Measure(
            "mean_pairwise_distance",
            "mean distance between item centres, metres",
            (0.0, 0.9),
            mean_pairwise_distance,
            "length",
        ),
        Measure(
            "angular_gap_spread",
            "normalised standard deviation of the angular gaps between items seen from the start, [0, 1]",
            (0.0, 1.0),
            angular_gap_spread,
        ),
        Measure(
            "active_barriers",
            "number of barriers shown, [0, K]",
            (0.0, 4.0),
            active_barriers,
            "barriers",
        ),
    ]
}


def measure_values(
    names: Sequence[str], batch: SceneBatch, solutions: Tensor, smooth: bool = False, temperature: float | None = None
) -> Tensor:
    """Several measures at once.

    Args:
        names: Keys of :data:`MEASURES`.
        batch: Decoded layouts, ``B`` of them.
        solutions: Their ``(B, n)`` solution vectors.
        smooth: Surrogates instead of exact values.
        temperature: Overrides every measure's default temperature.

    Returns:
        ``(B, len(names))``.

    Raises:
        KeyError: An unknown measure name.
    """
    cols = []
    for name in names:
        if name not in MEASURES:
            raise KeyError(f"unknown measure {name!r} (expected one of: {', '.join(sorted(MEASURES))})")
        cols.append(MEASURES[name](batch, solutions, smooth, temperature))
    if not cols:
        return batch.start.new_zeros((batch.size, 0))
    return torch.stack(cols, -1)
