"""The cost-to-go expanded to second order about its optimum, in the source and the heading.

The expected legibility objective (:mod:`legibml.legibility.expectation`)
needs the optimal cost ``V(Q, h → G)`` from many points ``Q``, moving along
``h``, scattered about the point ``Q*`` a planned trajectory passes at some
fraction of the way: one per draw of the human's variable motion. Solving
each of those trajectories would multiply the search's work by the number
of draws. Instead, each ``V`` is expanded once about ``(Q*, h*)``:

    V(Q* + ΔQ, h* + Δh) ≈ V* + gᵀ Δu + ½ Δuᵀ S Δu,    Δu = (ΔQ, Δh),

and every draw's cost is a quadratic form. For the learned cost,
``V(u) = min_y C(u, y)`` over the interior waypoints ``y``: by the envelope
theorem ``g = ∂C/∂u`` at the optimum, and by the implicit function theorem
``S = C_uu − C_uy C_yy⁻¹ C_yu`` (the Schur complement of the cost's Hessian
in ``y``); a cone about the goal, as steep as ``V`` is at ``Q*``, is split
off (:meth:`CostExpansion.with_cone`), so that draws near the goal keep
``V``'s kink there. :func:`learned_expansion` takes the cost's Hessian by
finite differences of its compiled gradient
(:func:`~legibml.human.kernel.row_cost` with the source's gradient),
perturbing at once the waypoints the cost does not couple (every third one
for a cost whose terms join neighbours only), so a 3-D reach needs 13
gradient evaluations, about what its optimisation took, and factorises the
interior block within its band. For the shortest path,
``V(Q) = |Q − c| + V(c)`` with ``c`` the route's first corner (or the
goal), exactly, while the route keeps its corner:
:func:`shortest_path_expansion`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import torch
from torch import Tensor

from legibml.compiled import njit
from legibml.human.features import Context
from legibml.human.kernel import _ACCELERATION, _HEADING, _JERK, _SPACING, pack_context, row_cost, workspace_size
from legibml.human.visibility import float64_array, use_torch_threads

#: A cost coefficient (times the power of ``L`` it carries) below this couples no waypoints (:func:`couplings`).
NEGLIGIBLE = 1e-9

#: Finite-difference step of the Hessian, relative to a row's chord.
STEP = 1e-6


@dataclass(frozen=True)
class CostExpansion:
    """``V(u* + Δu) ≈ slope · |offset + ΔQ| + value + gradient · Δu + ½ Δuᵀ hessian Δu``, ``u = (Q, h)``.

    The cone ``slope · |Q − a|`` about an apex ``a`` (``offset = Q* − a``)
    carries the part of ``V`` that a quadratic cannot follow near ``a``: the
    shortest path's whole cost-to-go (about the route's first corner), the
    learned cost's growth with the distance to the goal. The quadratic is
    the rest's Taylor expansion. Without a cone (``offset`` ``None``) it is
    ``V``'s own.

    Attributes:
        value: ``(...)`` the quadratic part at the expansion point (``inf`` where unreachable, NaN where not asked).
        gradient: ``(..., E)``: in ``Q`` (``D``), then ``h`` (``D``) for a
            model whose cost takes a heading (``E = 2D``), else ``E = D``.
        hessian: ``(..., E, E)``, symmetric.
        offset: ``(..., D)`` ``Q* − a``, or ``None``.
        slope: ``(...)`` the cone's slope, or ``None``.
        quadratic: ``False`` when the gradient and Hessian are zero (the cone is the whole expansion).
    """

    value: Tensor
    gradient: Tensor
    hessian: Tensor
    offset: Tensor | None = None
    slope: Tensor | None = None
    quadratic: bool = True

    @property
    def total(self) -> Tensor:
        """``(...)`` ``V`` at the expansion point."""
        if self.offset is None or self.slope is None:
            return self.value
        return self.value + self.slope * self.offset.norm(dim=-1)

    def at(self, delta: Tensor) -> Tensor:
        """The expansion at moves of each source.

        Args:
            delta: ``(B, P, K, E)``: ``K`` moves ``Δu`` of each of the ``P``
                sources of an expansion of shape ``(B, P, T)`` (the same moves for every target).

        Returns:
            ``(B, P, T, K)``.
        """
        if self.quadratic:
            linear = torch.einsum("bpte,bpke->bptk", self.gradient, delta)
            curved = torch.einsum("bptef,bpkf->bptke", self.hessian, delta)
            out = self.value.unsqueeze(-1) + linear + 0.5 * (curved * delta.unsqueeze(2)).sum(-1)
        else:
            out = self.value.unsqueeze(-1).expand(*self.value.shape, delta.shape[-2])
        if self.offset is None or self.slope is None:
            return out
        d = self.offset.shape[-1]
        cone = (self.offset.unsqueeze(-2) + delta[:, :, None, :, :d]).norm(dim=-1)
        return out + self.slope.unsqueeze(-1) * cone

    def with_cone(self, offset: Tensor, slope: Tensor) -> CostExpansion:
        """The same expansion with the cone ``slope · |Q − a|`` (``offset = Q* − a``) split off its quadratic."""
        d = offset.shape[-1]
        r = offset.norm(dim=-1).clamp(min=1e-9)
        unit = offset / r[..., None]
        eye = torch.eye(d, dtype=offset.dtype)
        slope = torch.where(self.value.isfinite(), slope, torch.zeros_like(slope))
        gradient = self.gradient.clone()
        gradient[..., :d] = gradient[..., :d] - slope[..., None] * unit
        hessian = self.hessian.clone()
        hessian[..., :d, :d] = hessian[..., :d, :d] - (slope / r)[..., None, None] * (
            eye - unit[..., :, None] * unit[..., None, :])
        return CostExpansion(self.value - slope * r, gradient, hessian, offset, slope, self.quadratic)


def couplings(coefficients: np.ndarray, segments: int) -> int:
    """How many waypoints apart the learned cost's terms join waypoints, or ``segments`` for all of them.

    Length, velocity, the length-weighted and per-waypoint features and the
    penalty join neighbours (1); acceleration two apart, jerk three; the
    spacing penalty compares every segment with their mean (all).
    """
    if abs(coefficients[_SPACING]) * segments > NEGLIGIBLE:
        return segments
    if abs(coefficients[_JERK]) * segments**5 > NEGLIGIBLE:
        return 3
    if abs(coefficients[_ACCELERATION]) * segments**3 > NEGLIGIBLE:
        return 2
    return 1


def learned_expansion(paths: Tensor, layout: Tensor, context: Context, coefficients: Tensor,
                      heading: Tensor | None) -> CostExpansion:
    """The second-order expansion of a learned cost-to-go at optimal trajectories.

    Args:
        paths: ``(R, L + 1, D)`` optimal trajectories (interior optimised, ends fixed), metres.
        layout: ``(R,)`` the layout of ``context`` each row lies in.
        context: Geometry of the layouts.
        coefficients: ``(COEFFICIENTS,)`` the cost's coefficients
            (:attr:`legibml.human.LearnedModel.coefficients`).
        heading: ``(R, D)`` incoming headings, or ``None`` (no heading feature: ``u = Q``).

    Returns:
        The expansion of each row in ``u = (Q, h)`` (``Q`` alone without a
        heading). A row whose interior Hessian is not positive definite (not
        at a strict minimum) keeps the Hessian with its path held fixed,
        ``C_uu``, an upper bound of the curvature.
    """
    rows, n, d = paths.shape
    coef = float64_array(coefficients)
    band = couplings(coef, n - 1)
    colours = min(2 * band + 1, n - 2)
    use_torch_threads()
    head = np.zeros((rows, d)) if heading is None else float64_array(heading)
    packed = pack_context(context, int(layout.max()) + 1 if rows else 1, d)
    values, grads, schur = _expansions(float64_array(paths), head, heading is not None,
                                       np.ascontiguousarray(layout.numpy().astype(np.int64)), coef, *packed,
                                       band, colours, STEP)
    return CostExpansion(torch.from_numpy(values), torch.from_numpy(grads), torch.from_numpy(schur))


@njit(inline="always")
def _full_gradient(x, h, has_heading, coef, layout, edges, n_edges, bounds, items, shoulder, has_bounds,
                   has_shoulder, scales, work, grad, out):  # pragma: no cover (compiled)
    """The cost and, into ``out`` ``(E + (L − 1) D,)``, its gradient in ``(x_0, h, x_1 … x_{L−1})``."""
    n, d = x.shape
    value = row_cost(x, grad, h, has_heading, coef, layout, edges, n_edges, bounds, items, shoulder, has_bounds,
                     has_shoulder, scales, work, True)
    e = d
    for j in range(d):
        out[j] = grad[0, j]
    if has_heading:  # ∂/∂h of c L³ |x_1 − x_0 − h |x_L − x_0| / L|²
        big = float(n - 1)
        chord_sq = 0.0
        for j in range(d):
            chord_sq += (x[n - 1, j] - x[0, j]) ** 2
        chord = math.sqrt(chord_sq) / big
        for j in range(d):
            kink = x[1, j] - x[0, j] - h[j] * chord
            out[d + j] = -coef[_HEADING] * 2 * big**3 * kink * chord
        e = 2 * d
    for k in range(1, n - 1):
        for j in range(d):
            out[e + (k - 1) * d + j] = grad[k, j]
    return value


@njit(parallel=True)
def _expansions(paths, head, has_heading, layout, coef, edges, n_edges, bounds, items, shoulder, has_bounds,
                has_shoulder, scales, band, colours, step):  # pragma: no cover (compiled)
    """Each row's cost, gradient ``(E,)`` in ``u = (x_0, h)`` and Schur complement ``(E, E)``.

    The Hessian in ``(x_0, h, x_1 … x_{L−1})`` by forward differences of
    the gradient: a perturbation moves one coordinate of ``x_0`` or one
    coordinate of every interior waypoint of one colour (waypoints ``k``
    with ``(k − 1) mod colours`` equal); the cost joins waypoints at most
    ``band`` apart, and ``x_0`` and ``h`` join the waypoints near ``x_0``
    only, so each changed gradient entry belongs to one moved coordinate.
    The heading's columns are its rows (the Hessian is symmetric), but for
    ``∂²C/∂h² = 2 c L³ (|x_L − x_0| / L)² I`` (the heading feature is
    quadratic in ``h``). The interior block is factorised within its band
    (:func:`_band_cholesky`).
    """
    rows, n, d = paths.shape
    e = 2 * d if has_heading else d
    m = (n - 2) * d
    nv = e + m
    width = m - 1 if band >= n - 2 else min(m - 1, (band + 1) * d - 1)  # half-bandwidth of the interior block
    values = np.empty(rows)
    grads = np.zeros((rows, e))
    schur = np.zeros((rows, e, e))
    size = workspace_size(n, d)
    for row in numba.prange(rows):
        work = np.empty(size)
        grad = np.zeros((n, d))
        base = np.empty(nv)
        moved = np.empty(nv)
        hess = np.zeros((nv, nv))
        x = paths[row].copy()
        h = head[row].copy()
        values[row] = _full_gradient(x, h, has_heading, coef, layout[row], edges, n_edges, bounds, items, shoulder,
                                     has_bounds, has_shoulder, scales, work, grad, base)
        for c in range(e):
            grads[row, c] = base[c]
        if not math.isfinite(values[row]):
            continue
        sq = 0.0
        for j in range(d):
            sq += (x[n - 1, j] - x[0, j]) ** 2
        eps = step * max(math.sqrt(sq), 1e-3)
        for c in range(d):  # the source's coordinates, one at a time: whole columns
            x[0, c] += eps
            _full_gradient(x, h, has_heading, coef, layout[row], edges, n_edges, bounds, items, shoulder,
                           has_bounds, has_shoulder, scales, work, grad, moved)
            x[0, c] -= eps
            for i in range(nv):
                hess[i, c] = (moved[i] - base[i]) / eps
        for colour in range(colours):  # the interior's coordinates, one colour at a time
            for j in range(d):
                for k in range(1, n - 1):
                    if (k - 1) % colours == colour:
                        x[k, j] += eps
                _full_gradient(x, h, has_heading, coef, layout[row], edges, n_edges, bounds, items, shoulder,
                               has_bounds, has_shoulder, scales, work, grad, moved)
                for k in range(1, n - 1):
                    if (k - 1) % colours == colour:
                        x[k, j] -= eps
                # Entry of waypoint w (0 for x_0 and h) came from the moved waypoint of this colour within band.
                for i in range(nv):
                    w = 0 if i < e else 1 + (i - e) // d
                    for k in range(max(1, w - band), min(n - 2, w + band) + 1):
                        if (k - 1) % colours == colour:
                            hess[i, e + (k - 1) * d + j] = (moved[i] - base[i]) / eps
        if has_heading:  # the heading's columns from its rows, and its own block in closed form
            chord = math.sqrt(sq) / (n - 1)
            for a in range(d):
                for i in range(nv):
                    if i < d or i >= e:
                        hess[i, d + a] = hess[d + a, i]
                for b in range(d):
                    hess[d + a, d + b] = coef[_HEADING] * 2 * (n - 1) ** 3 * chord * chord if a == b else 0.0
        for i in range(nv):  # symmetric
            for j in range(i):
                mean = 0.5 * (hess[i, j] + hess[j, i])
                hess[i, j] = hess[j, i] = mean
        factor = hess[e:, e:].copy()
        if _band_cholesky(factor, width):
            rhs = np.ascontiguousarray(hess[e:, :e])
            _band_solve(factor, width, rhs)
            for a in range(e):
                for b in range(e):
                    acc = hess[a, b]
                    for i in range(m):
                        acc -= hess[a, e + i] * rhs[i, b]
                    schur[row, a, b] = acc
        else:  # not at a strict minimum: the path held fixed
            for a in range(e):
                for b in range(e):
                    schur[row, a, b] = hess[a, b]
    return values, grads, schur


@njit()
def _band_cholesky(a, width):  # pragma: no cover (compiled)
    """Lower Cholesky factor of a symmetric matrix with half-bandwidth ``width``, in place; ``False`` if not
    positive definite."""
    n = a.shape[0]
    for j in range(n):
        lo = max(0, j - width)
        diag = a[j, j]
        for k in range(lo, j):
            diag -= a[j, k] * a[j, k]
        if not diag > 0:
            return False
        root = math.sqrt(diag)
        a[j, j] = root
        for i in range(j + 1, min(n, j + width + 1)):
            acc = a[i, j]
            for k in range(max(lo, i - width), j):
                acc -= a[i, k] * a[j, k]
            a[i, j] = acc / root
    return True


@njit()
def _band_solve(factor, width, rhs):  # pragma: no cover (compiled)
    """Solve ``L Lᵀ X = rhs`` in place for the banded factor of :func:`_band_cholesky`."""
    n, k = rhs.shape
    for c in range(k):
        for i in range(n):
            acc = rhs[i, c]
            for j in range(max(0, i - width), i):
                acc -= factor[i, j] * rhs[j, c]
            rhs[i, c] = acc / factor[i, i]
        for i in range(n - 1, -1, -1):
            acc = rhs[i, c]
            for j in range(i + 1, min(n, i + width + 1)):
                acc -= factor[j, i] * rhs[j, c]
            rhs[i, c] = acc / factor[i, i]


def shortest_path_expansion(waypoints: Tensor, cost: Tensor) -> CostExpansion:
    """The exact local expansion of shortest-path costs-to-go in the source.

    While the route keeps its first corner ``c`` (the goal for a direct
    segment), ``V(Q) = |Q − c| + V(c)``: a cone of slope 1 about ``c`` and
    the constant ``V(c)``.

    Args:
        waypoints: ``(..., L, D)`` the routes from ``Q*`` (repeated trailing points pad them).
        cost: ``(...)`` their lengths (``inf`` where unreachable, NaN where not asked).

    Returns:
        The expansion in ``u = Q``; where unreachable or not asked, no cone and zero gradient and Hessian.
    """
    d = waypoints.shape[-1]
    length = (waypoints[..., 1:, :] - waypoints[..., :1, :]).norm(dim=-1)
    first = (length > 1e-12).to(torch.int64).argmax(-1)  # the first point away from the source
    corner = torch.gather(waypoints[..., 1:, :], -2, first[..., None, None].expand(*first.shape, 1, d))[..., 0, :]
    return corner_cone(waypoints[..., 0, :] - corner, cost)


def corner_cone(offset: Tensor, cost: Tensor) -> CostExpansion:
    """The expansion ``|Q − c| + V(c)`` of route lengths ``cost`` ``(...)`` with ``offset = Q* − c`` ``(..., D)``."""
    d = offset.shape[-1]
    ok = cost.isfinite()
    offset = torch.where(ok[..., None], offset, torch.zeros_like(offset))
    slope = ok.to(cost.dtype)
    rest = torch.where(ok, cost - offset.norm(dim=-1), cost)
    zeros = torch.zeros((*cost.shape, d), dtype=cost.dtype)
    return CostExpansion(rest, zeros, torch.zeros((*cost.shape, d, d), dtype=cost.dtype), offset, slope, False)
