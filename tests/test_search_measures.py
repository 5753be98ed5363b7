"""Search measures: exact values against numpy references, surrogates, gradients."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from legibml.scene import Scene
from legibml.search.encoding import LayoutEncoding
from legibml.search.measures import MEASURES, measure_values
from tests.differences import central_differences


@pytest.fixture(scope="module")
def enc(tabletop_barriers: Scene) -> LayoutEncoding:
    return LayoutEncoding(tabletop_barriers, barriers=3)


@pytest.fixture(scope="module")
def draws(enc: LayoutEncoding):
    x = torch.as_tensor(enc.sample(50, 7))
    return x, enc.decode(x)


def _min_distance(p: np.ndarray) -> float:
    return min(np.hypot(*(a - b)) for a, b in itertools.combinations(p, 2))


def _kendall(p: np.ndarray) -> float:
    m = len(p)
    disc = sum(1 for i, j in itertools.combinations(range(m), 2) if (p[i, 0], -p[i, 1]) > (p[j, 0], -p[j, 1]))
    return disc / (m * (m - 1) / 2)


def _reading(p: np.ndarray, top: float) -> float:
    """Kendall distance of the reading order (rows of 0.1 m from the far edge, left to right) from the file order."""
    key = [(math.floor((top - y) / 0.1), x) for x, y in p]
    m = len(p)
    return sum(1 for i, j in itertools.combinations(range(m), 2) if key[i] > key[j]) / (m * (m - 1) / 2)


def _gap_spread(p: np.ndarray, start: np.ndarray) -> float:
    theta = np.sort(np.arctan2(p[:, 1] - start[1], p[:, 0] - start[0]))
    gaps = np.append(np.diff(theta), 2 * np.pi - (theta[-1] - theta[0]))
    m = len(p)
    return float(np.std(gaps) / (2 * np.pi * np.sqrt(m - 1) / m))


def test_exact_measures_match_references(enc: LayoutEncoding, draws) -> None:
    x, batch = draws
    items = batch.items.numpy()
    start = batch.start[0].numpy()
    got = measure_values(list(MEASURES), batch, x).numpy()
    assert got.shape == (len(x), len(MEASURES))
    for b, p in enumerate(items):
        want = {
            "min_item_distance": _min_distance(p),
            "item_ordering": _kendall(p),
            "reading_order": _reading(p, float(batch.bounds[b, 1, 1])),
            "mean_pairwise_distance": np.mean([np.hypot(*(u - v)) for u, v in itertools.combinations(p, 2)]),
            "angular_gap_spread": _gap_spread(p, start),
            "active_barriers": float((x[b, enc.switch_slice] > 0).sum()),
        }
        for j, name in enumerate(MEASURES):
            assert got[b, j] == pytest.approx(want[name], abs=1e-12), name


def test_ordering_extremes(enc: LayoutEncoding, tabletop_barriers: Scene) -> None:
    x = torch.as_tensor(enc.encode(tabletop_barriers))[None]
    batch = enc.decode(x)
    assert MEASURES["item_ordering"](batch, x).item() == 0.0  # the file order runs left to right
    flipped = batch.replace(items=batch.items.flip(1))
    assert MEASURES["item_ordering"](flipped, x).item() == 1.0
    # Equal x: the item further away (larger y) comes first.
    two = batch.replace(items=torch.tensor([[[0.5, 0.2], [0.5, 0.6]]], dtype=torch.float64))
    assert MEASURES["item_ordering"](two, x).item() == 1.0


def test_gap_spread_extremes(enc: LayoutEncoding, draws) -> None:
    x, batch = draws
    m = batch.items.shape[1]
    start = batch.start[:1]
    angle = torch.arange(m, dtype=torch.float64) * 2 * math.pi / m + 0.3
    ring = start[:, None] + 0.1 * torch.stack([torch.cos(angle), torch.sin(angle)], -1)[None]
    even = batch.replace(items=ring, start=start)
    assert MEASURES["angular_gap_spread"](even, x[:1]).item() == pytest.approx(0.0, abs=1e-9)
    line = start[:, None] + torch.linspace(0.1, 0.5, m, dtype=torch.float64)[None, :, None] * torch.tensor([0.6, 0.8], dtype=torch.float64)
    assert MEASURES["angular_gap_spread"](batch.replace(items=line, start=start), x[:1]).item() == pytest.approx(1.0)


#: Measures that are continuous as they are: their "surrogate" is the measure itself.
SMOOTH_ALREADY = ("mean_pairwise_distance", "angular_gap_spread")


def test_surrogates_approach_exact(enc: LayoutEncoding, draws) -> None:
    x, batch = draws
    for name in ("min_item_distance", "item_ordering", "reading_order"):
        exact = MEASURES[name](batch, x, smooth=False)
        errors = [(MEASURES[name](batch, x, smooth=True, temperature=t) - exact).abs().max().item() for t in (1e-2, 1e-3, 1e-5)]
        assert errors[0] > 1e-3, name  # a real surrogate: another function at a large temperature
        assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-9, name
    for name in SMOOTH_ALREADY:
        torch.testing.assert_close(MEASURES[name](batch, x, smooth=True, temperature=1e-2),
                                   MEASURES[name](batch, x, smooth=False), rtol=0, atol=0)
    # Switches: the surrogate is exact for switches well on or off, and counts near-zero switches halfway.
    switches = MEASURES["active_barriers"]
    torch.testing.assert_close(switches(batch, x, smooth=True, temperature=1e-3), switches(batch, x, smooth=False),
                               rtol=0, atol=1e-12)
    assert switches(batch, torch.zeros_like(x), smooth=True).eq(1.5).all()


@pytest.mark.parametrize("name", list(MEASURES))
def test_smooth_gradients_match_finite_differences(name: str, enc: LayoutEncoding, draws) -> None:
    x0, _ = draws
    x = x0[:8].clone().requires_grad_(True)
    m = MEASURES[name]

    def f(z: torch.Tensor) -> torch.Tensor:
        return m(enc.decode(z), z, smooth=True)

    (grad,) = torch.autograd.grad(f(x).sum(), x)
    num = central_differences(f, x)
    assert num.abs().max() > 0
    torch.testing.assert_close(grad, num, atol=1e-6 * num.abs().max().item(), rtol=1e-4)


def test_registry(enc: LayoutEncoding, warehouse: Scene, draws) -> None:
    x, batch = draws
    for name, m in MEASURES.items():
        assert m.name == name and m.description
        lo, hi = m.range
        assert lo < hi
        vals = m(batch, x).numpy()
        assert np.isfinite(vals).all()
    assert MEASURES["active_barriers"].range_for(enc) == (0.0, 3.0)
    big = LayoutEncoding(warehouse, barriers=2)
    lo, hi = MEASURES["min_item_distance"].range_for(big)
    assert hi == pytest.approx(0.5 * math.hypot(12, 8) / math.hypot(1.2, 0.8))
    assert MEASURES["item_ordering"].range_for(big) == (0.0, 1.0)
    with pytest.raises(KeyError, match="unknown measure"):
        measure_values(["nope"], batch, x)
    assert measure_values([], batch, x).shape == (len(x), 0)


def test_reading_order_on_hand_made_layouts(tabletop: Scene) -> None:
    """Rows from the far edge, each left to right: the seed's "left to right and top to bottom"."""
    batch = tabletop.to_batch()
    x = torch.zeros((1, 1), dtype=torch.float64)
    measure = MEASURES["reading_order"]
    assert measure(batch, x).item() == 0.0  # the baseline: one row, in file order
    items = batch.items.clone()
    reversed_row = batch.replace(items=items.flip(1))
    assert measure(reversed_row, x).item() == 1.0
    # Red square moved to a nearer row (y 0.05 is 2 rows below the far edge at 0.34): read last of six,
    # so it comes after the 5 others: 5 of 15 pairs discordant.
    moved = items.clone()
    moved[0, 0] = torch.tensor([0.3, 0.05], dtype=torch.float64)
    assert measure(batch.replace(items=moved), x).item() == pytest.approx(5 / 15)
    # Within one row, x decides; across rows the row decides even against x.
    assert MEASURES["reading_order"](batch.replace(items=moved), x, smooth=True, temperature=1e-5).item() == \
        pytest.approx(5 / 15, abs=1e-6)
