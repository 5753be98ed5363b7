"""A batched L-BFGS for many independent small problems at once.

Trajectory optimisation in legibml solves thousands of independent problems
of a few dozen variables each (one per layout × source × target). This
minimiser runs L-BFGS on all of them in lock-step: every row keeps its own
curvature history and step length, and rows that have converged stop moving.
The line search is a vectorised Armijo backtracking with a short budget.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor


def minimise(
    fn: Callable[[Tensor], Tensor],
    x0: Tensor,
    iterations: int = 100,
    memory: int = 8,
    tolerance: float = 1e-9,
    armijo: float = 1e-4,
    backtracks: int = 4,
    initial_step: float = 0.01,
) -> Tensor:
    """Minimise ``fn`` independently for each row of ``x0``.

    Args:
        fn: Maps ``(R, n)`` points to ``(R,)`` values; row ``r`` of the output
            may depend on row ``r`` of the input only.
        x0: ``(R, n)`` starting points.
        iterations: Maximum L-BFGS iterations.
        memory: Curvature pairs kept per row.
        tolerance: A row stops when its gradient's max-norm falls below this.
        armijo: Sufficient-decrease constant of the line search.
        backtracks: Maximum step reductions per iteration. A row whose line
            search fails forgets its curvature pairs and retries along the
            steepest descent with a 20 times shorter first step; it stops
            after failing four times in a row. So one hard row does not make
            every row pay for a long line search.
        initial_step: Length of the first (steepest-descent) step, in the
            units of ``x``.

    Returns:
        ``(R, n)`` minimisers (detached).
    """

    def value_and_grad(x: Tensor) -> tuple[Tensor, Tensor]:
        with torch.enable_grad():
            x = x.detach().requires_grad_(True)
            value = fn(x)
            (grad,) = torch.autograd.grad(value.sum(), x)
        return value.detach(), grad

    x = x0.detach().clone()
    value, grad = value_and_grad(x)
    pairs: list[tuple[Tensor, Tensor, Tensor]] = []
    active = grad.abs().amax(-1) > tolerance
    failures = torch.zeros_like(value, dtype=torch.int64)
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
            gamma = torch.where(yy > 0, (s * y).sum(-1, keepdim=True) / yy.clamp(min=1e-300), fresh)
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
        direction = torch.where(active[:, None], direction, torch.zeros_like(direction))
        # Vectorised Armijo backtracking; a rejected step shrinks to the minimum of
        # the quadratic through f(0), f'(0) and f(step), kept within [0.1, 0.5] of it.
        step = torch.ones_like(value)
        accepted = ~active
        with torch.no_grad():
            for _ in range(backtracks):
                candidate = fn(x + step[:, None] * direction)
                ok = (candidate <= value + armijo * step * slope) & ~accepted
                accepted = accepted | ok
                if accepted.all():
                    break
                curvature = (candidate - value - slope * step).clamp(min=1e-300)
                shrunk = (-slope * step * step / (2 * curvature)).nan_to_num(0.0, 0.0, 0.0)
                shrunk = torch.minimum(torch.maximum(shrunk, 0.1 * step), 0.5 * step)
                step = torch.where(accepted, step, shrunk)
        step = torch.where(accepted, step, torch.zeros_like(step))
        x_new = x + step[:, None] * direction
        new_value, new_grad = value_and_grad(x_new)
        s_vec, y_vec = x_new - x, new_grad - grad
        sy = (s_vec * y_vec).sum(-1, keepdim=True)
        rho = torch.where(sy > 1e-12, 1.0 / sy.clamp(min=1e-300), torch.zeros_like(sy))
        pairs.append((s_vec, y_vec, rho))
        if len(pairs) > memory:
            pairs.pop(0)
        moved = step > 0
        stuck = active & ~moved
        if stuck.any():  # forget the curvature of rows whose step failed
            keep = (~stuck)[:, None].to(x.dtype)
            pairs = [(s * keep, y * keep, r * keep) for s, y, r in pairs]
        failures = torch.where(moved, torch.zeros_like(failures), failures + stuck.to(failures.dtype))
        first_step = torch.where(stuck, 0.05 * first_step, first_step)
        x = torch.where(moved[:, None], x_new, x)
        value = torch.where(moved, new_value, value)
        grad = torch.where(moved[:, None], new_grad, grad)
        active = active & (failures < 4) & (grad.abs().amax(-1) > tolerance)
    return x.detach()
