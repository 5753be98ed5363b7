"""Central finite differences for gradient checks in tests."""

from __future__ import annotations

from collections.abc import Callable

import torch


def central_differences(f: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, h: float = 1e-6) -> torch.Tensor:
    """``(f(x + h e_j) − f(x − h e_j)) / 2h`` for every column ``j`` of ``x``.

    Args:
        f: Maps ``(B, n)`` points row by row to ``(B, ...)`` values.
        x: ``(B, n)`` points.
        h: Step.

    Returns:
        ``(B, ..., n)``: the Jacobian of each row's values by its point.
    """
    x = x.detach()
    columns = []
    with torch.no_grad():
        for j in range(x.shape[1]):
            e = torch.zeros_like(x)
            e[:, j] = h
            columns.append((f(x + e) - f(x - e)) / (2 * h))
    return torch.stack(columns, -1)
