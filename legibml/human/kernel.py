"""The learned cost of one trajectory and its gradient, as a compiled function.

:func:`legibml.human.features.trajectory_features`,
:func:`~legibml.human.features.penetration` and
:func:`~legibml.human.features.spacing` define the learned cost as tensor
expressions over a batch; autograd gives their gradient. The trajectory
optimiser evaluates that cost thousands of times for every row of a batch,
so each evaluation's hundred-odd tensor operations, not its arithmetic,
would set its speed. This module is the same cost for one trajectory at a
time, with its gradient written out by the chain rule (reverse mode), as
compiled loops (numba): the optimiser's inner loop
(:mod:`legibml.human.optimiser`) calls :func:`row_cost` directly.

The gradient is with respect to the interior waypoints ``x_1 … x_{L−1}``
(the ends are fixed in the optimisation; their entries are zero). The
tensor expressions stay the definition: tests compare the two on random
trajectories, values and gradients, in free space, among obstacles, for
walking and for reaching.

A batch's geometry reaches the compiled loops as a :class:`PackedContext`
(:func:`pack_context`): plain float64 arrays, one row per layout.

The optimiser's, the tracker's, the cost-to-go tables' and the expansions'
compiled loops inline :func:`row_cost`: their caches are keyed on this
module's source too (:mod:`legibml.compiled`), so an edit here recompiles
them.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
import torch
from torch import Tensor

from legibml.compiled import njit
from legibml.human.features import (
    EXTENSION_SCALE,
    FEATURES,
    PENETRATION_WEIGHT,
    SEGMENT_ROUNDING,
    SMOOTHING,
    TABLE_TOLERANCE,
    Context,
)
from legibml.human.visibility import float64_array, use_torch_threads

# Indices of the features in the cost's weight vector (compile-time constants of the loops).
_LENGTH, _VELOCITY, _ACCELERATION, _JERK = (FEATURES.index(n) for n in ("length", "velocity", "acceleration", "jerk"))
_HEADING, _OBSTACLE, _ITEM, _PROGRESS = (FEATURES.index(n) for n in ("heading", "obstacle", "item", "progress"))
_HEIGHT, _ELBOW_HEIGHT, _ARM_MOTION, _EXTENSION = (
    FEATURES.index(n) for n in ("height", "elbow-height", "arm-motion", "elbow-extension"))
#: Index of the spacing penalty's weight in the compiled cost's coefficients, after the features'.
_SPACING = len(FEATURES)

#: Length of the compiled cost's coefficient vector (:attr:`legibml.human.LearnedModel.coefficients`):
#: the features' weights divided by their scales, then the spacing penalty's weight.
COEFFICIENTS = len(FEATURES) + 1


class PackedContext(NamedTuple):
    """A :class:`~legibml.human.features.Context` as the compiled cost takes it.

    Attributes:
        edges: ``(B, E, 6)`` the obstacle polygons' edges, each ``(a_x, a_y, b_x − a_x, b_y − a_y,
            1 / |b − a|², polygon)`` (the first ``n_edges`` of each layout), metres.
        n_edges: ``(B,)`` edges of each layout.
        bounds: ``(B, 2, 2)`` workspace bounds (``has_bounds`` says whether there are any).
        items: ``(B, M, D)`` item positions (``M`` may be 0).
        shoulder: ``(B, 3)`` the reaching arm's shoulder (``has_shoulder`` says whether there is one).
        has_bounds: Whether the context has bounds.
        has_shoulder: Whether the context has a shoulder (3-D trajectories only).
        scales: ``(σ_o, σ_i, upper arm, forearm)``, metres.
    """

    edges: np.ndarray
    n_edges: np.ndarray
    bounds: np.ndarray
    items: np.ndarray
    shoulder: np.ndarray
    has_bounds: bool
    has_shoulder: bool
    scales: np.ndarray


def pack_context(context: Context, layouts: int, dim: int) -> PackedContext:
    """The arrays of a context of ``layouts`` layouts, for trajectories of dimension ``dim``."""
    if context.polygons is not None:
        edges, n_edges = _edges(float64_array(context.polygons.vertices),
                                np.ascontiguousarray(context.polygons.mask.sum(-1).numpy().astype(np.int64)))
    else:
        edges, n_edges = np.zeros((layouts, 0, 6)), np.zeros(layouts, dtype=np.int64)
    bounds = np.zeros((layouts, 2, 2)) if context.bounds is None else float64_array(context.bounds)
    items = np.zeros((layouts, 0, dim)) if context.items is None else float64_array(context.items)
    shoulder = np.zeros((layouts, 3)) if context.shoulder is None else float64_array(context.shoulder)
    scales = np.array([context.obstacle_scale, context.item_scale, context.upper_arm, context.forearm])
    return PackedContext(edges, n_edges, bounds, items, shoulder, context.bounds is not None,
                         context.shoulder is not None and dim == 3, scales)


@njit()
def _edges(vertices, counts):  # pragma: no cover (compiled)
    """The edges of polygons ``(B, O, V, 2)`` with ``counts`` ``(B, O)`` vertices, as :class:`PackedContext` holds them."""
    n_b, n_o = counts.shape
    n_edges = counts.sum(1)
    edges = np.zeros((n_b, max(n_edges.max(), 0) if n_b else 0, 6))
    for b in range(n_b):
        e = 0
        for o in range(n_o):
            count = counts[b, o]
            for i in range(count):
                j = (i + 1) % count
                ax, ay = vertices[b, o, i, 0], vertices[b, o, i, 1]
                abx, aby = vertices[b, o, j, 0] - ax, vertices[b, o, j, 1] - ay
                edges[b, e, 0], edges[b, e, 1], edges[b, e, 2], edges[b, e, 3] = ax, ay, abx, aby
                edges[b, e, 4] = 1.0 / max(abx * abx + aby * aby, 1e-18)
                edges[b, e, 5] = o
                e += 1
    return edges, n_edges


def cost_and_gradient(
    waypoints: Tensor, context: Context, coefficients: Tensor, heading: Tensor | None = None, source: bool = False
) -> tuple[Tensor, Tensor]:
    """The cost of trajectories and its gradient in their interior waypoints, by the compiled function.

    Args:
        waypoints: ``(B, R, L + 1, D)`` trajectories, metres.
        context: Geometry of the ``B`` layouts.
        coefficients: ``(COEFFICIENTS,)`` the cost's coefficients
            (:attr:`legibml.human.LearnedModel.coefficients`).
        heading: ``(B, R, D)`` incoming unit headings, or ``None``.
        source: Also give the gradient in the first waypoint.

    Returns:
        ``(B, R)`` costs (features and penalties, as
        :meth:`legibml.human.LearnedModel.cost`) and ``(B, R, L + 1, D)``
        their gradients (zero at the ends, but at the first with ``source``).
    """
    check_coefficients(coefficients)
    b, r, n, d = waypoints.shape
    paths = float64_array(waypoints).reshape(b * r, n, d)
    head = np.zeros((b * r, d)) if heading is None else float64_array(heading).reshape(b * r, d)
    layout = np.repeat(np.arange(b, dtype=np.int64), r)
    use_torch_threads()
    values, grads = _costs(paths, head, heading is not None, layout, float64_array(coefficients),
                           *pack_context(context, b, d), source)
    return torch.from_numpy(values).reshape(b, r), torch.from_numpy(grads).reshape(b, r, n, d)


def check_coefficients(coefficients: Tensor) -> None:
    """Refuse a coefficient vector of the wrong length (the compiled loops do not check their indices)."""
    if tuple(coefficients.shape) != (COEFFICIENTS,):
        raise ValueError(f"the compiled cost takes {COEFFICIENTS} coefficients (the features' weights divided by "
                         f"their scales, then the spacing weight), got shape {tuple(coefficients.shape)}")


@njit(parallel=True)
def _costs(paths, head, has_heading, layout, coef, edges, n_edges, bounds, items, shoulder, has_bounds,
           has_shoulder, scales, source):  # pragma: no cover (compiled)
    rows, n, d = paths.shape
    values = np.empty(rows)
    grads = np.zeros((rows, n, d))
    size = workspace_size(n, d)
    for row in numba.prange(rows):
        work = np.empty(size)
        values[row] = row_cost(paths[row], grads[row], head[row], has_heading, coef, layout[row], edges,
                               n_edges, bounds, items, shoulder, has_bounds, has_shoulder, scales, work, source)
    return values, grads


@njit()
def workspace_size(n: int, d: int) -> int:
    """Length of the float64 scratch buffer :func:`row_cost` takes, for ``n`` waypoints in ``d`` dimensions."""
    return 2 * (n - 1) * (d + 1) + 2 * max(n - 2, 1) * d + n * (d + 23) + 27


@njit(inline="always")
def _take(buf, offset, size):  # pragma: no cover (compiled)
    """The next ``size`` floats of a scratch buffer, and the offset after them."""
    return buf[offset:offset + size], offset + size


@njit(inline="always")
def _softplus(z):  # pragma: no cover (compiled)
    """torch's ``softplus(z, beta=200)`` (linear above its threshold 20) and its derivative."""
    bz = 200.0 * z
    if bz > 20.0:
        return z, 1.0
    return math.log1p(math.exp(bz)) / 200.0, 1.0 / (1.0 + math.exp(-bz))


@njit()
def elbow_posture(hand, shoulder, upper, fore, elbow, jac, gflex, tmp):  # pragma: no cover (compiled)
    """The elbow and flexion of :func:`legibml.human.features.elbow_posture`, with their Jacobians.

    Args:
        hand: ``(3,)`` hand position, metres.
        shoulder: ``(3,)`` shoulder position, metres.
        upper: Upper-arm length, metres.
        fore: Forearm length, metres.
        elbow: ``(3,)`` output: the elbow.
        jac: ``(3, 3)`` output: ``∂elbow/∂hand``.
        gflex: ``(3,)`` output: ``∂flexion/∂hand``.
        tmp: ``(3, 3, 3)`` scratch.

    Returns:
        The flexion, radians.
    """
    a, b = upper, fore
    v0, v1, v2 = hand[0] - shoulder[0], hand[1] - shoulder[1], hand[2] - shoulder[2]
    sq = v0 * v0 + v1 * v1 + v2 * v2
    dist = math.sqrt(sq)
    inv_d = 1.0 / dist if sq > 0 else 0.0
    g0, g1, g2 = v0 * inv_d, v1 * inv_d, v2 * inv_d  # ∂dist/∂hand
    lo, hi = abs(a - b) * 1.001 + 1e-6, (a + b) * 0.999
    s1, ds1 = _softplus(dist - lo)
    s2, ds2 = _softplus(hi - (lo + s1))
    dd = hi - s2  # the distance kept within the arm's range
    ddd = ds2 * ds1  # ∂dd/∂dist
    inv = 1.0 / max(dist, 1e-9)
    n = (v0 * inv, v1 * inv, v2 * inv)
    jn = tmp[0]  # ∂n/∂hand
    for i in range(3):
        for j in range(3):
            jn[i, j] = (inv if i == j else 0.0) - (n[i] * n[j] * inv if dist > 1e-9 else 0.0)
    along = (dd * dd + a * a - b * b) / (2 * dd)
    dalong = (0.5 - (a * a - b * b) / (2 * dd * dd)) * ddd
    rad2 = a * a - along * along
    if rad2 > 1e-12:
        radius = math.sqrt(rad2)
        drad = -along / radius * dalong
    else:
        radius = 1e-6
        drad = 0.0
    # u = (down − (down·n) n) / |…| with down = −e_z, so the unnormalised u is down + n_z n.
    r0, r1, r2 = n[2] * n[0], n[2] * n[1], n[2] * n[2] - 1.0
    size = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    uinv = 1.0 / max(size, 1e-9)
    u = (r0 * uinv, r1 * uinv, r2 * uinv)
    jraw = tmp[1]  # ∂u_raw/∂n, then ∂u/∂n
    for i in range(3):
        for j in range(3):
            jraw[i, j] = (n[2] if i == j else 0.0) + (n[i] if j == 2 else 0.0)
    ju = tmp[2]
    for i in range(3):
        for j in range(3):
            ju[i, j] = (uinv if i == j else 0.0) - (u[i] * u[j] * uinv if size > 1e-9 else 0.0)
    for i in range(3):  # ∂u/∂n = ju · jraw, kept in tmp[1] row by row
        c0 = ju[i, 0] * jraw[0, 0] + ju[i, 1] * jraw[1, 0] + ju[i, 2] * jraw[2, 0]
        c1 = ju[i, 0] * jraw[0, 1] + ju[i, 1] * jraw[1, 1] + ju[i, 2] * jraw[2, 1]
        c2 = ju[i, 0] * jraw[0, 2] + ju[i, 1] * jraw[1, 2] + ju[i, 2] * jraw[2, 2]
        ju[i, 0], ju[i, 1], ju[i, 2] = c0, c1, c2
    gd = (g0, g1, g2)
    for i in range(3):
        elbow[i] = shoulder[i] + along * n[i] + radius * u[i]
        for j in range(3):
            jux = ju[i, 0] * jn[0, j] + ju[i, 1] * jn[1, j] + ju[i, 2] * jn[2, j]  # ∂u/∂hand
            jac[i, j] = (n[i] * dalong + u[i] * drad) * gd[j] + along * jn[i, j] + radius * jux
    cos = (a * a + b * b - dd * dd) / (2 * a * b)
    if -1 + 1e-9 < cos < 1 - 1e-9:
        dcos = -dd / (a * b)
    else:
        cos = min(max(cos, -1 + 1e-9), 1 - 1e-9)
        dcos = 0.0
    factor = dcos / math.sqrt(1.0 - cos * cos) * ddd
    for j in range(3):
        gflex[j] = factor * gd[j]
    return math.pi - math.acos(cos)


@njit()
def _obstacle_nearness(px, py, edges, n_edges, layout):  # pragma: no cover (compiled)
    """Soft distance of a point to layout ``layout``'s obstacle edges, its gradient, and whether it is inside one.

    The soft minimum of :func:`legibml.human.features.obstacle_distance`
    (log-sum-exp at temperature :data:`SMOOTHING`; edges farther than
    ``60 · SMOOTHING`` beyond the nearest, which weigh below ``e^−60``, are
    left out), accumulated in one pass over the edges; inside is the
    even–odd rule per polygon (a polygon's edges are consecutive).

    Returns:
        ``(distance, ∂/∂x, ∂/∂y, inside, any_edge)``.
    """
    best = math.inf
    total = 0.0
    gx = gy = 0.0
    inside = False
    crossings = 0
    count = n_edges[layout]
    for e in range(count):
        ax, ay, abx, aby, inv_len2 = (edges[layout, e, 0], edges[layout, e, 1], edges[layout, e, 2],
                                      edges[layout, e, 3], edges[layout, e, 4])
        apx, apy = px - ax, py - ay
        t = min(max((apx * abx + apy * aby) * inv_len2, 0.0), 1.0)
        ex, ey = apx - t * abx, apy - t * aby
        sq = ex * ex + ey * ey
        dist = math.sqrt(sq)
        inv = 1.0 / dist if sq > 0 else 0.0
        if dist < best:  # rescale the running sums to the new minimum
            scale = math.exp((dist - best) / SMOOTHING) if best < math.inf else 0.0
            total, gx, gy = total * scale + 1.0, gx * scale + ex * inv, gy * scale + ey * inv
            best = dist
        elif dist - best < 60.0 * SMOOTHING:
            weight = math.exp(-(dist - best) / SMOOTHING)
            total += weight
            gx += weight * ex * inv
            gy += weight * ey * inv
        by = ay + aby
        if (ay > py) != (by > py):
            tt = (py - ay) / (aby if aby != 0 else 1.0)
            if px < ax + tt * abx:
                crossings += 1
        if e == count - 1 or edges[layout, e + 1, 5] != edges[layout, e, 5]:  # the polygon's last edge
            if crossings % 2 == 1:
                inside = True
            crossings = 0
    if best == math.inf:
        return math.inf, 0.0, 0.0, False, False
    return best - SMOOTHING * math.log(total), gx / total, gy / total, inside, True


@njit(inline="always")
def waypoint_terms(p, gpoint, grad, elbow, jelbow, gflexion, tmp, penalty, coef, layout, edges, n_edges, bounds,
                   items, keep, shoulder, has_bounds, arm, reach_limit, scales):  # pragma: no cover (compiled)
    """The per-waypoint terms of :func:`row_cost` at one waypoint ``p`` ``(D,)``.

    Adds ``∂a/∂p`` of the waypoint's length-weighted features ``a`` into
    ``gpoint`` ``(D,)`` and the hard-constraint penalty's gradient into
    ``grad`` ``(D,)``; for an arm (``arm``), writes the elbow ``(3,)``, its
    Jacobian ``(3, 3)`` and the flexion's gradient ``(3,)`` (``tmp`` is
    ``(3, 3, 3)`` scratch). ``keep`` ``(M,)`` says which items count, and
    ``reach_limit`` is the distance from ``shoulder`` beyond which a hand is
    penalised.

    Returns:
        ``a``, the flexion (0 without an arm), and ``penalty`` plus the waypoint's penalty.
    """
    d = p.shape[0]
    sigma_o, sigma_i, upper, fore = scales[0], scales[1], scales[2], scales[3]
    c_obs, c_item, c_height = coef[_OBSTACLE], coef[_ITEM], coef[_HEIGHT]
    c_eh, c_ext = coef[_ELBOW_HEIGHT], coef[_EXTENSION]
    point = 0.0
    for j in range(d):
        gpoint[j] = 0.0
    # Obstacles: nearness feature and penetration.
    dist, gx, gy, inside, any_edge = _obstacle_nearness(p[0], p[1], edges, n_edges, layout)
    if any_edge:
        near = math.exp(-dist / sigma_o)
        point += c_obs * near
        gpoint[0] += -c_obs * near / sigma_o * gx
        gpoint[1] += -c_obs * near / sigma_o * gy
        if inside and dist > 0:
            penalty += dist * dist
            grad[0] += PENETRATION_WEIGHT * 2 * dist * gx
            grad[1] += PENETRATION_WEIGHT * 2 * dist * gy
    # Items other than the start's and the goal's (a term below e^−60 of its weight is left out).
    for m in range(items.shape[1]):
        if keep[m]:
            sq = 0.0
            for j in range(d):
                sq += (p[j] - items[layout, m, j]) ** 2
            z = sq / (sigma_i * sigma_i)
            if z < 60.0:
                near = math.exp(-z)
                point += c_item * near
                for j in range(d):
                    gpoint[j] += -c_item * near * 2 * (p[j] - items[layout, m, j]) / (sigma_i * sigma_i)
    # The workspace bounds.
    if has_bounds:
        for j in range(2):
            if p[j] < bounds[layout, 0, j]:
                out = bounds[layout, 0, j] - p[j]
                penalty += out * out
                grad[j] -= PENETRATION_WEIGHT * 2 * out
            elif p[j] > bounds[layout, 1, j]:
                out = p[j] - bounds[layout, 1, j]
                penalty += out * out
                grad[j] += PENETRATION_WEIGHT * 2 * out
    if d == 3:
        point += c_height * p[2]
        gpoint[2] += c_height
        below = -TABLE_TOLERANCE - p[2]
        if below > 0:
            penalty += below * below
            grad[2] -= PENETRATION_WEIGHT * 2 * below
    flexion = 0.0
    if arm:
        flexion = elbow_posture(p, shoulder, upper, fore, elbow, jelbow, gflexion, tmp)
        point += c_eh * (elbow[2] - shoulder[2])
        extension = math.exp(-flexion / EXTENSION_SCALE)
        point += c_ext * extension
        for j in range(3):
            gpoint[j] += c_eh * jelbow[2, j] - c_ext * extension / EXTENSION_SCALE * gflexion[j]
        r2 = 0.0
        for j in range(3):
            r2 += (p[j] - shoulder[j]) ** 2
        reach = math.sqrt(r2)
        if reach > reach_limit:
            beyond = reach - reach_limit
            penalty += beyond * beyond
            for j in range(3):
                grad[j] += PENETRATION_WEIGHT * 2 * beyond * (p[j] - shoulder[j]) / reach
    return point, flexion, penalty


@njit()
def row_cost(x, grad, heading, has_heading, coef, layout, edges, n_edges, bounds, items, shoulder, has_bounds,
             has_shoulder, scales, work, source=False):  # pragma: no cover (compiled)
    """The learned cost of one trajectory and, into ``grad``, its gradient in the interior waypoints.

    Args:
        x: ``(L + 1, D)`` waypoints, metres.
        grad: ``(L + 1, D)`` output: ``∂C/∂x`` (zero at the ends, but at ``x_0`` with ``source``).
        heading: ``(D,)`` incoming unit heading (used when ``has_heading``).
        has_heading: Whether the heading feature is on.
        coef: ``(COEFFICIENTS,)`` weights divided by feature scales, then the spacing weight.
        layout: The row's layout in the packed context.
        edges, n_edges, bounds, items, shoulder, has_bounds, has_shoulder, scales:
            The :class:`PackedContext`.
        work: A float64 scratch buffer of at least :func:`workspace_size` ``(L + 1, D)`` entries.
        source: Also give the gradient in the source ``x_0`` (the cost-to-go's derivative
            in its source, by the envelope theorem, when ``x`` is optimal).

    Returns:
        The cost: ``Σ_i coef_i f_i(x) + penalty(x) + spacing(x)``.
    """
    n, d = x.shape
    segs = n - 1
    big = float(segs)
    sigma_i, upper, fore = scales[1], scales[2], scales[3]
    grad[:, :] = 0.0
    m2 = max(n - 2, 1)
    flat, at = _take(work, 0, segs * d)
    dx = flat.reshape((segs, d))
    flat, at = _take(work, at, segs * d)
    gdx = flat.reshape((segs, d))
    seg, at = _take(work, at, segs)
    root, at = _take(work, at, segs)
    flat, at = _take(work, at, m2 * d)
    d2 = flat.reshape((m2, d))
    flat, at = _take(work, at, m2 * d)
    gd2 = flat.reshape((m2, d))
    point, at = _take(work, at, n)
    flat, at = _take(work, at, n * d)
    gpoint = flat.reshape((n, d))
    togo, at = _take(work, at, n)
    gtogo, at = _take(work, at, n)
    flat, at = _take(work, at, n * 3)
    elbows = flat.reshape((n, 3))
    flexions, at = _take(work, at, n)
    flat, at = _take(work, at, n * 9)
    jelbow = flat.reshape((n, 3, 3))
    flat, at = _take(work, at, n * 3)
    gflexion = flat.reshape((n, 3))
    flat, at = _take(work, at, n * 3)
    ge = flat.reshape((n, 3))
    gth, at = _take(work, at, n)
    flat, at = _take(work, at, 27)
    tmp = flat.reshape((3, 3, 3))
    total = 0.0
    # Smoothness: length, velocity, acceleration, jerk.
    c_len, c_vel, c_acc, c_jerk = coef[_LENGTH], coef[_VELOCITY], coef[_ACCELERATION], coef[_JERK]
    velocity = acceleration = jerk = length = 0.0
    for k in range(segs):
        sq = 0.0
        for j in range(d):
            dx[k, j] = x[k + 1, j] - x[k, j]
            sq += dx[k, j] * dx[k, j]
        root[k] = math.sqrt(sq + SEGMENT_ROUNDING * SEGMENT_ROUNDING)
        seg[k] = root[k] - SEGMENT_ROUNDING
        length += seg[k]
        velocity += sq
        for j in range(d):
            gdx[k, j] = 2 * c_vel * big * dx[k, j]
    for k in range(segs - 1):
        for j in range(d):
            d2[k, j] = dx[k + 1, j] - dx[k, j]
            acceleration += d2[k, j] * d2[k, j]
            gd2[k, j] = 2 * c_acc * big**3 * d2[k, j]
    for k in range(segs - 2):
        for j in range(d):
            d3 = d2[k + 1, j] - d2[k, j]
            jerk += d3 * d3
            g3 = 2 * c_jerk * big**5 * d3
            gd2[k + 1, j] += g3
            gd2[k, j] -= g3
    for k in range(segs - 1):
        for j in range(d):
            gdx[k + 1, j] += gd2[k, j]
            gdx[k, j] -= gd2[k, j]
    total += c_len * length + c_vel * big * velocity + c_acc * big**3 * acceleration + c_jerk * big**5 * jerk
    # Heading: the first segment against the incoming heading (the ends are fixed, so the chord is too).
    if has_heading:
        c_head = coef[_HEADING]
        chord_sq = 0.0
        for j in range(d):
            chord_sq += (x[segs, j] - x[0, j]) ** 2
        chord = math.sqrt(chord_sq) / big
        turn = along = 0.0
        for j in range(d):
            kink = x[1, j] - x[0, j] - heading[j] * chord
            turn += kink * kink
            along += kink * heading[j]
            grad[1, j] += c_head * 2 * big**3 * kink
            grad[0, j] -= c_head * 2 * big**3 * kink
        total += c_head * big**3 * turn
        if chord > 0:  # the chord |x_L − x_0| / L moves with the source
            for j in range(d):
                grad[0, j] += c_head * 2 * big**3 * along * (x[segs, j] - x[0, j]) / (big * big * chord)
    # Progress: moving away from the goal x_L.
    c_prog = coef[_PROGRESS]
    for k in range(n):
        sq = 0.0
        for j in range(d):
            sq += (x[k, j] - x[segs, j]) ** 2
        togo[k] = math.sqrt(sq)
        gtogo[k] = 0.0
    progress = 0.0
    for k in range(segs):
        away = togo[k + 1] - togo[k]
        smooth = math.sqrt(away * away + SMOOTHING * SMOOTHING)
        progress += 0.5 * (away + smooth)
        g = c_prog * 0.5 * (1.0 + away / smooth)
        gtogo[k + 1] += g
        gtogo[k] -= g
    total += c_prog * progress
    for k in range(segs):
        if togo[k] > 0:
            for j in range(d):
                grad[k, j] += gtogo[k] * (x[k, j] - x[segs, j]) / togo[k]
    # The length-weighted features: Σ ℓ_k a_k, a_k their weighted sum at waypoint k; and the penalty.
    c_arm = coef[_ARM_MOTION]
    penalty = 0.0
    n_items = items.shape[1]
    arm = d == 3 and has_shoulder
    s = shoulder[layout]
    reach_limit = upper + fore
    if arm:
        for k in (0, segs):
            r2 = 0.0
            for j in range(3):
                r2 += (x[k, j] - s[j]) ** 2
            reach_limit = max(reach_limit, math.sqrt(r2))
    keep = np.empty(n_items, dtype=np.bool_)  # an item at neither end (not the start's or the goal's)
    for m in range(n_items):
        end = math.inf
        for e in (0, segs):
            sq = 0.0
            for j in range(d):
                sq += (x[e, j] - items[layout, m, j]) ** 2
            end = min(end, sq)
        keep[m] = end > sigma_i * sigma_i
    for k in range(n):
        point[k], flexions[k], penalty = waypoint_terms(
            x[k], gpoint[k], grad[k], elbows[k], jelbow[k], gflexion[k], tmp, penalty, coef, layout, edges,
            n_edges, bounds, items, keep, s, has_bounds, arm, reach_limit, scales)
    # ℓ_0 = s_0, ℓ_k = (s_{k−1} + s_k) / 2, ℓ_L = s_{L−1}.
    weighted = seg[0] * point[0] + seg[segs - 1] * point[segs]
    for k in range(1, segs):
        weighted += 0.5 * (seg[k - 1] + seg[k]) * point[k]
    total += weighted + PENETRATION_WEIGHT * penalty
    for k in range(segs):
        mid = seg[0] if k == 0 else 0.5 * (seg[k - 1] + seg[k])
        for j in range(d):
            grad[k, j] += mid * gpoint[k, j]
    # Spacing: w · L Σ (s_k − s̄)²; its derivative in s_k is 2 w L (s_k − s̄) (the s̄ terms sum to zero).
    c_space = coef[_SPACING]
    mean_seg = length / big
    if c_space != 0.0:
        uneven = 0.0
        for k in range(segs):
            uneven += (seg[k] - mean_seg) ** 2
        total += c_space * big * uneven
    for k in range(segs):  # ∂/∂s_k, then through s_k = |Δx_k| (rounded)
        gs = c_len + 0.5 * (point[k] + point[k + 1])
        if c_space != 0.0:
            gs += 2 * c_space * big * (seg[k] - mean_seg)
        if k == 0:
            gs += 0.5 * point[0]
        if k == segs - 1:
            gs += 0.5 * point[segs]
        for j in range(d):
            gdx[k, j] += gs * dx[k, j] / root[k]
    # Arm motion: joint-space effort between consecutive waypoints.
    if arm:
        ge[:, :] = 0.0
        gth[:] = 0.0
        motion = 0.0
        for k in range(segs):
            for j in range(3):
                de = elbows[k + 1, j] - elbows[k, j]
                motion += de * de
                ge[k + 1, j] += 2 * c_arm * big * de
                ge[k, j] -= 2 * c_arm * big * de
            dth = upper * (flexions[k + 1] - flexions[k])
            motion += dth * dth
            gth[k + 1] += 2 * c_arm * big * dth * upper
            gth[k] -= 2 * c_arm * big * dth * upper
        total += c_arm * big * motion
        for k in range(segs):
            for j in range(3):
                acc = gth[k] * gflexion[k, j]
                for i in range(3):
                    acc += ge[k, i] * jelbow[k, i, j]
                grad[k, j] += acc
    for k in range(segs):  # Δx_k = x_{k+1} − x_k
        for j in range(d):
            grad[k + 1, j] += gdx[k, j]
            grad[k, j] -= gdx[k, j]
    for j in range(d):
        if not source:
            grad[0, j] = 0.0
        grad[segs, j] = 0.0
    return total
