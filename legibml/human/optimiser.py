"""A batched L-BFGS for many independent small problems at once.

Trajectory optimisation in legibml solves thousands of independent problems
of a few dozen variables each (one per layout × source × target). This
minimiser runs L-BFGS on all of them in lock-step: every row keeps its own
curvature history and step length, and rows that have converged stop moving.
The objective is only ever evaluated on the rows that need it: the rows
still active, and in the line search only the rows whose step was rejected,
so a few hard rows do not make every row pay.

The first trial step of every iteration is evaluated with its gradient
(it is accepted almost always on a well-preconditioned problem, see
:meth:`legibml.human.LearnedModel.optimise`); rejected steps back off by
Armijo backtracking without gradients.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

#: The objective: ``fn(x, rows)`` maps the points ``x`` ``(K, n)`` of the rows
#: ``rows`` ``(K,)`` (indices into the problem's rows) to their values ``(K,)``.
Objective = Callable[[Tensor, Tensor], Tensor]

#: A row stops after this many failed line searches in a row.
MAX_FAILURES = 4

#: After a failed line search, a row's next steepest-descent step is this fraction of the last one.
FAILURE_STEP_FACTOR = 0.05

#: A backtracking step shrinks to within these fractions of the rejected one.
BACKTRACK_BOUNDS = (0.1, 0.5)

#: Curvature pairs with ``sᵀy`` at or below this are kept with ``ρ = 0`` (no effect on the direction).
CURVATURE_FLOOR = 1e-12

_TINY = 1e-300  # guards divisions by norms and curvatures that can be exactly zero


@dataclass
class _Rows:
    """The L-BFGS state of every row.

    Attributes:
        x: ``(R, n)`` current points.
        value: ``(R,)`` their values.
        grad: ``(R, n)`` their gradients.
        active: ``(R,)`` rows still moving.
        failures: ``(R,)`` failed line searches in a row.
        first_step: ``(R,)`` length of the next steepest-descent step.
        history: Curvature pairs ``(s, y, ρ)``, each ``(R, n)``, ``(R, n)``, ``(R, 1)``, oldest first.
    """

    x: Tensor
    value: Tensor
    grad: Tensor
    active: Tensor
    failures: Tensor
    first_step: Tensor
    history: list[tuple[Tensor, Tensor, Tensor]] = field(default_factory=list)


def minimise(
    fn: Objective,
    x0: Tensor,
    iterations: int = 100,
    memory: int = 8,
    tolerance: float = 1e-9,
    relative_tolerance: float = 0.0,
    armijo: float = 1e-4,
    backtracks: int = 4,
    initial_step: float | None = 0.01,
) -> Tensor:
    """Minimise ``fn`` independently for each row of ``x0``.

    Args:
        fn: The objective (:data:`Objective`); the value of a row may depend
            on that row's point only.
        x0: ``(R, n)`` starting points.
        iterations: Maximum L-BFGS iterations.
        memory: Curvature pairs kept per row.
        tolerance: A row stops when its gradient's max-norm falls below this.
        relative_tolerance: A row also stops when an accepted step lowers its
            value by less than this fraction of the value's magnitude.
        armijo: Sufficient-decrease constant of the line search.
        backtracks: Maximum step reductions per iteration. A row whose line
            search fails forgets its curvature pairs and retries along the
            steepest descent with a shorter first step
            (:data:`FAILURE_STEP_FACTOR`); it stops after
            :data:`MAX_FAILURES` failures in a row.
        initial_step: Length of the first (steepest-descent) step, in the
            units of ``x``; ``None`` for the plain gradient step ``x − ∇f``,
            the right first step when the problem's Hessian is near the
            identity (a preconditioned problem).

    Returns:
        ``(R, n)`` minimisers (detached).
    """
    x = x0.detach().clone()
    value, grad = _value_and_grad(fn, x, torch.arange(x.shape[0]))
    first_step = grad.norm(dim=-1) if initial_step is None else torch.full_like(value, initial_step)
    state = _Rows(x, value, grad, grad.abs().amax(-1) > tolerance, torch.zeros_like(value, dtype=torch.int64),
                  first_step)
    for _ in range(iterations):
        if not state.active.any():
            break
        direction, slope = _direction(state)
        x_new, new_value, new_grad, moved = _line_search(fn, state, direction, slope, armijo, backtracks)
        _remember(state, x_new, new_grad, moved, memory)
        small = moved & (state.value - new_value <= relative_tolerance * new_value.abs())
        state.x, state.value, state.grad = x_new, new_value, new_grad
        state.active = state.active & (state.failures < MAX_FAILURES) & (new_grad.abs().amax(-1) > tolerance) & ~small
    return state.x.detach()


def _value_and_grad(fn: Objective, x: Tensor, rows: Tensor) -> tuple[Tensor, Tensor]:
    """``fn`` at ``x`` ``(K, n)`` of ``rows`` and its gradient, detached."""
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        value = fn(x, rows)
        (grad,) = torch.autograd.grad(value.sum(), x)
    return value.detach(), grad


def _direction(state: _Rows) -> tuple[Tensor, Tensor]:
    """The L-BFGS direction ``(R, n)`` of every row (two-loop recursion) and its slope ``(R,)``.

    Without curvature pairs (at the start, or after a failed step) the
    direction is a steepest-descent move of length ``first_step``; a row
    whose direction is not a descent direction falls back to ``−∇f``.
    """
    grad, history = state.grad, state.history
    q = grad.clone()
    alphas = []
    for s, y, rho in reversed(history):
        a = rho * (s * q).sum(-1, keepdim=True)
        q = q - a * y
        alphas.append(a)
    fresh = state.first_step[:, None] / grad.norm(dim=-1, keepdim=True).clamp(min=_TINY)
    if history:
        s, y, _ = history[-1]
        yy = (y * y).sum(-1, keepdim=True)
        sy = (s * y).sum(-1, keepdim=True)
        gamma = torch.where((yy > 0) & (sy > 0), sy / yy.clamp(min=_TINY), fresh)
    else:
        gamma = fresh
    r = gamma * q
    for (s, y, rho), a in zip(history, reversed(alphas)):
        b = rho * (y * r).sum(-1, keepdim=True)
        r = r + s * (a - b)
    direction = -r
    slope = (direction * grad).sum(-1)
    uphill = slope >= 0
    direction = torch.where(uphill[:, None], -grad, direction)
    slope = torch.where(uphill, -(grad * grad).sum(-1), slope)
    return direction, slope


def _line_search(
    fn: Objective, state: _Rows, direction: Tensor, slope: Tensor, armijo: float, backtracks: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The unit step with its gradient on the active rows, then Armijo backtracking on the rejected ones.

    A rejected step shrinks to the minimum of the quadratic through
    ``f(0)``, ``f'(0)`` and ``f(step)``, kept within
    :data:`BACKTRACK_BOUNDS` of it; backtracking evaluates values only, and
    the gradients are taken once at the accepted shorter steps.

    Returns:
        The new points ``(R, n)``, values ``(R,)`` and gradients ``(R, n)``
        (unchanged on rows that did not move), and ``(R,)`` which rows moved.
    """
    x, value, grad, active = state.x, state.value, state.grad, state.active
    rows = active.nonzero().squeeze(-1)
    step = torch.ones_like(value)
    x_new, new_value, new_grad = x.clone(), value.clone(), grad.clone()
    x_new[rows] = x[rows] + direction[rows]
    new_value[rows], new_grad[rows] = _value_and_grad(fn, x_new[rows], rows)
    accepted = ~active | (new_value <= value + armijo * step * slope)
    candidate = new_value
    backtracked = torch.zeros_like(active)
    low, high = BACKTRACK_BOUNDS
    with torch.no_grad():
        for _ in range(backtracks):
            if accepted.all():
                break
            curvature = (candidate - value - slope * step).clamp(min=_TINY)
            shrunk = (-slope * step * step / (2 * curvature)).nan_to_num(0.0, 0.0, 0.0)
            shrunk = torch.minimum(torch.maximum(shrunk, low * step), high * step)
            step = torch.where(accepted, step, shrunk)
            rows = (~accepted).nonzero().squeeze(-1)
            candidate = candidate.clone()
            candidate[rows] = fn(x[rows] + step[rows, None] * direction[rows], rows)
            ok = (candidate <= value + armijo * step * slope) & ~accepted
            backtracked = backtracked | ok
            accepted = accepted | ok
    moved = active & accepted
    step = torch.where(moved, step, torch.zeros_like(step))
    rows = backtracked.nonzero().squeeze(-1)
    if len(rows):
        x_new[rows] = x[rows] + step[rows, None] * direction[rows]
        new_value[rows], new_grad[rows] = _value_and_grad(fn, x_new[rows], rows)
    x_new = torch.where(moved[:, None], x_new, x)
    new_value = torch.where(moved, new_value, value)
    new_grad = torch.where(moved[:, None], new_grad, grad)
    return x_new, new_value, new_grad, moved


def _remember(state: _Rows, x_new: Tensor, new_grad: Tensor, moved: Tensor, memory: int) -> None:
    """Append this iteration's curvature pair, keep ``memory`` of them, and handle the rows that failed.

    A row whose line search failed forgets its pairs, counts the failure and
    shortens its next steepest-descent step; a row that moved resets its count.
    """
    s, y = x_new - state.x, new_grad - state.grad
    sy = (s * y).sum(-1, keepdim=True)
    rho = torch.where(sy > CURVATURE_FLOOR, 1.0 / sy.clamp(min=_TINY), torch.zeros_like(sy))
    state.history.append((s, y, rho))
    if len(state.history) > memory:
        state.history.pop(0)
    stuck = state.active & ~moved
    if stuck.any():
        keep = (~stuck)[:, None].to(state.x.dtype)
        state.history = [(s * keep, y * keep, r * keep) for s, y, r in state.history]
    state.failures = torch.where(moved, torch.zeros_like(state.failures), state.failures + stuck.to(state.failures.dtype))
    state.first_step = torch.where(stuck, FAILURE_STEP_FACTOR * state.first_step, state.first_step)
