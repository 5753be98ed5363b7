"""The batched L-BFGS: minima of known problems, row independence, evaluations on subsets."""

from __future__ import annotations

import torch

from legibml.human.optimiser import minimise


def _quadratics(seed: int, rows: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(rows, n, n, generator=g, dtype=torch.float64)
    hessian = a @ a.transpose(-1, -2) + 0.1 * torch.eye(n, dtype=torch.float64)
    b = torch.randn(rows, n, generator=g, dtype=torch.float64)
    return hessian, b


def test_minimise_reaches_the_minimum_of_ill_conditioned_quadratics() -> None:
    hessian, b = _quadratics(0, 32, 6)
    calls: list[int] = []

    def fn(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        calls.append(len(rows))
        h = hessian[rows]
        return 0.5 * (x[:, None, :] @ h @ x[:, :, None]).reshape(-1) - (b[rows] * x).sum(-1)

    x = minimise(fn, torch.zeros(32, 6, dtype=torch.float64), iterations=200, tolerance=1e-10)
    exact = torch.linalg.solve(hessian, b)
    assert torch.allclose(x, exact, atol=1e-6)
    assert max(calls) == 32 and min(calls) < 32  # converged rows and accepted steps are not re-evaluated


def test_minimise_solves_rosenbrock_rows_from_many_starts() -> None:
    starts = torch.tensor([[-1.2, 1.0], [0.0, 0.0], [2.0, -1.0], [-0.5, 2.5]], dtype=torch.float64)

    def fn(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        return (1 - x[:, 0]) ** 2 + 100 * (x[:, 1] - x[:, 0] ** 2) ** 2

    x = minimise(fn, starts, iterations=500, tolerance=1e-10, initial_step=None)
    assert torch.allclose(x, torch.ones_like(x), atol=1e-5)


def test_each_row_is_solved_as_if_alone() -> None:
    hessian, b = _quadratics(1, 8, 4)
    offset = torch.linspace(-1, 1, 8, dtype=torch.float64)

    def fn(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        h, c = hessian[rows], b[rows]
        quad = 0.5 * (h * x[:, None, :] * x[:, :, None]).sum((-1, -2)) - (c * x).sum(-1)
        return quad + torch.cosh(x + offset[rows, None]).sum(-1)  # not quadratic: line searches differ per row

    x0 = torch.zeros(8, 4, dtype=torch.float64)
    together = minimise(fn, x0, iterations=30)
    for row in (0, 5):
        alone = minimise(lambda x, rows, row=row: fn(x, rows + row), x0[row:row + 1], iterations=30)
        assert torch.allclose(alone[0], together[row], rtol=0, atol=1e-12), (alone[0] - together[row]).abs().max()
