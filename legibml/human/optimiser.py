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

import torch
from torch import Tensor

#: The objective: ``fn(x, rows)`` maps the points ``x`` ``(K, n)`` of the rows
#: ``rows`` ``(K,)`` (indices into the problem's rows) to their values ``(K,)``.
Objective = Callable[[Tensor, Tensor], Tensor]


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
            steepest descent with a 20 times shorter first step; it stops
            after failing four times in a row.
        initial_step: Length of the first (steepest-descent) step, in the
            units of ``x``; ``None`` for the plain gradient step ``x − ∇f``,
            the right first step when the problem's Hessian is near the
            identity (a preconditioned problem).

    Returns:
        ``(R, n)`` minimisers (detached).
    """

    def value_and_grad(x: Tensor, rows: Tensor) -> tuple[Tensor, Tensor]:
        with torch.enable_grad():
            x = x.detach().requires_grad_(True)
            value = fn(x, rows)
            (grad,) = torch.autograd.grad(value.sum(), x)
        return value.detach(), grad

    x = x0.detach().clone()
    every = torch.arange(x.shape[0])
    value, grad = value_and_grad(x, every)
    pairs: list[tuple[Tensor, Tensor, Tensor]] = []
    active = grad.abs().amax(-1) > tolerance
    failures = torch.zeros_like(value, dtype=torch.int64)
    if initial_step is None:
        first_step = grad.norm(dim=-1)
    else:
        first_step = torch.full_like(value, initial_step)
    for _ in range(iterations):
        if not active.any():
            break
        # Two-loop recursion, per row.
        q = grad.clone()
        alphas = []
        for s, y, rho in reversed(pairs):
            a = rho * (s * q).sum(-1, keepdim=True)
            q = q - a * y
            alphas.append(a)
        # Without curvature pairs (at the start, or after a failed step) the step is a
        # steepest-descent move of length `first_step`, which shrinks after each failure.
        fresh = first_step[:, None] / grad.norm(dim=-1, keepdim=True).clamp(min=1e-300)
        if pairs:
            s, y, _ = pairs[-1]
            yy = (y * y).sum(-1, keepdim=True)
            sy = (s * y).sum(-1, keepdim=True)
            gamma = torch.where((yy > 0) & (sy > 0), sy / yy.clamp(min=1e-300), fresh)
        else:
            gamma = fresh
        r = gamma * q
        for (s, y, rho), a in zip(pairs, reversed(alphas)):
            b = rho * (y * r).sum(-1, keepdim=True)
            r = r + s * (a - b)
        direction = -r
        slope = (direction * grad).sum(-1)
        bad = slope >= 0
        direction = torch.where(bad[:, None], -grad, direction)
        slope = torch.where(bad, -(grad * grad).sum(-1), slope)
        # The unit step, with its gradient, on the active rows.
        rows = active.nonzero().squeeze(-1)
        step = torch.ones_like(value)
        x_new, new_value, new_grad = x.clone(), value.clone(), grad.clone()
        x_new[rows] = x[rows] + direction[rows]
        new_value[rows], new_grad[rows] = value_and_grad(x_new[rows], rows)
        ok = new_value <= value + armijo * step * slope
        accepted = ~active | ok
        # Armijo backtracking on the rejected rows only: a rejected step shrinks to the minimum
        # of the quadratic through f(0), f'(0) and f(step), kept within [0.1, 0.5] of it.
        candidate = new_value
        backtracked = torch.zeros_like(active)
        with torch.no_grad():
            for _ in range(backtracks):
                if accepted.all():
                    break
                curvature = (candidate - value - slope * step).clamp(min=1e-300)
                shrunk = (-slope * step * step / (2 * curvature)).nan_to_num(0.0, 0.0, 0.0)
                shrunk = torch.minimum(torch.maximum(shrunk, 0.1 * step), 0.5 * step)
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
        if len(rows):  # gradients at the shorter steps
            x_new[rows] = x[rows] + step[rows, None] * direction[rows]
            new_value[rows], new_grad[rows] = value_and_grad(x_new[rows], rows)
        x_new = torch.where(moved[:, None], x_new, x)
        new_value = torch.where(moved, new_value, value)
        new_grad = torch.where(moved[:, None], new_grad, grad)
        s_vec, y_vec = x_new - x, new_grad - grad
        sy = (s_vec * y_vec).sum(-1, keepdim=True)
        rho = torch.where(sy > 1e-12, 1.0 / sy.clamp(min=1e-300), torch.zeros_like(sy))
        pairs.append((s_vec, y_vec, rho))
        if len(pairs) > memory:
            pairs.pop(0)
        stuck = active & ~moved
        if stuck.any():  # forget the curvature of rows whose step failed
            keep = (~stuck)[:, None].to(x.dtype)
            pairs = [(s * keep, y * keep, r * keep) for s, y, r in pairs]
        failures = torch.where(moved, torch.zeros_like(failures), failures + stuck.to(failures.dtype))
        first_step = torch.where(stuck, 0.05 * first_step, first_step)
        small = moved & (value - new_value <= relative_tolerance * new_value.abs())
        x, value, grad = x_new, new_value, new_grad
        active = active & (failures < 4) & (grad.abs().amax(-1) > tolerance) & ~small
    return x.detach()
