"""G_H as a distribution: the variable trajectories a human model predicts about its optimum.

A person never moves exactly on a model's optimal trajectory ``ξ*``. Each
human model therefore also gives a distribution of trajectories for a start
and a goal in a scene: ``ξ = ξ* + Σ_m a_m b_m``, smooth bends ``b_m`` of the
optimum that keep its ends, normal to it (moving waypoints along the path
changes its timing, not where it goes), with Gaussian amplitudes ``a``:

* the **mode basis** (:func:`mode_basis`): ``sin(jπs)`` along each unit
  normal of the path, ``s`` the waypoint's fraction of arc length,
  ``j = 1 … J`` (one normal in the plane, two, sideways and up, in 3-D);
* the **learned model**: the maximum-entropy distribution its cost defines,
  ``P(ξ) ∝ exp(−β C(ξ) / κ²)``, in its Laplace approximation about the
  optimum restricted to the bends: the precision of ``a`` is
  ``(β / κ²) Bᵀ H B``, with ``H`` the cost's Hessian in the interior
  waypoints (:func:`learned_precision`, by finite differences of the
  compiled gradient);
* the **shortest path**: the path plus smooth noise, independent
  amplitudes of standard deviation ``κ c / j`` (``c`` the chord), the
  spectrum of :func:`~legibml.human.smooth_perturbations`.

``κ`` (:class:`Spread`'s ``scale``) is calibrated against recorded people:
the draws' deviation from the optimum at 10–40 % of the way matches held-out
recordings' deviation from the model's optima
(:func:`legibml.evaluation.spread_profile`, recorded in each model card).
Draws never cross an obstacle (inflated by the model's clearance) or leave
the workspace: a draw that would is pulled back towards the optimum
(:func:`keep_free`). Draws are a deterministic function of standard normal
numbers ``z``, so the same ``z`` for every layout of a search (common
random numbers) make a layout's expected objective deterministic, and
smooth where no draw changes which way it is pulled back.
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
from legibml.human.kernel import pack_context, row_cost, workspace_size
from legibml.human.visibility import Blockers, bent_clear, bounding_boxes, float64_array, use_torch_threads
from legibml.scene import SceneBatch

#: Fractions of a draw's bend tried, largest first, when the whole bend leaves free space (:func:`keep_free`).
PULL_BACK = (1.0, 0.5, 0.25, 0.125, 0.0)

#: The ridge added to a learned draw precision, relative to its largest diagonal entry (a bend the cost does
#: not resist, such as one along a flat valley of the cost, is not drawn arbitrarily far).
PRECISION_FLOOR = 1e-3


@dataclass(frozen=True)
class Spread:
    """How a model's trajectories vary about its optimum.

    Attributes:
        modes: ``J``, the sine modes of the bends (:func:`mode_basis`).
        scale: ``κ``: the learned model's draws come from ``exp(−β C / κ²)``;
            the shortest path's bends have standard deviation ``κ c / j``.
    """

    modes: int
    scale: float

    def __post_init__(self) -> None:
        if not (isinstance(self.modes, int) and 1 <= self.modes <= 16):
            raise ValueError(f"spread modes must be an integer from 1 to 16, got {self.modes!r}")
        if not (0 <= float(self.scale) < math.inf):
            raise ValueError(f"spread scale must be a finite number >= 0, got {self.scale!r}")

    def to_json(self) -> dict[str, float | int]:
        """``{"modes": J, "scale": κ}``."""
        return {"modes": self.modes, "scale": float(self.scale)}


def arc_fractions(waypoints: Tensor) -> Tensor:
    """``(..., L)`` each waypoint's fraction of its polyline's arc length (0 for a polyline of no length)."""
    seg = (waypoints[..., 1:, :] - waypoints[..., :-1, :]).norm(dim=-1)
    cum = torch.cat([torch.zeros_like(seg[..., :1]), seg.cumsum(-1)], -1)
    total = cum[..., -1:]
    return torch.where(total > 0, cum / total.clamp(min=1e-300), torch.zeros_like(cum))


def path_normals(waypoints: Tensor) -> Tensor:
    """``(..., C, L, D)`` unit normals of polylines at their waypoints: ``C = 1`` in the plane, 2 in 3-D.

    In the plane, the tangent turned left. In 3-D, sideways (the vertical
    axis crossed with the tangent; the x axis's direction for a vertical
    tangent) and up (the tangent crossed with sideways). Tangents are
    central differences (one-sided at the ends).
    """
    d = waypoints.shape[-1]
    t = torch.cat([waypoints[..., 1:2, :] - waypoints[..., :1, :],
                   waypoints[..., 2:, :] - waypoints[..., :-2, :],
                   waypoints[..., -1:, :] - waypoints[..., -2:-1, :]], -2)
    t = t / t.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    if d == 2:
        return torch.stack([-t[..., 1], t[..., 0]], -1).unsqueeze(-3)
    if d != 3:
        raise ValueError(f"path normals are defined in 2-D and 3-D, got {d}-D waypoints")
    up = torch.zeros_like(t)
    up[..., 2] = 1.0
    side = torch.linalg.cross(up, t)
    norm = side.norm(dim=-1, keepdim=True)
    fallback = torch.zeros_like(t)
    fallback[..., 1] = 1.0
    side = torch.where(norm > 1e-9, side / norm.clamp(min=1e-12), fallback)
    lift = torch.linalg.cross(t, side)
    return torch.stack([side, lift], -3)


def mode_basis(waypoints: Tensor, modes: int) -> Tensor:
    """The bends of polylines: ``(..., M, L, D)`` with ``M = J · C`` (mode-major), zero at the ends.

    Bend ``(j, c)`` moves waypoint ``k`` by ``sin(jπ s_k) n_{c,k}``, ``s_k``
    its fraction of arc length and ``n_{c,k}`` its ``c``-th unit normal
    (:func:`path_normals`).
    """
    s = arc_fractions(waypoints)  # (..., L)
    j = torch.arange(1, modes + 1, dtype=waypoints.dtype)
    inside = ((s > 0) & (s < 1)).to(waypoints.dtype)  # exactly zero at the ends (sin(jπ) is not, in floats)
    shape = torch.sin(math.pi * j[:, None] * s[..., None, :]) * inside[..., None, :]  # (..., J, L)
    normals = path_normals(waypoints)  # (..., C, L, D)
    basis = shape[..., :, None, :, None] * normals[..., None, :, :, :]  # (..., J, C, L, D)
    return basis.flatten(-4, -3)


def learned_precision(paths: Tensor, basis: Tensor, layout: Tensor, context: Context,
                      coefficients: Tensor) -> Tensor:
    """``(R, M, M)`` ``Bᵀ H B``: the learned cost's Hessian in the interior waypoints, along the bends.

    Args:
        paths: ``(R, L + 1, D)`` optimal trajectories (the cost planned from rest).
        basis: ``(R, M, L + 1, D)`` their bends (:func:`mode_basis`).
        layout: ``(R,)`` the layout of ``context`` each row lies in.
        context: Geometry of the layouts.
        coefficients: ``(COEFFICIENTS,)`` the cost's coefficients.

    Returns:
        The symmetric matrices, by forward differences of the compiled gradient (one evaluation per bend).
    """
    rows, n, d = paths.shape
    use_torch_threads()
    packed = pack_context(context, int(layout.max()) + 1 if rows else 1, d)
    out = _bend_hessians(float64_array(paths), float64_array(basis), np.zeros((rows, d)), False,
                         np.ascontiguousarray(layout.numpy().astype(np.int64)), float64_array(coefficients), *packed,
                         1e-6)
    out = torch.from_numpy(out)
    return 0.5 * (out + out.transpose(-1, -2))


@njit(parallel=True)
def _bend_hessians(paths, basis, head, has_heading, layout, coef, edges, n_edges, bounds, items, shoulder,
                   has_bounds, has_shoulder, scales, step):  # pragma: no cover (compiled)
    rows, n, d = paths.shape
    m = basis.shape[1]
    out = np.zeros((rows, m, m))
    size = workspace_size(n, d)
    for row in numba.prange(rows):
        work = np.empty(size)
        g0 = np.zeros((n, d))
        g1 = np.zeros((n, d))
        x = paths[row].copy()
        value = row_cost(x, g0, head[row], has_heading, coef, layout[row], edges, n_edges, bounds, items, shoulder,
                         has_bounds, has_shoulder, scales, work)
        if not math.isfinite(value):
            continue
        sq = 0.0
        for j in range(d):
            sq += (x[n - 1, j] - x[0, j]) ** 2
        eps = step * max(math.sqrt(sq), 1e-3)
        for a in range(m):
            for k in range(1, n - 1):
                for j in range(d):
                    x[k, j] = paths[row, k, j] + eps * basis[row, a, k, j]
            row_cost(x, g1, head[row], has_heading, coef, layout[row], edges, n_edges, bounds, items, shoulder,
                     has_bounds, has_shoulder, scales, work)
            for b in range(m):
                acc = 0.0
                for k in range(1, n - 1):
                    for j in range(d):
                        acc += (g1[k, j] - g0[k, j]) * basis[row, b, k, j]
                out[row, a, b] = acc / eps
        for k in range(1, n - 1):
            for j in range(d):
                x[k, j] = paths[row, k, j]
    return out


def precision_factor(precision: Tensor) -> Tensor:
    """``(..., M, M)`` ``F`` with ``F Fᵀ = (P + εI)⁻¹`` for symmetric precisions ``P``, differentiably.

    ``F = L⁻ᵀ`` with ``L`` the Cholesky factor of ``P`` plus a ridge ``ε`` of
    :data:`PRECISION_FLOOR` × its largest diagonal entry, so that every bend
    keeps a finite spread (a bend the cost does not resist is not drawn
    arbitrarily far). Rows that are not finite or not positive definite
    (a path inside a hard constraint) get ``F = I``.
    """
    m = precision.shape[-1]
    eye = torch.eye(m, dtype=precision.dtype)
    finite = precision.isfinite().all(-1).all(-1)[..., None, None]
    precision = torch.where(finite, precision, eye)
    ridge = PRECISION_FLOOR * precision.diagonal(dim1=-2, dim2=-1).amax(-1).clamp(min=1e-300)[..., None, None]
    factor, info = torch.linalg.cholesky_ex(precision + ridge * eye)
    ok = (info == 0)[..., None, None] & finite
    factor = torch.where(ok, factor, eye.expand_as(factor))
    inverse = torch.linalg.solve_triangular(factor.transpose(-1, -2), eye.expand_as(factor), upper=True)
    return torch.where(ok, inverse, eye.expand_as(inverse))


def keep_free(batch: SceneBatch, optimum: Tensor, bend: Tensor, clearance: float) -> Tensor:
    """Draws ``optimum + t · bend`` with the largest ``t`` of :data:`PULL_BACK` that stays in free space:
    inside the workspace and clear of every obstacle inflated by ``clearance`` (touching its boundary is
    allowed), in the first two coordinates.

    Args:
        batch: ``B`` layouts.
        optimum: ``(B, ..., L, D)`` the optima (assumed free).
        bend: ``(B, ..., K, L, D)`` each draw's bend of its optimum.
        clearance: Metres by which obstacles are inflated for the check.

    Returns:
        ``(B, ..., K, L, D)`` the draws (without a gradient to record, written into ``bend``).
    """
    b = optimum.shape[0]
    n_l, d = optimum.shape[-2:]
    k = bend.shape[-3]
    base = optimum.detach().reshape(b, -1, n_l, d)
    polygons = batch.polygons(clearance).offset(-1e-6)
    scale = Blockers(polygons.vertices, polygons.mask).pull_back(
        base, bend.detach().reshape(b, base.shape[1], k, n_l, d), batch.bounds, PULL_BACK)
    scale = scale.to(bend.dtype).reshape(*bend.shape[:-2], 1, 1)
    if torch.is_grad_enabled() and (bend.requires_grad or optimum.requires_grad):
        return optimum.unsqueeze(-3) + scale * bend
    return bend.mul_(scale).add_(optimum.unsqueeze(-3))  # in place: a batch's draws are large


def observed_draws(batch: SceneBatch, optimum: Tensor, basis: Tensor, amplitude: Tensor, fractions: Tensor,
                   clearance: float) -> tuple[Tensor, Tensor]:
    """Points and unit tangents at fractions of arc length of draws kept in free space, in one compiled loop.

    The draws are :func:`keep_free`'s, ``optimum + t Σ_m a_m b_m``; the points
    and tangents are :func:`~legibml.geometry.points_at_arc_length`'s and
    :func:`~legibml.geometry.tangent_at_arc_length`'s (the direction of the
    segment holding the point). Values only.

    Args:
        batch: ``B`` layouts.
        optimum: ``(B, P, T, L, D)`` the optima.
        basis: ``(B, P, T, M, L, D)`` their bends.
        amplitude: ``(B, P, T, K, M)`` each draw's amplitudes.
        fractions: ``(F,)`` in ``[0, 1]``.
        clearance: Metres by which obstacles are inflated for the check.

    Returns:
        ``(B, P, T, K, F, D)`` points and tangents.
    """
    b, p, t, n_l, d = optimum.shape
    k, m = amplitude.shape[-2:]
    polygons = batch.polygons(clearance).offset(-1e-6)
    blockers = Blockers(polygons.vertices, polygons.mask)
    use_torch_threads()
    points, tangents = _observed(float64_array(optimum).reshape(b, p * t, n_l, d),
                                 float64_array(basis).reshape(b, p * t, m, n_l, d),
                                 float64_array(amplitude).reshape(b, p * t, k, m), float64_array(batch.bounds),
                                 np.asarray(PULL_BACK, dtype=np.float64), float64_array(fractions), *blockers.arrays)
    shape = (b, p, t, k, fractions.shape[0], d)
    return (torch.from_numpy(points).reshape(shape).to(optimum.dtype),
            torch.from_numpy(tangents).reshape(shape).to(optimum.dtype))


@njit(parallel=True)
def _observed(base, basis, amplitude, bounds, scales, fractions, convex, counts, concave,
              concave_counts):  # pragma: no cover (compiled)
    """The loop behind :func:`observed_draws`."""
    n_b, n_n, n_l, n_d = base.shape
    n_k, n_m = amplitude.shape[2], amplitude.shape[3]
    n_f = fractions.shape[0]
    points = np.empty((n_b, n_n, n_k, n_f, n_d))
    tangents = np.zeros((n_b, n_n, n_k, n_f, n_d))
    for b in numba.prange(n_b):
        box = bounding_boxes(b, convex, counts)
        bend = np.empty((n_l, n_d))
        path = np.empty((n_l, n_d))
        seg = np.empty(max(n_l - 1, 1))
        before = np.empty(max(n_l - 1, 1))
        for i in range(n_n):
            for k in range(n_k):
                for j in range(n_l):
                    for c in range(n_d):
                        acc = 0.0
                        for a in range(n_m):
                            acc += amplitude[b, i, k, a] * basis[b, i, a, j, c]
                        bend[j, c] = acc
                chosen = scales[-1]
                for t in scales:
                    if bent_clear(b, base[b, i], bend, t, bounds, convex, counts, box, concave, concave_counts):
                        chosen = t
                        break
                total = 0.0
                last_real = 0
                for j in range(n_l):
                    for c in range(n_d):
                        path[j, c] = base[b, i, j, c] + chosen * bend[j, c]
                    if j:
                        sq = 0.0
                        for c in range(n_d):
                            sq += (path[j, c] - path[j - 1, c]) ** 2
                        seg[j - 1] = math.sqrt(sq)
                        before[j - 1] = total
                        total += seg[j - 1]
                        if seg[j - 1] > 0:
                            last_real = j - 1
                for f in range(n_f):  # as geometry.points_at_arc_length finds the segment holding the point
                    target = fractions[f] * total
                    index = -1
                    for j in range(n_l - 1):
                        if before[j] <= target:
                            index += 1
                    index = min(max(index, 0), n_l - 2)
                    if seg[index] <= 0:
                        index = min(index, last_real)
                    local = min(max((target - before[index]) / max(seg[index], 1e-12), 0.0), 1.0)
                    for c in range(n_d):
                        step = path[index + 1, c] - path[index, c]
                        points[b, i, k, f, c] = path[index, c] + local * step
                        if seg[index] > 0:
                            tangents[b, i, k, f, c] = step / seg[index]
    return points, tangents
