"""Batched planar geometry against hand values and shapely."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, Polygon

from legibml.geometry import (
    distances,
    offset_polygons,
    points_at_arc_length,
    points_in_polygons,
    rectangle_corners,
    safe_norm,
    segments_intersect,
)

SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=60)
T = torch.float64


def t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, float), dtype=T)


# ------------------------------------------------------------ rectangles
def test_rectangle_corners_axis_aligned():
    c = rectangle_corners(t([1.0, 2.0]), t([4.0, 2.0]), t(0.0))
    assert torch.allclose(c, t([[-1, 1], [3, 1], [3, 3], [-1, 3]]), atol=1e-12)


def test_rectangle_corners_rotated_quarter_turn():
    # Rotating by 90° maps local (x, y) to (-y, x).
    c = rectangle_corners(t([0.0, 0.0]), t([4.0, 2.0]), t(math.pi / 2))
    assert torch.allclose(c, t([[1, -2], [1, 2], [-1, 2], [-1, -2]]), atol=1e-12)


def test_rectangle_corners_rotated_30_degrees_batched():
    a = math.radians(30.0)
    ca, sa = math.cos(a), math.sin(a)
    center = t([[0.5, -0.25], [0.0, 0.0]])
    size = t([[0.2, 0.02], [1.0, 1.0]])
    angle = t([a, 0.0])
    c = rectangle_corners(center, size, angle)
    assert c.shape == (2, 4, 2)
    hx, hy = 0.1, 0.01
    expected = [
        [0.5 + ca * sx * hx - sa * sy * hy, -0.25 + sa * sx * hx + ca * sy * hy]
        for sx, sy in [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    ]
    assert torch.allclose(c[0], t(expected), atol=1e-12)
    assert torch.allclose(c[1], t([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]), atol=1e-12)
    # Counter-clockwise: positive shoelace area equal to w * h.
    assert Polygon(c[0].numpy()).exterior.is_ccw
    assert Polygon(c[0].numpy()).area == pytest.approx(0.2 * 0.02, rel=1e-12)


# --------------------------------------------------------------- offsets
SQUARE = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]


@pytest.mark.parametrize("d", [0.1, -0.1, 0.25, 0.0])
def test_offset_square_moves_each_side_by_d(d):
    v = t(SQUARE)[None]
    mask = torch.ones(1, 4, dtype=torch.bool)
    out = offset_polygons(v, mask, d)[0]
    expected = t([[-d, -d], [1 + d, -d], [1 + d, 1 + d], [-d, 1 + d]])
    assert torch.allclose(out, expected, atol=1e-12)


def test_offset_padded_polygon_keeps_padding_and_matches_shapely_mitre():
    # A triangle padded to 5 vertices next to a rotated rectangle.
    tri = [[0.0, 0.0], [2.0, 0.0], [0.5, 1.5], [9.0, 9.0], [9.0, 9.0]]
    rect = rectangle_corners(t([3.0, 3.0]), t([1.0, 0.4]), t(0.7)).numpy().tolist() + [[0.0, 0.0]]
    v = t([tri, rect])
    mask = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 0]], dtype=torch.bool)
    d = 0.05
    out = offset_polygons(v, mask, d)
    assert torch.equal(out[0, 3:], v[0, 3:]) and torch.equal(out[1, 4:], v[1, 4:])
    for row, n in [(0, 3), (1, 4)]:
        ref = Polygon(v[row, :n].numpy()).buffer(d, join_style="mitre", mitre_limit=100.0)
        got = Polygon(out[row, :n].numpy())
        assert got.symmetric_difference(ref).area < 1e-12
        # Every edge lies exactly d outside the original polygon.
        orig = Polygon(v[row, :n].numpy())
        for k in range(n):
            mid = (out[row, k] + out[row, (k + 1) % n]).numpy() / 2
            assert orig.exterior.distance(Point(mid)) == pytest.approx(d, abs=1e-12)


def test_offset_nonconvex_polygon_matches_shapely_mitre():
    # An L shape with one reflex vertex.
    ell = [[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]]
    v = t(ell)[None]
    mask = torch.ones(1, 6, dtype=torch.bool)
    for d in (0.1, -0.1):
        out = Polygon(offset_polygons(v, mask, d)[0].numpy())
        ref = Polygon(ell).buffer(d, join_style="mitre", mitre_limit=100.0)
        assert out.symmetric_difference(ref).area < 1e-12


def test_offset_with_and_without_gradient_agree():
    # Without gradient the offset is a compiled loop; with one, tensor expressions. Random padded polygons.
    rng = np.random.default_rng(0)
    angles = np.sort(rng.uniform(0, 2 * np.pi, (30, 3, 7)), -1)
    v = torch.as_tensor(np.stack([np.cos(angles), np.sin(angles)], -1) * rng.uniform(0.5, 2, (30, 3, 7, 1)))
    mask = torch.as_tensor(np.arange(7) < rng.integers(0, 8, (30, 3, 1)))
    for d in (0.05, -0.02):
        fast = offset_polygons(v, mask, d)
        tracked = v.clone().requires_grad_(True)
        slow = offset_polygons(tracked, mask, d)
        assert slow.requires_grad
        torch.testing.assert_close(fast, slow.detach(), rtol=0, atol=1e-14)


def test_points_at_arc_length_with_and_without_gradient_agree():
    # Without gradient a compiled loop; with one, tensor expressions (the values stay the loop's). Random
    # polylines with repeated waypoints (zero-length segments) inside and at the end, and one of zero length.
    rng = np.random.default_rng(1)
    w = rng.uniform(-1, 1, (40, 9, 3))
    w[:, 6:] = w[:, 5:6]
    w[::3, 3] = w[::3, 2]
    w[0] = w[0, :1]
    waypoints = torch.as_tensor(w)
    fractions = torch.tensor([0.0, 0.1, 0.5, 0.77, 1.0], dtype=torch.float64)
    fast = points_at_arc_length(waypoints, fractions)
    tracked = waypoints.clone().requires_grad_(True)
    slow = points_at_arc_length(tracked, fractions)
    assert slow[0].requires_grad
    for a, b in zip(fast, slow):
        torch.testing.assert_close(a, b.detach(), rtol=0, atol=0)
    # The tensor expressions alone (the gradient's) give the same values to rounding.
    (expected,) = torch.autograd.grad(slow[0].sum(), tracked)
    assert torch.isfinite(expected).all()
    lengths = (waypoints[:, 1:] - waypoints[:, :-1]).norm(dim=-1).sum(-1)
    torch.testing.assert_close(fast[1][:, -1], lengths, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(fast[0][:, -1], waypoints[:, -1], rtol=0, atol=1e-14)
    torch.testing.assert_close(fast[0][:, 0], waypoints[:, 0], rtol=0, atol=0)


# --------------------------------------------------- segment intersection
coord = st.integers(-4, 4)
point = st.tuples(coord, coord)


@SETTINGS
@given(st.lists(st.tuples(point, point, point, point), min_size=1, max_size=40))
def test_segments_intersect_matches_shapely_on_a_grid(quads):
    # Integer coordinates make the predicates exact and produce many touching,
    # collinear and degenerate cases.
    arr = np.array(quads, float)  # (N, 4, 2)
    got = segments_intersect(t(arr[:, 0]), t(arr[:, 1]), t(arr[:, 2]), t(arr[:, 3]))
    for k, (p, q, a, b) in enumerate(quads):
        ref = _geom(p, q).intersects(_geom(a, b))
        assert bool(got[k]) == ref, (p, q, a, b)


# Coordinates in metres, rounded to the nanometre: subnormal magnitudes (1e-185 m) make
# the orientation products underflow, which is no geometry a scene can hold.
METRES = st.floats(-1, 1, allow_nan=False).map(lambda v: round(v, 9))


@SETTINGS
@given(st.lists(st.lists(METRES, min_size=8, max_size=8), min_size=1, max_size=30))
def test_segments_intersect_matches_shapely_random_floats(rows):
    arr = np.array(rows, float).reshape(-1, 4, 2)
    got = segments_intersect(t(arr[:, 0]), t(arr[:, 1]), t(arr[:, 2]), t(arr[:, 3]))
    for k, (p, q, a, b) in enumerate(arr):
        ref = _geom(p, q).intersects(_geom(a, b))
        assert bool(got[k]) == ref, (p, q, a, b)


def test_segments_intersect_touching_endpoints_and_broadcast():
    p = t([[0, 0]])
    q = t([[1, 1]])
    a = t([[1, 1], [2, 2], [1, 0], [0.5, 0.5], [2, 0], [-1, -1]])
    b = t([[2, 0], [3, 3], [0, 1], [3, 0], [3, 0], [0, 0]])
    got = segments_intersect(p, q, a, b)
    assert got.tolist() == [True, False, True, True, False, True]


def _geom(p, q):
    p, q = tuple(map(float, p)), tuple(map(float, q))
    return Point(p) if p == q else LineString([p, q])


# ------------------------------------------------------ point in polygon
def _star(rng: np.random.Generator, n: int, convex: bool) -> np.ndarray:
    """A random simple polygon, counter-clockwise: star-shaped about its centre."""
    angles = np.sort(rng.uniform(0, 2 * math.pi, n))
    radii = np.ones(n) if convex else rng.uniform(0.3, 1.0, n)
    centre = rng.uniform(-0.5, 0.5, 2)
    return centre + radii[:, None] * np.stack([np.cos(angles), np.sin(angles)], -1)


@SETTINGS
@given(st.integers(0, 2**32 - 1))
def test_points_in_polygons_matches_shapely(seed):
    rng = np.random.default_rng(seed)
    b, o, vmax, p = 2, 3, 9, 40
    verts = np.zeros((b, o, vmax, 2))
    mask = np.zeros((b, o, vmax), bool)
    shapes = [[None] * o for _ in range(b)]
    for i in range(b):
        for j in range(o):
            if j == 2 and i == 1:
                continue  # an absent polygon (no vertices) contains nothing
            n = int(rng.integers(3, vmax + 1))
            poly = _star(rng, n, convex=bool(j == 0))
            verts[i, j, :n], mask[i, j, :n] = poly, True
            verts[i, j, n:] = rng.normal(size=(vmax - n, 2))  # junk padding
            shapes[i][j] = Polygon(poly)
    pts = rng.uniform(-1.6, 1.6, (b, p, 2))
    got = points_in_polygons(t(pts), t(verts), torch.as_tensor(mask))
    assert got.shape == (b, p, o)
    checked = 0
    for i in range(b):
        for j in range(o):
            for k in range(p):
                shape = shapes[i][j]
                if shape is None:
                    assert not got[i, k, j]
                    continue
                pt = Point(pts[i, k])
                if shape.exterior.distance(pt) < 1e-9:
                    continue  # boundary points may fall either way
                assert bool(got[i, k, j]) == shape.contains(pt)
                checked += 1
    assert checked > 0


# ------------------------------------------------------------ arc length
def test_points_at_arc_length_hand_polyline_with_padding():
    # (0,0) -> (3,0) -> (3,4), then two repeats of the last point; length 7.
    wp = t([[0, 0], [3, 0], [3, 4], [3, 4], [3, 4]])
    fr = t([0.0, 1 / 7, 3 / 7, 0.5, 5 / 7, 1.0])
    pts, arc = points_at_arc_length(wp, fr)
    expected = t([[0, 0], [1, 0], [3, 0], [3, 0.5], [3, 2], [3, 4]])
    assert torch.allclose(pts, expected, atol=1e-12)
    assert torch.allclose(arc, fr * 7, atol=1e-12)


def test_points_at_arc_length_batched_and_leading_repeat():
    wp = t([[[0, 0], [0, 0], [0, 2], [0, 2]], [[1, 1], [2, 1], [2, 1], [2, 1]], [[5, 5], [5, 5], [5, 5], [5, 5]]])
    fr = t([0.0, 0.25, 1.0])
    pts, arc = points_at_arc_length(wp, fr)
    assert pts.shape == (3, 3, 2) and arc.shape == (3, 3)
    assert torch.allclose(pts[0], t([[0, 0], [0, 0.5], [0, 2]]), atol=1e-12)
    assert torch.allclose(pts[1], t([[1, 1], [1.25, 1], [2, 1]]), atol=1e-12)
    assert torch.allclose(pts[2], t([[5, 5]] * 3), atol=1e-12)  # zero-length path
    assert torch.allclose(arc, t([[0, 0.5, 2], [0, 0.25, 1], [0, 0, 0]]), atol=1e-12)
    assert not pts.isnan().any()


def test_points_at_arc_length_gradient_matches_finite_differences():
    wp = t([[0.0, 0.0], [1.0, 0.2], [1.3, 1.1], [1.3, 1.1]]).requires_grad_(True)
    fr = t([0.3, 0.8])

    def f(w):
        pts, arc = points_at_arc_length(w, fr)
        return torch.cat([pts.reshape(-1), arc])

    assert torch.autograd.gradcheck(f, (wp,), eps=1e-6, atol=1e-6)


# ------------------------------------------------------------- distances
def test_safe_norm_gradient_at_zero_is_finite():
    v = torch.zeros(3, 2, dtype=T, requires_grad=True)
    n = safe_norm(v)
    n.sum().backward()
    assert torch.equal(n, torch.zeros(3, dtype=T))
    assert torch.isfinite(v.grad).all()
    v2 = t([[3.0, 4.0]]).requires_grad_(True)
    safe_norm(v2).sum().backward()
    assert torch.allclose(v2.grad, t([[0.6, 0.8]]))


def test_distances_pairwise_and_nan_free_at_coincident_points():
    a = t([[0, 0], [1, 1]]).requires_grad_(True)
    b = t([[0, 0], [4, 5], [1, 1]])
    d = distances(a, b)
    expected = t([[0, math.sqrt(41), math.sqrt(2)], [math.sqrt(2), 5, 0]])
    assert torch.allclose(d, expected)
    d.sum().backward()
    assert torch.isfinite(a.grad).all()

