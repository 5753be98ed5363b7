"""The learned reaching model's optimal costs to fixed goals, tabulated once per layout: an update is a lookup.

A robot's goal predictor asks, many times a second, for the optimal cost
``V(Q, h → g)`` from the hand's position ``Q``, moving along the unit
heading ``h``, to each goal ``g`` of a fixed layout. Solving each of those
trajectory optimisations online takes a few hundred microseconds a goal.
This module tabulates them on load instead.

**The decomposition.** The learned cost of a trajectory ``x_0 … x_L`` is a
sum over its segments ``(x_k, x_{k+1})`` and waypoints, except for the
acceleration and jerk features (which couple three and four waypoints),
the heading feature (which couples ``x_0``, ``x_1`` and the chord), the
item feature (which leaves out the items at the two ends) and the spacing
penalty (which compares every segment with their mean). When the
acceleration, jerk and item weights are negligible and the model has no
spacing penalty (:func:`decomposable`),
dynamic programming splits the optimal cost at the first free waypoint:

    V(Q, h → g) = min over x_1 of  D(Q, x_1; h) + T(x_1),

where ``T(x_1)`` is the optimal cost of the *tail*, the trajectory
``x_1, x_1, x_2 … x_L = g`` (its first segment has length 0) over
``x_2 … x_{L−1}``, and ``D`` is the first segment's share: length,
velocity, heading, progress, arm motion, the length-weighted features of
``Q`` and half of ``x_1``'s, and the penalties of ``Q`` and ``x_1``. ``T``
depends on neither ``Q`` nor ``h``: the heading, a person-dependent input
of two more dimensions, enters only ``D``, which is in closed form. So a
layout needs one 3-D table of ``T`` per goal, solved once on a grid over
the workspace (:func:`_tails`: each grid column warm-started from the node
below it), and an update minimises ``D + T̃`` over ``x_1`` alone (3
variables, Newton), with ``T̃`` the tricubic Catmull-Rom interpolant of the
table. The split is exact where the arm's reach limit is the same for the
trajectory and its tail: ``Q`` and ``x_1`` within ``max(arm, |g − s|)``
of the shoulder ``s``.

**Where it holds.** A table covers a layout without obstacles, over its
grid: the layout's bounds within :data:`REGION` of its start and goals,
from ``−TABLE_TOLERANCE`` to ``top`` metres above the table. ``T`` is
tabulated less the cone ``κ |x_1 − g|`` it has at the goal
(:func:`cone_slopes`) and less the penalties of the tail's first two
waypoints (``D`` adds ``x_1``'s), and one node beyond the grid on every
side holds a quadratic extrapolation, so the interpolant stays smooth at
the goal, at the table's surface and at the bounds. Where ``x_1``'s
minimum is off the grid (or at its edge), beyond the arm's reach, and for
a model whose cost does not decompose, :meth:`CostToGoTable.cost_to_go`
says so per goal and the caller solves the trajectory as before
(:class:`~legibml.human.tracker.CostTracker`). How close the table's costs
come to the converged optimiser is tested, and measured on held-out
recordings by ``benchmarks/predictor.py``.
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np

from legibml.compiled import njit
from legibml.human.features import PENETRATION_WEIGHT, SEGMENT_ROUNDING, SMOOTHING, TABLE_TOLERANCE
from legibml.human.kernel import (
    _ACCELERATION,
    _ARM_MOTION,
    _HEADING,
    _ITEM,
    _JERK,
    _LENGTH,
    _PROGRESS,
    _VELOCITY,
    PackedContext,
    pack_context,
    waypoint_terms,
    workspace_size,
)
from legibml.human.learned import LearnedModel
from legibml.human.optimiser import ARMIJO, BACKTRACKS, MEMORY, RELATIVE_TOLERANCE, TOLERANCE, lbfgs, preconditioner
from legibml.human.visibility import use_torch_threads
from legibml.scene import SceneBatch

#: Warm-start slots a table keeps (:meth:`CostToGoTable.cost_to_go`).
SLOTS = 2

_NO_HEADING = np.zeros(3)

#: A weight term below this (its coefficient times the largest power of ``L`` it carries) counts as zero
#: for :func:`decomposable`: the terms the split leaves out then move a cost by less than about this.
NEGLIGIBLE = 1e-9

#: Grid spacing of the tables, metres.
SPACING = 0.03

#: Height of the tables' top above the table, metres (the shipped reaching data stay below 0.1 m).
TOP = 0.12

#: Metres the grid reaches beyond the layout's start and goals (within its bounds).
REGION = 0.15

#: L-BFGS iterations of a tail solve (each stops earlier at the optimiser's tolerances).
TAIL_ITERATIONS = 400

#: Relative decrease at which a tail solve stops (moves a table's values by about 1e-4 at most).
TAIL_RELATIVE_TOLERANCE = 1e-7

#: Metres: a last minimum with x_1 closer to its source than this may sit at the first segment's kink.
STUCK = 1e-4

#: Newton iterations of an update's minimisation over the first free waypoint.
FIRST_ITERATIONS = 30

#: An update's minimisation stops when the Newton step would lower the cost by less than about half this
#: (5e-6 in cost moves a probability by about 1e-5 at β 6.6).
FIRST_DECREMENT = 1e-5


def decomposable(model: LearnedModel) -> bool:
    """Whether the model's cost splits at the first free waypoint (the module docstring): 3-D, no spacing
    penalty (it couples every segment through their mean), and the acceleration, jerk and item terms negligible."""
    if model.dim != 3 or model.spacing:
        return False
    coef = (model.weights / model.scales).double().numpy()
    big = float(model.waypoints)
    terms = (abs(coef[_ACCELERATION]) * big**3, abs(coef[_JERK]) * big**5, abs(coef[_ITEM]))
    return max(terms) < NEGLIGIBLE


def tabulable(model: object, scene: SceneBatch) -> bool:
    """Whether :class:`CostToGoTable` covers the model in the layout: a learned reaching model whose cost
    decomposes, one layout with bounds and a shoulder, and no obstacles."""
    if not (isinstance(model, LearnedModel) and decomposable(model)) or scene.size != 1:
        return False
    context = model.context(scene)
    obstacles = context.polygons is not None and bool(context.polygons.mask.any())
    return context.bounds is not None and context.shoulder is not None and not obstacles


class CostToGoTable:
    """Tabulated optimal costs from any point of one free-space layout to fixed goals.

    Each :meth:`cost_to_go` starts its minimisations where the last one of
    the same *slot* ended: a slot follows one stream of sources (the
    predictor keeps one for a reach's start and one for its current point,
    :meth:`follow` hands one's minima to the other).

    Args:
        model: The learned reaching model (:func:`decomposable`).
        scene: One layout (``B = 1``) without obstacles, with bounds; its
            start and items place the grid.
        goals: ``(G, 3)`` goal points in the model's frame.
        spacing: Grid spacing, metres.
        top: Height of the grid's top above the table, metres.

    Attributes:
        values: ``(G, nx, ny, nz)`` each goal's tabulated ``T`` (less its
            cone and its first waypoints' penalties), margins included.
        slopes: ``(G,)`` each goal's cone slope ``κ``.
        origin: ``(3,)`` the first node, metres: a margin node, one spacing
            outside the grid's region.
        shape: Nodes along x, y and z, margins included.
        seconds: Wall-clock seconds the tables took to solve.

    Raises:
        ValueError: The model and layout are not :func:`tabulable`, or
            ``goals`` is not ``(G, 3)``.
    """

    def __init__(self, model: LearnedModel, scene: SceneBatch, goals: np.ndarray, spacing: float = SPACING,
                 top: float = TOP) -> None:
        if not tabulable(model, scene):
            raise ValueError("a cost-to-go table needs a learned reaching model whose cost decomposes and one layout "
                             "with bounds, a shoulder and no obstacles")
        self.goals = np.ascontiguousarray(np.asarray(goals, dtype=np.float64))
        if self.goals.ndim != 2 or self.goals.shape[1] != 3:
            raise ValueError(f"goals must be (G, 3), got {self.goals.shape}")
        # The item weight is negligible (decomposable): the tables and their lookups leave the items out.
        self.context: PackedContext = pack_context(model.context(scene), 1, 3)._replace(items=np.zeros((1, 0, 3)))
        self.coefficients = np.ascontiguousarray(model.coefficients.double().numpy())
        self.segments = model.waypoints
        # The grid: the layout's bounds around its start and goals (widened by REGION), from the table's
        # tolerance up to `top`; one more node on every side holds the margin the stencil needs.
        bounds = self.context.bounds[0]
        start = np.append(scene.start[0].double().numpy(), 0.0)
        points = np.concatenate([self.goals, start[None]])
        self.spacing = float(spacing)
        low = np.maximum(bounds[0], points[:, :2].min(0) - REGION)
        high = np.minimum(bounds[1], points[:, :2].max(0) + REGION)
        low, high = np.append(low, -TABLE_TOLERANCE), np.append(high, float(top))
        inner = [int(math.ceil((h - lo) / self.spacing - 1e-9)) + 1 for lo, h in zip(low, high)]
        self.origin = low - self.spacing
        self.shape = tuple(count + 2 for count in inner)
        a, b = model.metric_terms(self.segments, False)
        started = time.perf_counter()
        use_torch_threads()
        self.values, self.slopes = _tails(
            self.goals, self.origin, self.spacing, np.array(self.shape, dtype=np.int64), np.ascontiguousarray(a[1:, 1:]),
            np.ascontiguousarray(b[1:, 1:]), self.coefficients, *self.context, TAIL_ITERATIONS)
        for axis in (1, 2, 3):  # the margins: quadratic extrapolation of the three nodes inside, axis by axis
            values = np.moveaxis(self.values, axis, 0)
            values[0] = 3 * values[1] - 3 * values[2] + values[3]
            values[-1] = 3 * values[-2] - 3 * values[-3] + values[-4]
        self.seconds = time.perf_counter() - started
        # Per slot (a stream of sources, e.g. a reach's start and its current point): each goal's last
        # x_1 − source, where the next minimisation starts (nan: none yet).
        self._first = np.full((SLOTS, len(self.goals), 3), np.nan)

    def cost_to_go(self, source: np.ndarray, heading: np.ndarray | None, slot: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``(G,)`` optimal costs from ``source`` ``(3,)`` moving along ``heading`` (``None``: none), and ``(G,)``
        whether each is the table's (``False``: off its grid or where the split does not hold: solve it).

        Each goal's minimisation starts where the slot's last one ended
        (shifted to ``source``); a slot follows one stream of sources.
        """
        source = np.ascontiguousarray(source, dtype=np.float64)
        head = _NO_HEADING if heading is None else np.ascontiguousarray(heading, dtype=np.float64)
        return _costs_to_go(source, head, heading is not None, self.goals, self.values, self.slopes, self.origin,
                            self.spacing, self._first[slot], self.coefficients, float(self.segments), *self.context)

    def follow(self, slot: int, other: int) -> None:
        """Start ``slot``'s next minimisations where ``other``'s last ones ended."""
        self._first[slot] = self._first[other]


@njit(parallel=True)
def _tails(goals, origin, spacing, shape, a, b, coef, edges, n_edges, bounds, items, shoulder, has_bounds,
           has_shoulder, scales, iterations):  # pragma: no cover (compiled)
    """``(G, nx, ny, nz)`` the tails' optimal costs ``T`` at the grid's inner nodes (the margins are left
    for the caller), for each goal, and ``(G,)`` each goal's cone slope (:func:`cone_slopes`).

    Each column of nodes (fixed goal, x and y) is solved upwards: its first
    node from the straight line, the second from the first's optimum shifted
    by the step, each later one from the two nodes below's optima
    extrapolated; parallel over columns.
    """
    n_g = goals.shape[0]
    nx, ny, nz = shape[0], shape[1], shape[2]
    mx, my = nx - 2, ny - 2  # the inner columns
    segs = a.shape[0] + 2  # the tail's free waypoints are x_2 … x_{L−1}: its metric drops x_1's row and column
    n = segs + 1
    values = np.zeros((n_g, nx, ny, nz))
    slopes = cone_slopes(goals, coef, bounds, items, shoulder, has_bounds, scales)
    size = workspace_size(n, 3)
    head = np.zeros(3)
    for column in numba.prange(n_g * mx * my):
        g = column // (mx * my)
        i = 1 + (column // my) % mx
        j = 1 + column % my
        work = np.empty(size)
        path = np.empty((n, 3))
        below, lower = np.empty((n, 3)), np.empty((n, 3))  # the optima of the two nodes below
        unscale = np.zeros((segs - 1, segs - 1))
        gpoint, gpen, elbow, gflex = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
        jelbow, tmp = np.empty((3, 3)), np.empty((3, 3, 3))
        keep = np.zeros(items.shape[1], dtype=np.bool_)
        for k in range(1, nz - 1):
            point = np.array([origin[0] + i * spacing, origin[1] + j * spacing, origin[2] + k * spacing])
            if k == 1:  # the straight line from the node to the goal, its first segment of length 0
                for m in range(n):
                    frac = max(m - 1, 0) / (segs - 1)
                    for c in range(3):
                        path[m, c] = point[c] + frac * (goals[g, c] - point[c])
            elif k == 2:  # the node below's optimum, each waypoint moved by its share of the step
                for m in range(n):
                    path[m, 2] += (1.0 - max(m - 1, 0) / (segs - 1)) * spacing
            else:  # extrapolated from the two nodes below's optima
                for m in range(n):
                    for c in range(3):
                        path[m, c] = 2 * below[m, c] - lower[m, c]
            lower[:, :] = below
            sq = 0.0
            for c in range(3):
                sq += (goals[g, c] - point[c]) ** 2
            chord = max(math.sqrt(sq), 1e-3)
            inner = preconditioner(chord, a, b)
            unscale[1:, 1:] = inner  # x_1 stays put: its row of U is zero
            _, value = lbfgs(path, unscale, head, False, 0, coef, edges, n_edges, bounds, items, shoulder,
                             has_bounds, has_shoulder, scales, work, iterations, MEMORY, TOLERANCE,
                             TAIL_RELATIVE_TOLERANCE, ARMIJO, BACKTRACKS)
            below[:, :] = path
            # Less the penalties of the tail's first two waypoints (the node): the first segment adds x_1's.
            gpen[:] = 0.0
            _, _, pen = waypoint_terms(point, gpoint, gpen, elbow, jelbow, gflex, tmp, 0.0, coef, 0, edges, n_edges,
                                       bounds, items, keep, shoulder[0], has_bounds, False, 0.0, scales)
            values[g, i, j, k] = value - 2 * PENETRATION_WEIGHT * pen - slopes[g] * math.sqrt(sq)
    return values, slopes


@njit()
def cone_slopes(goals, coef, bounds, items, shoulder, has_bounds, scales):  # pragma: no cover (compiled)
    """``(G,)`` each goal's ``κ = c_length + a(g)``: the slope of the tail's cost towards the goal, where it
    has a cone (``a`` the length-weighted features at the goal, :func:`~legibml.human.kernel.waypoint_terms`).
    """
    slopes = np.empty(goals.shape[0])
    edges, n_edges = np.zeros((1, 0, 6)), np.zeros(1, dtype=np.int64)
    keep = np.zeros(items.shape[1], dtype=np.bool_)
    gpoint, gpen, elbow, gflex = np.zeros(3), np.zeros(3), np.empty(3), np.empty(3)
    jelbow, tmp = np.empty((3, 3)), np.empty((3, 3, 3))
    for g in range(goals.shape[0]):
        point, _, _ = waypoint_terms(goals[g], gpoint, gpen, elbow, jelbow, gflex, tmp, 0.0, coef, 0, edges, n_edges,
                                     bounds, items, keep, shoulder[0], has_bounds, True, math.inf, scales)
        slopes[g] = coef[_LENGTH] + point
    return slopes


@njit(inline="always")
def _catmull_rom(t):  # pragma: no cover (compiled)
    """The four Catmull-Rom weights at ``t ∈ [0, 1)``, their first and their second derivatives."""
    t2, t3 = t * t, t * t * t
    w0 = 0.5 * (-t3 + 2 * t2 - t)
    w1 = 0.5 * (3 * t3 - 5 * t2 + 2)
    w2 = 0.5 * (-3 * t3 + 4 * t2 + t)
    w3 = 0.5 * (t3 - t2)
    d0 = 0.5 * (-3 * t2 + 4 * t - 1)
    d1 = 0.5 * (9 * t2 - 10 * t)
    d2 = 0.5 * (-9 * t2 + 8 * t + 1)
    d3 = 0.5 * (3 * t2 - 2 * t)
    return (w0, w1, w2, w3), (d0, d1, d2, d3), (2 - 3 * t, 9 * t - 5, 4 - 9 * t, 3 * t - 1)


@njit()
def _interpolate(table, origin, spacing, p, grad, hess):  # pragma: no cover (compiled)
    """The tricubic interpolant of ``table`` ``(nx, ny, nz)`` at ``p`` ``(3,)``, its gradient into ``grad``
    ``(3,)`` and its Hessian into ``hess`` ``(3, 3)``; ``nan`` where the stencil leaves the grid."""
    nx, ny, nz = table.shape
    ux, uy, uz = (p[0] - origin[0]) / spacing, (p[1] - origin[1]) / spacing, (p[2] - origin[2]) / spacing
    if not (1.0 <= ux < nx - 2 and 1.0 <= uy < ny - 2 and 1.0 <= uz < nz - 2):
        return math.nan
    ix, iy, iz = int(ux), int(uy), int(uz)
    wx, dx, ex = _catmull_rom(ux - ix)
    wy, dy, ey = _catmull_rom(uy - iy)
    wz, dz, ez = _catmull_rom(uz - iz)
    value = gx = gy = gz = hxx = hyy = hzz = hxy = hxz = hyz = 0.0
    for a in range(4):  # contract z, then y, then x
        y0 = y1 = y2 = z0 = z1 = zz = 0.0
        for b in range(4):
            line = fz = fzz = 0.0
            for c in range(4):
                f = table[ix - 1 + a, iy - 1 + b, iz - 1 + c]
                line += wz[c] * f
                fz += dz[c] * f
                fzz += ez[c] * f
            y0 += wy[b] * line
            y1 += dy[b] * line
            y2 += ey[b] * line
            z0 += wy[b] * fz
            z1 += dy[b] * fz
            zz += wy[b] * fzz
        value += wx[a] * y0
        gx += dx[a] * y0
        hxx += ex[a] * y0
        gy += wx[a] * y1
        hxy += dx[a] * y1
        hyy += wx[a] * y2
        gz += wx[a] * z0
        hxz += dx[a] * z0
        hyz += wx[a] * z1
        hzz += wx[a] * zz
    grad[0], grad[1], grad[2] = gx / spacing, gy / spacing, gz / spacing
    h2 = spacing * spacing
    hess[0, 0], hess[1, 1], hess[2, 2] = hxx / h2, hyy / h2, hzz / h2
    hess[0, 1] = hess[1, 0] = hxy / h2
    hess[0, 2] = hess[2, 0] = hxz / h2
    hess[1, 2] = hess[2, 1] = hyz / h2
    return value


@njit()
def _first_segment(q, x1, head, has_heading, goal, coef, big, q_point, q_penalty, q_elbow, q_flexion, edges,
                   n_edges, bounds, items, keep, shoulder, has_bounds, reach_limit, scales, grad, hess, gpoint, gpen,
                   elbow, jelbow, gflex, tmp):  # pragma: no cover (compiled)
    """``D(Q, x_1; h)`` of the module docstring, into ``grad`` ``(3,)`` its gradient in ``x_1``, and into
    ``hess`` ``(3, 3)`` a model of its Hessian: exact for the length, velocity and heading terms,
    Gauss–Newton for the arm motion, without the second derivatives of the features at ``x_1``.

    ``q_point``, ``q_penalty``, ``q_elbow`` and ``q_flexion`` are
    :func:`~legibml.human.kernel.waypoint_terms` at ``Q`` (the same for
    every ``x_1``); ``gpoint``, ``gpen``, ``elbow``, ``gflex`` ``(3,)``,
    ``jelbow`` ``(3, 3)`` and ``tmp`` ``(3, 3, 3)`` are scratch.
    """
    c_len, c_vel, c_prog, c_arm = coef[_LENGTH], coef[_VELOCITY], coef[_PROGRESS], coef[_ARM_MOTION]
    upper = scales[2]
    for c in range(3):
        gpen[c] = 0.0
    point, flexion, penalty = waypoint_terms(x1, gpoint, gpen, elbow, jelbow, gflex, tmp, 0.0, coef, 0, edges,
                                             n_edges, bounds, items, keep, shoulder, has_bounds, True, reach_limit,
                                             scales)
    sq = 0.0
    for c in range(3):
        sq += (x1[c] - q[c]) ** 2
    root = math.sqrt(sq + SEGMENT_ROUNDING * SEGMENT_ROUNDING)
    seg = root - SEGMENT_ROUNDING
    total = c_len * seg + c_vel * big * sq + seg * q_point + 0.5 * seg * point
    gseg = c_len + q_point + 0.5 * point
    diagonal = 2 * c_vel * big + gseg / root
    for c in range(3):
        delta = x1[c] - q[c]
        grad[c] = gseg * delta / root + 2 * c_vel * big * delta + 0.5 * seg * gpoint[c]
        for d in range(3):
            hess[c, d] = (diagonal if c == d else 0.0) - gseg * delta * (x1[d] - q[d]) / root**3
    if has_heading:
        c_head = coef[_HEADING]
        chord_sq = 0.0
        for c in range(3):
            chord_sq += (goal[c] - q[c]) ** 2
        chord = math.sqrt(chord_sq) / big
        turn = 0.0
        for c in range(3):
            kink = x1[c] - q[c] - head[c] * chord
            turn += kink * kink
            grad[c] += c_head * 2 * big**3 * kink
            hess[c, c] += c_head * 2 * big**3
        total += c_head * big**3 * turn
    # Progress over the first segment (the tail's, of length 0, is the constant SMOOTHING / 2).
    to_q = to_x = 0.0
    for c in range(3):
        to_q += (q[c] - goal[c]) ** 2
        to_x += (x1[c] - goal[c]) ** 2
    to_q, to_x = math.sqrt(to_q), math.sqrt(to_x)
    away = to_x - to_q
    smooth = math.sqrt(away * away + SMOOTHING * SMOOTHING)
    total += c_prog * 0.5 * (away + smooth - SMOOTHING)
    if to_x > 0:
        g = c_prog * 0.5 * (1.0 + away / smooth)
        for c in range(3):
            grad[c] += g * (x1[c] - goal[c]) / to_x
    # Arm motion over the first segment.
    motion = 0.0
    for c in range(3):
        de = elbow[c] - q_elbow[c]
        motion += de * de
    dth = upper * (flexion - q_flexion)
    motion += dth * dth
    total += c_arm * big * motion
    for c in range(3):
        acc = 2 * c_arm * big * dth * upper * gflex[c]
        for i in range(3):
            acc += 2 * c_arm * big * (elbow[i] - q_elbow[i]) * jelbow[i, c]
        grad[c] += acc
        for d in range(3):
            gauss = upper * upper * gflex[c] * gflex[d]
            for i in range(3):
                gauss += jelbow[i, c] * jelbow[i, d]
            hess[c, d] += 2 * c_arm * big * gauss
    # Penalties of Q and x_1 (the tables leave out those of the tail's first two waypoints, both x_1).
    total += PENETRATION_WEIGHT * (q_penalty + penalty)
    for c in range(3):
        grad[c] += gpen[c]  # (waypoint_terms' penalty gradient carries the penalty's weight)
    return total


@njit()
def _objective(x1, grad, hess, q, head, has_heading, goal, table, slope, origin, spacing, coef, big, q_terms,
               q_elbow, edges, n_edges, bounds, items, keep, shoulder, has_bounds, limit, scales, gt, ht, gpoint, gpen,
               elbow, jelbow, gflex, tmp):  # pragma: no cover (compiled)
    """``D(Q, x_1; h) + T̃(x_1)``, its gradient in ``x_1`` (into ``grad``) and a model of its Hessian (into
    ``hess``, :func:`_first_segment`'s plus the interpolant's and the cone's); ``nan`` off the grid.

    ``T̃`` is the interpolated table plus the cone ``κ |x_1 − g|`` it was tabulated without; ``q_terms``
    holds Q's length-weighted features, penalty and flexion, ``q_elbow`` its elbow; the rest is scratch.
    """
    d = _first_segment(q, x1, head, has_heading, goal, coef, big, q_terms[0], q_terms[1], q_elbow, q_terms[2],
                       edges, n_edges, bounds, items, keep, shoulder, has_bounds, limit, scales, grad, hess, gpoint,
                       gpen, elbow, jelbow, gflex, tmp)
    t = _interpolate(table, origin, spacing, x1, gt, ht)
    r = math.sqrt((x1[0] - goal[0]) ** 2 + (x1[1] - goal[1]) ** 2 + (x1[2] - goal[2]) ** 2)
    for c in range(3):
        grad[c] += gt[c] + (slope * (x1[c] - goal[c]) / r if r > 0 else 0.0)
        for e in range(3):
            cone = slope * ((1.0 if c == e else 0.0) - (x1[c] - goal[c]) * (x1[e] - goal[e]) / (r * r)) / r if r > 0 else 0.0
            hess[c, e] += ht[c, e] + cone
    return d + t + slope * r


@njit(inline="always")
def _newton_step(hess, grad, step, floor):  # pragma: no cover (compiled)
    """``step = −(H + λI)⁻¹ g`` for the smallest ``λ ≥ 0`` (from ``floor`` up, tenfold) that makes ``H + λI``
    positive definite (a 3 × 3 Cholesky factor, written out); ``−gᵀ step`` is the Newton decrement."""
    shift = 0.0
    for _ in range(30):
        a00, a11, a22 = hess[0, 0] + shift, hess[1, 1] + shift, hess[2, 2] + shift
        a10, a20, a21 = hess[1, 0], hess[2, 0], hess[2, 1]
        if a00 > 0:
            l00 = math.sqrt(a00)
            l10, l20 = a10 / l00, a20 / l00
            d11 = a11 - l10 * l10
            if d11 > 0:
                l11 = math.sqrt(d11)
                l21 = (a21 - l20 * l10) / l11
                d22 = a22 - l20 * l20 - l21 * l21
                if d22 > 0:
                    l22 = math.sqrt(d22)
                    y0 = -grad[0] / l00
                    y1 = (-grad[1] - l10 * y0) / l11
                    y2 = (-grad[2] - l20 * y0 - l21 * y1) / l22
                    step[2] = y2 / l22
                    step[1] = (y1 - l21 * step[2]) / l11
                    step[0] = (y0 - l10 * step[1] - l20 * step[2]) / l00
                    return
        shift = floor if shift == 0.0 else 10 * shift
    for c in range(3):
        step[c] = -grad[c] / max(shift, 1.0)


@njit()
def _costs_to_go(q, head, has_heading, goals, values, slopes, origin, spacing, first, coef, big, edges, n_edges,
                 bounds, items, shoulder, has_bounds, has_shoulder, scales):  # pragma: no cover (compiled)
    """Each goal's ``min_{x_1} D + T̃`` and whether the table answered.

    Newton's method on :func:`_objective`'s Hessian model (shifted to be
    positive definite where it is not), with a backtracking line search,
    from the goal's last ``x_1 − Q`` (``first`` ``(G, 3)``, updated in
    place; nan: the straight line towards the goal).
    """
    n_g = goals.shape[0]
    costs = np.full(n_g, math.nan)
    ok = np.zeros(n_g, dtype=np.bool_)
    if not has_shoulder:
        return costs, ok
    s = shoulder[0]
    arm_length = scales[2] + scales[3]
    gt, gpoint, gpen, elbow, gflex = np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    ht, jelbow, tmp = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3, 3))
    q_terms = np.empty(3)  # Q's length-weighted features, penalty and flexion
    q_elbow = np.empty(3)
    keep = np.zeros(items.shape[1], dtype=np.bool_)  # the item weight is negligible (decomposable)
    grad, grad_new, hess, hess_new = np.empty(3), np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    x, x_new, step = np.empty(3), np.empty(3), np.empty(3)
    q_reach = math.sqrt((q[0] - s[0]) ** 2 + (q[1] - s[1]) ** 2 + (q[2] - s[2]) ** 2)
    floor = 2 * coef[_VELOCITY] * big  # the velocity term's curvature: the scale of a shift
    at_rest = has_heading and head[0] == 0.0 and head[1] == 0.0 and head[2] == 0.0  # the heading pins x_1 to Q
    # Q's terms are every goal's: within a goal's reach limit (the goals Q is answered for) Q has no reach penalty.
    for c in range(3):
        gpen[c] = 0.0
    q_terms[0], q_terms[2], q_terms[1] = waypoint_terms(q, gpoint, gpen, q_elbow, jelbow, gflex, tmp, 0.0, coef, 0,
                                                        edges, n_edges, bounds, items, keep, s, has_bounds, True,
                                                        math.inf, scales)
    for g in range(n_g):
        goal = goals[g]
        goal_reach = math.sqrt((goal[0] - s[0]) ** 2 + (goal[1] - s[1]) ** 2 + (goal[2] - s[2]) ** 2)
        limit = max(arm_length, goal_reach)
        if q_reach > limit:
            continue
        value = math.nan
        for attempt in range(2):  # from the last minimum; if that is off the grid, from the straight line
            fresh = attempt == 1 or math.isnan(first[g, 0])
            for c in range(3):
                x[c] = q[c] + ((goal[c] - q[c]) / big if fresh else first[g, c])
            value = _objective(x, grad, hess, q, head, has_heading, goal, values[g], slopes[g], origin, spacing,
                               coef, big, q_terms, q_elbow, edges, n_edges, bounds, items, keep, s, has_bounds,
                               limit, scales, gt, ht, gpoint, gpen, elbow, jelbow, gflex, tmp)
            if math.isfinite(value) or fresh:
                break
        if not math.isfinite(value):
            continue
        if at_rest or not fresh and abs(first[g, 0]) + abs(first[g, 1]) + abs(first[g, 2]) < STUCK:
            # At rest, or after a minimum with x_1 at Q, x_1 may sit at the first segment's (rounded) kink: a
            # minimum stays there while the rest's gradient is shallower than the kink, |∇| < a, with
            # a = c_length + a(Q) + a(x_1) / 2 the length's weight. Minimising the rounded kink
            # a (√(δ² + ε²) − ε) − |∇| δ along −∇ gives its value in closed form (to O(H δ²) ≈ 1e-6).
            kink = coef[_LENGTH] + 1.5 * q_terms[0]
            at_q = _objective(q, grad_new, hess_new, q, head, has_heading, goal, values[g], slopes[g], origin,
                              spacing, coef, big, q_terms, q_elbow, edges, n_edges, bounds, items, keep, s,
                              has_bounds, limit, scales, gt, ht, gpoint, gpen, elbow, jelbow, gflex, tmp)
            pull = math.sqrt(grad_new[0] ** 2 + grad_new[1] ** 2 + grad_new[2] ** 2)
            if math.isfinite(at_q) and pull < kink:
                costs[g] = at_q + SEGMENT_ROUNDING * (math.sqrt(kink * kink - pull * pull) - kink)
                ok[g] = True
                first[g, :] = 0.0
                continue
            if math.isfinite(at_q) and pull > 0:
                # Pulled off the kink: start where the pull, less the kink's, meets the velocity and heading
                # terms' curvature along it (near the kink its curvature, a / ε, would make Newton's steps tiny).
                curvature = floor + (2 * coef[_HEADING] * big**3 if has_heading else 0.0)
                length = max((pull - kink) / curvature, 10 * SEGMENT_ROUNDING)
                for c in range(3):
                    x[c] = q[c] - grad_new[c] / pull * length
                value = _objective(x, grad, hess, q, head, has_heading, goal, values[g], slopes[g], origin, spacing,
                                   coef, big, q_terms, q_elbow, edges, n_edges, bounds, items, keep, s, has_bounds,
                                   limit, scales, gt, ht, gpoint, gpen, elbow, jelbow, gflex, tmp)
                if not math.isfinite(value):
                    continue
        converged = False
        for _ in range(FIRST_ITERATIONS):
            _newton_step(hess, grad, step, floor)
            slope = step[0] * grad[0] + step[1] * grad[1] + step[2] * grad[2]
            if -slope < FIRST_DECREMENT:  # the model's decrease is below the tolerance: the minimum
                converged = True
                break
            alpha = 1.0
            accepted = blocked = False  # blocked: a trial point left the grid (the minimum may lie beyond it)
            new_value = value
            for _ in range(30):
                for c in range(3):
                    x_new[c] = x[c] + alpha * step[c]
                new_value = _objective(x_new, grad_new, hess_new, q, head, has_heading, goal, values[g], slopes[g],
                                       origin, spacing, coef, big, q_terms, q_elbow, edges, n_edges, bounds, items,
                                       keep, s, has_bounds, limit, scales, gt, ht, gpoint, gpen, elbow, jelbow, gflex,
                                       tmp)
                blocked = blocked or math.isnan(new_value)
                if math.isfinite(new_value) and new_value <= value + ARMIJO * alpha * slope:
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:  # no decrease left within rounding: the minimum, unless the grid's edge stopped it
                converged = not blocked
                break
            small = value - new_value <= RELATIVE_TOLERANCE * abs(new_value) and not blocked
            x[:] = x_new
            grad[:] = grad_new
            hess[:, :] = hess_new
            value = new_value
            if small:
                converged = True
                break
        x_reach = math.sqrt((x[0] - s[0]) ** 2 + (x[1] - s[1]) ** 2 + (x[2] - s[2]) ** 2)
        if converged and x_reach <= limit:
            costs[g] = value
            ok[g] = True
            for c in range(3):
                first[g, c] = x[c] - q[c]
    return costs, ok
