"""Merging of barriers into convex hulls, against shapely."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import MultiPoint, Polygon, box
from shapely.ops import unary_union

from legibml.errors import ConfigError
from legibml.scene import Scene, merge_barriers, stack_scenes
from legibml.scene.batch import _hull

SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=40)

# An L of two overlapping bars (A horizontal, B vertical) and a small square C
# in the L's notch: C touches neither bar but crosses the hull of A ∪ B.
A = {"center": [0.3, 0.31], "size": [0.2, 0.02]}
B = {"center": [0.39, 0.4], "size": [0.02, 0.2]}
C = {"center": [0.28, 0.41], "size": [0.02, 0.02]}
D = {"center": [0.9, 0.4], "size": [0.2, 0.02], "angle": 30.0}  # far from the rest


def scene(barriers, items=((0.3, 0.7), (0.9, 0.7)), clearance=0.0) -> Scene:
    return Scene.from_dict(
        {
            "workspace": {"bounds": [[0, 0], [1.2, 0.8]], "start": [0.6, 0.05]},
            "items": [{"id": f"i{k}", "position": list(p), "size": [0.05, 0.05]} for k, p in enumerate(items)],
            "obstacles": [{"polygon": [[0.5, 0.1], [0.7, 0.1], [0.7, 0.15], [0.5, 0.15]]}],
            "barriers": list(barriers),
            "task": {"subtasks": [f"i{k}" for k in range(len(items))]},
            "human": {"clearance": clearance},
        }
    )


def rect(spec) -> Polygon:
    """The barrier as a shapely polygon, built independently of legibml."""
    (cx, cy), (w, h) = spec["center"], spec["size"]
    r = box(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
    return affinity.rotate(r, spec.get("angle", 0.0), origin=(cx, cy), use_radians=False)


def hull(*specs) -> Polygon:
    return unary_union([rect(s) for s in specs]).convex_hull


def barrier_polygons(sc: Scene, clearance: float = 0.0) -> list[Polygon]:
    return sc.obstacle_shapes(clearance)[len(sc.spec.obstacles) :]


def assert_same(got: Polygon, ref: Polygon, tol: float = 1e-12) -> None:
    assert got.is_valid and got.exterior.is_ccw
    assert got.area == pytest.approx(ref.area, rel=1e-9)
    assert got.symmetric_difference(ref).area < tol
    assert got.normalize().equals_exact(ref.normalize(), 1e-9)


# ------------------------------------------------------------------ merging
def test_two_overlapping_barriers_merge_into_their_convex_hull():
    a = {"center": [0.4, 0.4], "size": [0.3, 0.02]}
    b = {"center": [0.45, 0.42], "size": [0.3, 0.02], "angle": 60.0}
    assert rect(a).intersects(rect(b))
    sc = scene([a, b])
    assert sc.barrier_groups() == [[0, 1]]
    polys = barrier_polygons(sc)
    assert len(polys) == 1
    assert_same(polys[0], hull(a, b))
    # The batch keeps one row per barrier; the merged-away row is empty.
    mask = sc.to_batch().polygons().mask
    assert mask[0, 1:].sum(-1).tolist() == [len(polys[0].exterior.coords) - 1, 0]


def test_hull_touching_a_third_barrier_merges_all_three():
    for c in (rect(A), rect(B)):
        assert not c.intersects(rect(C))
    assert hull(A, B).intersects(rect(C))
    sc = scene([A, B, C])
    assert sc.barrier_groups() == [[0, 1, 2]]
    polys = barrier_polygons(sc)
    assert len(polys) == 1
    assert_same(polys[0], hull(A, B, C))


@pytest.mark.parametrize("order", [(0, 1, 2, 3), (2, 0, 1, 3), (3, 2, 1, 0), (2, 3, 0, 1)])
def test_merge_groups_do_not_depend_on_order(order):
    specs = [A, B, C, D]
    sc = scene([specs[i] for i in order])
    groups = sorted(sc.barrier_groups())
    where = {name: order.index(k) for k, name in enumerate("ABCD")}
    assert groups == sorted([sorted([where["A"], where["B"], where["C"]]), [where["D"]]])
    polys = sorted(barrier_polygons(sc), key=lambda p: p.area)
    assert_same(polys[0], rect(D))
    assert_same(polys[1], hull(A, B, C))


def test_merging_repeats_until_no_hull_touches_another():
    # A chain: hull(A, B) reaches C, and only hull(A, B, C) reaches E.
    e = {"center": [0.25, 0.385], "size": [0.005, 0.005]}
    assert not any(rect(e).intersects(rect(s)) for s in (A, B, C))
    assert not hull(A, B).intersects(rect(e))
    assert hull(A, B, C).intersects(rect(e))
    sc = scene([e, A, D, B, C])
    assert sorted(sc.barrier_groups()) == [[0, 1, 3, 4], [2]]
    polys = sorted(barrier_polygons(sc), key=lambda p: p.area)
    assert_same(polys[1], hull(A, B, C, e))


def test_non_overlapping_barriers_stay_apart():
    a = {"center": [0.3, 0.4], "size": [0.2, 0.02], "angle": 5.0}
    b = {"center": [0.3, 0.45], "size": [0.2, 0.02], "angle": -5.0}
    assert not rect(a).intersects(rect(b))
    sc = scene([a, b, D])
    assert sc.barrier_groups() == [[0], [1], [2]]
    polys = barrier_polygons(sc)
    assert len(polys) == 3
    for got, spec in zip(polys, [a, b, D]):
        assert_same(got, rect(spec))
        assert len(got.exterior.coords) == 5


def test_touching_barriers_merge():
    # Exactly representable coordinates: the bars share the edge x = 0.5.
    a = {"center": [0.375, 0.375], "size": [0.25, 0.125]}
    b = {"center": [0.625, 0.375], "size": [0.25, 0.125]}
    sc = scene([a, b])
    assert sc.barrier_groups() == [[0, 1]]
    (poly,) = barrier_polygons(sc)
    assert_same(poly, box(0.25, 0.3125, 0.75, 0.4375))
    assert len(poly.exterior.coords) == 5  # collinear corners are dropped


def test_merged_barriers_inflate_with_mitre_joins():
    sc = scene([A, B, C])
    ref = hull(A, B, C).buffer(0.03, join_style="mitre", mitre_limit=100.0)
    (got,) = barrier_polygons(sc, 0.03)
    assert_same(got, ref, tol=1e-10)


def test_item_under_the_merged_hull_is_rejected():
    # The footprint of an item at (0.34, 0.36) lies under neither bar but
    # inside the hull of the L.
    fp = box(0.315, 0.335, 0.365, 0.385)
    assert not fp.intersects(rect(A)) and not fp.intersects(rect(B)) and hull(A, B).contains(fp)
    with pytest.raises(ConfigError, match=r"barriers\[0, 1\]"):
        scene([A, B], items=((0.34, 0.36), (0.9, 0.7)))
    scene([A, B], items=((0.2, 0.6), (0.9, 0.7)))  # fine elsewhere


def test_batch_rows_merge_independently():
    base = scene([A, B, D])
    apart = base.with_layout(barrier_centers=np.array([[0.3, 0.31], [0.8, 0.6], [0.9, 0.4]]))
    batch = stack_scenes([base, apart, base])
    polys = batch.polygons()
    # One row per barrier; which rows a merged layout leaves empty is not fixed.
    counts = [sorted(row) for row in polys.mask[:, 1:].sum(-1).tolist()]
    assert counts == [[0, 4, 5], [4, 4, 4], [0, 4, 5]]
    assert_same(Polygon(polys.to_numpy(0)[1]), hull(A, B))
    assert_same(Polygon(polys.to_numpy(1)[2]), rect({"center": [0.8, 0.6], "size": [0.02, 0.2]}))


# ---------------------------------------------------------------- gradients
def test_merged_vertices_are_differentiable_in_every_members_pose():
    sc = scene([A, B, C, D])
    batch = sc.to_batch()
    centers = batch.barrier_centers.clone().requires_grad_(True)
    angles = batch.barrier_angles.clone().requires_grad_(True)
    polys = batch.replace(barrier_centers=centers, barrier_angles=angles).polygons()
    merged = polys.vertices[0, 1][polys.mask[0, 1]]  # the hull of A, B, C
    merged.sum().backward()
    # Each hull vertex is a corner of one member and moves rigidly with its
    # centre: the gradient of the coordinate sum is the count of that member's
    # corners on the hull, in x and in y.
    n_hull = merged.shape[0]
    grad = centers.grad[0]
    assert grad[3].abs().sum() == 0  # D is not in this group
    assert (grad[:3, 0] > 0).all() and torch.equal(grad[:, 0], grad[:, 1])
    assert grad[:3, 0].sum() == n_hull
    assert (angles.grad[0, :3] != 0).any()


def test_merged_area_gradient_matches_finite_differences():
    # Rotating or moving a member within its merge pattern changes the hull's
    # area smoothly; check the analytic gradient of the shoelace area.
    a = {"center": [0.4, 0.4], "size": [0.3, 0.02]}
    b = {"center": [0.45, 0.42], "size": [0.3, 0.02], "angle": 60.0}
    batch = scene([a, b]).to_batch()

    def area(centers, angles):
        polys = batch.replace(barrier_centers=centers, barrier_angles=angles).polygons(0.01)
        v, m = polys.vertices[0, 1], polys.mask[0, 1]
        v = v[m]
        x, y = v[:, 0], v[:, 1]
        return 0.5 * (x * y.roll(-1) - x.roll(-1) * y).sum()

    c0 = batch.barrier_centers.clone().requires_grad_(True)
    a0 = batch.barrier_angles.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(area, (c0, a0), eps=1e-6, atol=1e-8, rtol=1e-5)
    area(c0, a0).backward()
    assert (c0.grad[0, 0].abs().sum() > 0) and (c0.grad[0, 1].abs().sum() > 0)


# ----------------------------------------------------------- hull and merge
@SETTINGS
@given(st.lists(st.tuples(st.integers(-5, 5), st.integers(-5, 5)), min_size=3, max_size=25, unique=True))
def test_convex_hull_matches_shapely(points):
    pts = np.array(points, float)
    ref = MultiPoint(points).convex_hull
    if not isinstance(ref, Polygon):
        return  # collinear input: no polygon to compare
    out = np.empty(len(pts), dtype=np.int64)
    idx = out[: _hull(pts, np.arange(len(pts)), out)]
    got = Polygon(pts[idx])
    assert len(set(idx.tolist())) == len(idx)
    assert got.exterior.is_ccw
    assert got.symmetric_difference(ref).area == 0
    # Collinear points on hull edges are dropped: as many vertices as shapely keeps.
    assert len(idx) == len(ref.exterior.coords) - 1


def shapely_merge(corners: np.ndarray) -> list[tuple[set[int], Polygon]]:
    """The reference: merge rectangles ``(K, 4, 2)`` by shapely until no two hulls intersect."""
    groups = [{i} for i in range(len(corners))]

    def outline(group: set[int]) -> Polygon:
        return MultiPoint(corners[sorted(group)].reshape(-1, 2)).convex_hull

    changed = True
    while changed:
        changed = False
        shapes = [outline(g) for g in groups]
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                if shapes[i].intersects(shapes[j]):
                    groups[i] |= groups.pop(j)
                    changed = True
                    break
            if changed:
                break
    return [(g, outline(g)) for g in groups]


@SETTINGS
@given(st.integers(0, 2**32 - 1))
def test_merge_barriers_matches_a_shapely_fixed_point(seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(2, 6))
    specs = [
        {
            "center": rng.uniform(0, 1, 2).tolist(),
            "size": [float(rng.uniform(0.1, 0.5)), float(rng.uniform(0.01, 0.1))],
            "angle": float(rng.uniform(-180, 180)),
        }
        for _ in range(k)
    ]
    corners = np.stack([np.asarray(rect(s).exterior.coords)[:4] for s in specs])
    # legibml expects counter-clockwise corners (shapely's box is already CCW).
    corners = np.stack([c if Polygon(c).exterior.is_ccw else c[::-1] for c in corners])
    out = merge_barriers(corners)
    reference = shapely_merge(corners)
    assert sorted(sorted(m) for m, _ in out) == sorted(sorted(g) for g, _ in reference)
    flat = corners.reshape(-1, 2)
    shapes = [Polygon(flat[h]) for _, h in out]
    for (members, h), shape in zip(out, shapes):
        assert_same(shape, hull(*[specs[i] for i in members]), tol=1e-10)
        assert all(idx // 4 in members for idx in h)
    for i in range(len(shapes)):
        for j in range(i + 1, len(shapes)):
            assert not shapes[i].intersects(shapes[j])


def test_batch_merging_matches_shapely_on_random_layouts() -> None:
    """A batch's merge, with barriers switched off, gives shapely's groups' hulls, row by row."""
    from legibml.geometry import rectangle_corners
    from legibml.scene.batch import _merge_index

    rng = np.random.default_rng(1)
    b, k = 400, 4
    corners = rectangle_corners(torch.as_tensor(rng.uniform(0, 0.6, (b, k, 2))),
                                torch.as_tensor(rng.uniform(0.05, 0.3, (b, k, 2))),
                                torch.as_tensor(rng.uniform(-3, 3, (b, k)))).numpy().reshape(b, 4 * k, 2)
    active = rng.uniform(size=(b, k)) < 0.8
    index, mask = _merge_index(corners, k, active)
    merged = 0
    for row in range(b):
        present = np.flatnonzero(active[row])
        reference = shapely_merge(corners[row].reshape(k, 4, 2)[present]) if len(present) else []
        merged += len(reference) < len(present)
        got = [Polygon(corners[row][index[row, g][mask[row, g]]]) for g in range(k) if mask[row, g].any()]
        assert len(got) == len(reference), row
        assert not mask[row, len(got):].any(), row  # groups fill the first rows
        for shape, (_, want) in zip(got, reference):  # in the same order: a group keeps its first member's place
            assert_same(shape, want, tol=1e-10)
    assert merged > 100  # the layouts exercise merging, chains of it included
