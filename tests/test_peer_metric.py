"""The peer's per-layout metric (``benchmarks/peer_metric.py``, the speed baseline) against a closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.test_benchmark_tables import benchmark


def _peer():
    return benchmark("peer_metric")


def _closed_form(start: np.ndarray, items: np.ndarray, beta: float) -> float:
    """Straight prefixes: the prefix length is the distance walked, so every cost has a closed form."""
    loss = 0.0
    for true, goal in enumerate(items):
        distance = np.linalg.norm(goal - start)
        samples = min(math.ceil(distance / 0.02), 500) + 1
        kept = min(samples, 100)
        direction = (goal - start) / distance
        for fraction in (0.25, 0.5, 0.75):
            k = int(fraction * kept)
            end = goal if k == samples else start + (k - 1) * 0.02 * direction
            walked = np.linalg.norm(end - start)
            cost = (walked + np.linalg.norm(items - end, axis=1)) / np.linalg.norm(items - start, axis=1)
            posterior = np.exp(-beta * cost) / np.exp(-beta * cost).sum()
            loss += -math.log(posterior[true]) * fraction
    return loss


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_peer_loss_equals_its_closed_form(seed: int) -> None:
    rng = np.random.default_rng(seed)
    start = rng.uniform(0, 0.6, 2)
    items = rng.uniform(0, 0.6, (5, 2))
    assert _peer().peer_loss(start, items, beta=5.0) == pytest.approx(_closed_form(start, items, 5.0), rel=1e-12)


def test_a_goal_behind_the_others_is_less_legible() -> None:
    peer = _peer()
    start = np.zeros(2)
    apart = np.array([[0.3, 0.0], [0.0, 0.3]])
    aligned = np.array([[0.3, 0.0], [0.35, 0.02]])
    assert peer.peer_loss(start, apart) < peer.peer_loss(start, aligned)
