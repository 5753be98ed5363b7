"""The shortest-path model's visibility test against shapely, on convex and non-convex obstacles."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from shapely.geometry import LineString, Point, Polygon

from legibml.human.visibility import Blockers

T = torch.float64


def _star(rng: np.random.Generator, n: int, convex: bool) -> np.ndarray:
    """A random simple polygon, counter-clockwise, star-shaped about its centre."""
    angles = np.sort(rng.uniform(0, 2 * math.pi, n))
    radii = np.ones(n) if convex else rng.uniform(0.3, 1.0, n)
    return rng.uniform(-0.5, 0.5, 2) + 0.6 * radii[:, None] * np.stack([np.cos(angles), np.sin(angles)], -1)


def _padded(polygons: list[list[np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor]:
    """``(B, O, V, 2)`` vertices and ``(B, O, V)`` mask of per-layout polygon lists."""
    b, o = len(polygons), max(len(p) for p in polygons)
    v = max(len(x) for p in polygons for x in p)
    vertices, mask = torch.zeros((b, o, v, 2), dtype=T), torch.zeros((b, o, v), dtype=torch.bool)
    for i, layout in enumerate(polygons):
        for j, poly in enumerate(layout):
            vertices[i, j, : len(poly)] = torch.as_tensor(poly)
            mask[i, j, : len(poly)] = True
    return vertices, mask


def _random_blockers(rng: np.random.Generator, convex: bool) -> tuple[list[list[np.ndarray]], Blockers]:
    """Six layouts of one to three random star polygons, and their blockers."""
    layouts = [[_star(rng, int(rng.integers(3, 8)), convex) for _ in range(int(rng.integers(1, 4)))] for _ in range(6)]
    return layouts, Blockers(*_padded(layouts))


def _blocked(p: np.ndarray, q: np.ndarray, poly: np.ndarray) -> bool:
    """The reference: a convex polygon blocks a segment through its interior, a non-convex one any contact."""
    shape = Polygon(poly)
    seg = Point(p) if np.array_equal(p, q) else LineString([p, q])
    if shape.convex_hull.area - shape.area <= 1e-12 * shape.area:  # convex
        return seg.relate_pattern(shape, "T********")
    return seg.intersects(shape.exterior)


@pytest.mark.parametrize("convex", [True, False])
def test_visibility_matches_shapely_on_random_polygons(convex: bool) -> None:
    rng = np.random.default_rng(7 + convex)
    layouts, blockers = _random_blockers(rng, convex)
    p = torch.as_tensor(rng.uniform(-1.2, 1.2, (6, 9, 2)))
    q = torch.as_tensor(rng.uniform(-1.2, 1.2, (6, 7, 2)))
    got = blockers.visible(p, q)
    for b, layout in enumerate(layouts):
        for i in range(9):
            for j in range(7):
                ref = not any(_blocked(p[b, i].numpy(), q[b, j].numpy(), poly) for poly in layout)
                assert bool(got[b, i, j]) == ref, (b, i, j)


def test_visibility_grazing_and_degenerate_segments() -> None:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    notch = np.array([[3.0, 0.0], [5.0, 0.0], [5.0, 2.0], [4.0, 1.0], [3.0, 2.0]])  # non-convex
    vertices, mask = _padded([[square, notch]])
    p = torch.tensor([[[-1.0, 0.0], [0.0, 0.0], [-1.0, 1.0], [0.5, 0.5], [0.5, -1.0], [3.5, 2.0], [2.0, 1.0]]], dtype=T)
    q = torch.tensor([[[2.0, 0.0], [1.0, 1.0], [1.0, -1.0], [0.5, 0.5], [0.5, 2.0], [4.5, 2.0], [3.0, 1.0]]], dtype=T)
    got = Blockers(vertices, mask).visible(p, q).diagonal(dim1=1, dim2=2)[0].tolist()
    # Along an edge; the diagonal; through a corner only; a point inside; straight through; between
    # the non-convex one's horns, above its notch (touches nothing); to its edge (contact counts).
    assert got == [True, False, True, False, False, True, False]


def test_visibility_without_obstacles_sees_everything() -> None:
    vertices, mask = torch.zeros((2, 0, 0, 2), dtype=T), torch.zeros((2, 0, 0), dtype=torch.bool)
    assert Blockers(vertices, mask).visible(torch.zeros((2, 3, 2), dtype=T), torch.ones((2, 4, 2), dtype=T)).all()


@pytest.mark.parametrize("convex", [True, False])
def test_free_matches_shapely_on_random_polygons(convex: bool) -> None:
    rng = np.random.default_rng(11 + convex)
    layouts, blockers = _random_blockers(rng, convex)
    points = torch.as_tensor(rng.uniform(-1.2, 1.2, (6, 40, 2)))
    got = blockers.free(points)
    for b, layout in enumerate(layouts):
        for i in range(40):
            ref = not any(Polygon(poly).contains(Point(points[b, i].numpy())) for poly in layout)
            assert bool(got[b, i]) == ref, (b, i)
