"""The trajectory optimiser of the learned model: L-BFGS over each row's interior waypoints, compiled.

Trajectory optimisation in legibml solves thousands of independent small
problems at once (one per layout × source × target, a few dozen variables
each). :func:`minimise_trajectories` runs L-BFGS on each row in a compiled
loop (numba), parallel over rows, calling the compiled cost and gradient
of :func:`legibml.human.kernel.row_cost`; no row waits for another, and a
row stops as soon as it has converged.

The variables of a row are ``y`` with interior waypoints
``x_{1…L−1} = x⁰_{1…L−1} + U y`` (``U`` ``(L − 1, L − 1)``, applied to each
coordinate), the preconditioning of
:meth:`legibml.human.LearnedModel.optimise`, factorised per row in the
compiled loop (:func:`preconditioner`) so that no row's result depends on
the batch it is solved in. Each iteration takes the
two-loop L-BFGS direction (a steepest-descent step of length
``first_step`` without curvature pairs; ``−∇f`` when the direction is not
a descent direction), tries the unit step, and backtracks (Armijo, the
minimum of the quadratic through ``f(0)``, ``f'(0)`` and the rejected
value, kept within :data:`BACKTRACK_BOUNDS` of it) at most ``backtracks``
times. A row whose line search fails forgets its curvature pairs and
retries along the steepest descent with a step :data:`FAILURE_STEP_FACTOR`
as long; it stops after :data:`MAX_FAILURES` failures in a row, when its
gradient's max-norm falls below ``tolerance``, or when an accepted step
lowers its value by no more than ``relative_tolerance`` of the value.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch
from torch import Tensor

from legibml.compiled import njit
from legibml.human.features import Context
from legibml.human.kernel import check_coefficients, pack_context, row_cost, workspace_size
from legibml.human.visibility import float64_array, use_torch_threads

#: A row stops after this many failed line searches in a row.
MAX_FAILURES = 4

#: After a failed line search, a row's next steepest-descent step is this fraction of the last one.
FAILURE_STEP_FACTOR = 0.05

#: A backtracking step shrinks to within these fractions of the rejected one.
BACKTRACK_BOUNDS = (0.1, 0.5)

#: Curvature pairs with ``sᵀy`` at or below this are kept with ``ρ = 0`` (no effect on the direction).
CURVATURE_FLOOR = 1e-12

_TINY = 1e-300  # guards divisions by norms and curvatures that can be exactly zero

#: The learned model's L-BFGS settings: curvature pairs kept, the gradient's max-norm and the relative
#: decrease at which a row stops, the Armijo constant and the step reductions of a line search.
MEMORY, TOLERANCE, RELATIVE_TOLERANCE, ARMIJO, BACKTRACKS = 8, 1e-7, 1e-10, 1e-4, 4


def minimise_trajectories(
    init: Tensor,
    metric: tuple[np.ndarray, np.ndarray],
    layout: Tensor,
    context: Context,
    coefficients: Tensor,
    heading: Tensor | None = None,
    iterations: int = 40,
    memory: int = MEMORY,
    tolerance: float = TOLERANCE,
    relative_tolerance: float = RELATIVE_TOLERANCE,
    armijo: float = ARMIJO,
    backtracks: int = BACKTRACKS,
) -> tuple[Tensor, Tensor]:
    """Minimise the learned cost of each row over its interior waypoints.

    Args:
        init: ``(R, L + 1, D)`` initial trajectories, metres; the ends stay fixed.
        metric: ``(A, B)``, each ``(L − 1, L − 1)``: a row of chord ``c`` is
            preconditioned by ``U = c (Rᵀ)⁻¹`` with ``R Rᵀ = c A + c² B``
            (:meth:`legibml.human.LearnedModel.metric_terms`), computed per row.
        layout: ``(R,)`` the layout of ``context`` each row lies in.
        context: Geometry of the layouts.
        coefficients: ``(COEFFICIENTS,)`` the cost's coefficients
            (:attr:`legibml.human.LearnedModel.coefficients`).
        heading: ``(R, D)`` incoming unit headings, or ``None`` (no heading feature).
        iterations: Maximum L-BFGS iterations.
        memory: Curvature pairs kept per row.
        tolerance: A row stops when its gradient's max-norm (in ``y``) falls below this.
        relative_tolerance: A row also stops when an accepted step lowers
            its value by less than this fraction of the value's magnitude.
        armijo: Sufficient-decrease constant of the line search.
        backtracks: Maximum step reductions per iteration.

    Returns:
        ``(R, L + 1, D)`` optimised trajectories and ``(R,)`` the iterations
        each row took. Each row's result depends on its own inputs only,
        whatever the batch.
    """
    check_coefficients(coefficients)
    rows, n, d = init.shape
    use_torch_threads()
    head = np.zeros((rows, d)) if heading is None else float64_array(heading)
    packed = pack_context(context, int(layout.max()) + 1 if rows else 1, d)
    paths, taken = _minimise(float64_array(init), metric[0], metric[1], head, heading is not None,
                             np.ascontiguousarray(layout.numpy().astype(np.int64)), float64_array(coefficients),
                             *packed, iterations, memory, tolerance, relative_tolerance, armijo, backtracks)
    return torch.from_numpy(paths).to(init.dtype), torch.from_numpy(taken)


@njit(parallel=True)
def _minimise(init, metric_a, metric_b, head, has_heading, layout, coef, edges, n_edges, bounds, items, shoulder,
              has_bounds, has_shoulder, scales, iterations, memory, tolerance, relative_tolerance, armijo,
              backtracks):  # pragma: no cover (compiled)
    rows, n, d = init.shape
    out = init.copy()
    taken = np.zeros(rows, dtype=np.int64)
    size = workspace_size(n, d)
    for row in numba.prange(rows):
        sq = 0.0
        for j in range(d):
            sq += (init[row, n - 1, j] - init[row, 0, j]) ** 2
        unscale = preconditioner(max(math.sqrt(sq), 1e-3), metric_a, metric_b)
        taken[row], _ = lbfgs(out[row], unscale, head[row], has_heading, layout[row], coef, edges, n_edges,
                              bounds, items, shoulder, has_bounds, has_shoulder, scales, np.empty(size), iterations,
                              memory, tolerance, relative_tolerance, armijo, backtracks)
    return out, taken


@njit()
def preconditioner(chord, a, b):  # pragma: no cover (compiled)
    """``U = chord · (Rᵀ)⁻¹`` (upper triangular) for the Cholesky factor ``R Rᵀ`` of ``chord · a + chord² · b``."""
    n = a.shape[0]
    metric = chord * a + chord * chord * b
    low = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = metric[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            low[i, j] = math.sqrt(acc) if i == j else acc / low[j, j]
    inv = np.zeros((n, n))  # (Rᵀ)⁻¹: solve Rᵀ X = I column by column, backwards
    for c in range(n):
        for i in range(n - 1, -1, -1):
            acc = 1.0 if i == c else 0.0
            for k in range(i + 1, n):
                acc -= low[k, i] * inv[k, c]
            inv[i, c] = acc / low[i, i]
    return inv * chord


@njit(inline="always")
def _place(y, base, path, unscale):  # pragma: no cover (compiled)
    """Write the interior ``base + U y`` into ``path`` (``U`` is upper triangular)."""
    n, d = base.shape
    inner = n - 2
    for i in range(inner):
        for k in range(d):
            acc = base[i + 1, k]
            for j in range(i, inner):
                acc += unscale[i, j] * y[j * d + k]
            path[i + 1, k] = acc


@njit()
def _evaluate(y, base, path, grad, gy, unscale, head, has_heading, layout, coef, edges, n_edges, bounds, items,
              shoulder, has_bounds, has_shoulder, scales, work):  # pragma: no cover (compiled)
    """The cost at ``y`` (the path ``base + U y`` written into ``path``) and its gradient in ``y`` (into ``gy``)."""
    n, d = base.shape
    inner = n - 2
    _place(y, base, path, unscale)
    value = row_cost(path, grad, head, has_heading, coef, layout, edges, n_edges, bounds, items, shoulder,
                     has_bounds, has_shoulder, scales, work)
    for j in range(inner):
        for k in range(d):
            acc = 0.0
            for i in range(j + 1):
                acc += unscale[i, j] * grad[i + 1, k]
            gy[j * d + k] = acc
    return value


@njit(inline="always")
def _dot(a, b):  # pragma: no cover (compiled)
    total = 0.0
    for k in range(a.shape[0]):
        total += a[k] * b[k]
    return total


@njit(inline="always")
def _max_abs(a):  # pragma: no cover (compiled)
    top = 0.0
    for k in range(a.shape[0]):
        top = max(top, abs(a[k]))
    return top


@njit()
def lbfgs(path, unscale, head, has_heading, layout, coef, edges, n_edges, bounds, items, shoulder, has_bounds,
           has_shoulder, scales, work, iterations, memory, tolerance, relative_tolerance, armijo,
           backtracks):  # pragma: no cover (compiled)
    """L-BFGS on one row (the module docstring); ``path`` ``(L + 1, D)`` is overwritten with the optimum.

    Returns:
        The iterations taken and the cost at the optimum.
    """
    n, d = path.shape
    m = (n - 2) * d
    base = path.copy()
    grad = np.zeros((n, d))
    y = np.zeros(m)
    g = np.empty(m)
    y_new = np.empty(m)
    g_new = np.empty(m)
    direction = np.empty(m)
    q = np.empty(m)
    alphas = np.empty(memory)
    hist_s = np.zeros((memory, m))
    hist_y = np.zeros((memory, m))
    hist_rho = np.zeros(memory)
    count = 0  # curvature pairs held; the newest is at index `newest`
    newest = -1

    def evaluate(point, gout):
        return _evaluate(point, base, path, grad, gout, unscale, head, has_heading, layout, coef, edges, n_edges,
                         bounds, items, shoulder, has_bounds, has_shoulder, scales, work)

    value = evaluate(y, g)
    first_step = math.sqrt(_dot(g, g))  # the plain gradient step: the problem is preconditioned
    failures = 0
    active = _max_abs(g) > tolerance
    it = 0
    while active and it < iterations:
        it += 1
        # Two-loop recursion, newest pair first.
        q[:] = g
        for back in range(count):
            i = (newest - back) % memory
            a = hist_rho[i] * _dot(hist_s[i], q)
            alphas[i] = a
            for k in range(m):
                q[k] -= a * hist_y[i, k]
        gamma = first_step / max(math.sqrt(_dot(g, g)), _TINY)
        if count > 0:
            yy = _dot(hist_y[newest], hist_y[newest])
            sy = _dot(hist_s[newest], hist_y[newest])
            if yy > 0 and sy > 0:
                gamma = sy / max(yy, _TINY)
        for k in range(m):
            q[k] *= gamma
        for fwd in range(count):
            i = (newest - count + 1 + fwd) % memory
            b = hist_rho[i] * _dot(hist_y[i], q)
            for k in range(m):
                q[k] += hist_s[i, k] * (alphas[i] - b)
        slope = 0.0
        for k in range(m):
            direction[k] = -q[k]
            slope += direction[k] * g[k]
        if slope >= 0:
            for k in range(m):
                direction[k] = -g[k]
            slope = -_dot(g, g)
        # The unit step with its gradient, then Armijo backtracking on values.
        step = 1.0
        for k in range(m):
            y_new[k] = y[k] + direction[k]
        new_value = evaluate(y_new, g_new)
        accepted = new_value <= value + armijo * step * slope
        candidate = new_value
        for _ in range(backtracks):
            if accepted:
                break
            curvature = max(candidate - value - slope * step, _TINY)
            shrunk = -slope * step * step / (2 * curvature)
            if not math.isfinite(shrunk):
                shrunk = 0.0
            step = min(max(shrunk, BACKTRACK_BOUNDS[0] * step), BACKTRACK_BOUNDS[1] * step)
            for k in range(m):
                y_new[k] = y[k] + step * direction[k]
            candidate = evaluate(y_new, g_new)
            accepted = candidate <= value + armijo * step * slope
        if accepted:
            new_value = candidate
            newest = (newest + 1) % memory
            sy = 0.0
            for k in range(m):
                hist_s[newest, k] = y_new[k] - y[k]
                hist_y[newest, k] = g_new[k] - g[k]
                sy += hist_s[newest, k] * hist_y[newest, k]
            hist_rho[newest] = 1.0 / max(sy, _TINY) if sy > CURVATURE_FLOOR else 0.0
            count = min(count + 1, memory)
            small = value - new_value <= relative_tolerance * abs(new_value)
            y[:] = y_new
            g[:] = g_new
            value = new_value
            failures = 0
            active = _max_abs(g) > tolerance and not small
        else:  # a failed line search: forget the curvature pairs, try a shorter steepest-descent step
            count = 0
            failures += 1
            first_step *= FAILURE_STEP_FACTOR
            active = failures < MAX_FAILURES
    _place(y, base, path, unscale)
    return it, value
