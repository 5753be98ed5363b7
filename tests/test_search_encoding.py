"""LayoutEncoding: solution vectors ↔ layouts, constraints, feasibility."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import torch
from shapely.geometry import Point, Polygon

from legibml.errors import ConfigError
from legibml.scene import Scene
from legibml.search.encoding import LayoutEncoding
from tests.differences import central_differences


@pytest.fixture(scope="module")
def table_enc(tabletop_barriers: Scene) -> LayoutEncoding:
    return LayoutEncoding(tabletop_barriers, barriers=4)


@pytest.fixture(scope="module")
def ware_enc(warehouse: Scene) -> LayoutEncoding:
    return LayoutEncoding(warehouse, barriers=3, barrier_size=(2.0, 0.2))


def test_names_and_layout(table_enc: LayoutEncoding, tabletop_barriers: Scene) -> None:
    enc = table_enc
    assert enc.solution_dim == 2 * 6 + 4 * 4 == len(enc.names)
    assert enc.names[:2] == ["red-square.x", "red-square.y"]
    assert enc.names[12:15] == ["barrier[0].x", "barrier[0].y", "barrier[0].angle"]
    assert enc.names[enc.switch_slice] == [f"barrier[{k}].on" for k in range(4)]
    assert enc.scene is tabletop_barriers


def test_round_trip(table_enc: LayoutEncoding, tabletop_barriers: Scene) -> None:
    sc = tabletop_barriers
    x = table_enc.encode(sc)
    assert x.shape == (table_enc.solution_dim,) and np.isfinite(x).all()
    batch = table_enc.decode(torch.as_tensor(x)[None])
    np.testing.assert_allclose(batch.items[0].numpy(), sc.item_positions, atol=1e-12)
    own = sc.to_batch()
    np.testing.assert_allclose(batch.barrier_centers[0, :2].numpy(), own.barrier_centers[0].numpy(), atol=1e-12)
    np.testing.assert_allclose(batch.barrier_angles[0, :2].numpy(), own.barrier_angles[0].numpy(), atol=1e-12)
    np.testing.assert_allclose(batch.barrier_sizes[0, :2].numpy(), own.barrier_sizes[0].numpy())
    assert batch.barrier_active[0].tolist() == [True, True, False, False]
    # The batch encodes back to the same vector.
    np.testing.assert_allclose(table_enc.encode(batch)[0], x, atol=1e-9)
    assert table_enc.violation(batch).item() == 0.0
    assert table_enc.feasible(x[None]).tolist() == [True]
    back = table_enc.to_scene(x)
    np.testing.assert_allclose(back.item_positions, sc.item_positions, atol=1e-12)
    assert len(back.spec.barriers) == 2
    for got, want in zip(back.spec.barriers, sc.spec.barriers):
        np.testing.assert_allclose(got.center, want.center, atol=1e-12)
        np.testing.assert_allclose(got.size, want.size)
        assert got.angle == pytest.approx(want.angle, abs=1e-9)
    assert back.spec.task == sc.spec.task and back.spec.legibility == sc.spec.legibility


def test_saved_scene_reloads(table_enc: LayoutEncoding, tabletop_barriers: Scene, tmp_path) -> None:
    x = table_enc.encode(tabletop_barriers)
    path = tmp_path / "layout.toml"
    table_enc.to_scene(x).save(path)
    again = Scene.from_file(path)
    np.testing.assert_allclose(again.item_positions, tabletop_barriers.item_positions, atol=1e-12)


def test_every_vector_decodes_inside(table_enc: LayoutEncoding, ware_enc: LayoutEncoding) -> None:
    rng = np.random.default_rng(0)
    for enc in (table_enc, ware_enc):
        x = rng.standard_normal((200, enc.solution_dim)) * 10.0 ** rng.integers(-3, 300, (200, 1))
        x[0] = 1e308
        x[1] = -1e308
        x[2] = np.inf
        x[3] = np.nan
        batch = enc.decode(torch.as_tensor(x))
        lo, hi = enc.scene.bounds
        r = torch.as_tensor(enc.radii)[None, :, None]
        for t in (batch.items, batch.barrier_centers, batch.barrier_angles):
            assert torch.isfinite(t).all()
        assert (batch.items - r >= torch.as_tensor(lo) - 1e-12).all()
        assert (batch.items + r <= torch.as_tensor(hi) + 1e-12).all()
        assert (batch.barrier_centers >= torch.as_tensor(lo)).all()
        assert (batch.barrier_centers <= torch.as_tensor(hi)).all()
        assert torch.isfinite(batch.barrier_corners()).all()
        assert torch.isfinite(enc.violation(batch)).all()


def _reference_ok(enc: LayoutEncoding, batch, row: int) -> bool:
    """The encoding's geometric constraints, checked independently with shapely."""
    items = batch.items[row].numpy()
    r = enc.radii
    mov = set(enc.movable)
    m = len(items)
    lo, hi = enc.scene.bounds
    for i in mov:
        if (items[i] - r[i] < lo).any() or (items[i] + r[i] > hi).any():
            return False
    for i in range(m):
        for j in range(i + 1, m):
            if (i in mov or j in mov) and np.hypot(*(items[i] - items[j])) < r[i] + r[j]:
                return False
    start = Point(batch.start[row].numpy())
    for i in mov:  # clear of the start by the footprint and the clearance
        if Point(items[i]).distance(start) < r[i] + enc.clearance:
            return False
    polys = [Polygon(p) for p in batch.polygons(0.0).to_numpy(row)]
    s = len(enc.scene.spec.obstacles)
    statics, barriers = polys[:s], polys[s:]
    for i in mov:
        for poly in statics:
            if poly.contains(Point(items[i])) or poly.exterior.distance(Point(items[i])) < r[i]:
                return False
    c = enc.clearance
    for poly in barriers:
        for i in range(m):
            need = max(r[i], math.sqrt(2) * c)
            if poly.contains(Point(items[i])) or poly.exterior.distance(Point(items[i])) < need:
                return False
        start = Point(batch.start[row].numpy())
        if poly.contains(start) or poly.exterior.distance(start) < math.sqrt(2) * c:
            return False
        if enc.scene.spec.robot is not None and shapely.intersection(poly, Polygon(enc.scene.spec.robot.area)).area > 1e-12:
            return False
    return True


@pytest.mark.parametrize("which", ["table", "ware"])
def test_violation_zero_iff_constraints_hold(which: str, table_enc: LayoutEncoding, ware_enc: LayoutEncoding) -> None:
    enc = table_enc if which == "table" else ware_enc
    x = enc.sample(150, 1)
    batch = enc.decode(torch.as_tensor(x))
    v = enc.violation(batch).numpy()
    ok = enc.geometric_ok(batch)
    assert (v >= 0).all()
    np.testing.assert_array_equal(v == 0, ok)
    assert 0 < ok.sum() < len(ok)
    reference = np.array([_reference_ok(enc, batch, b) for b in range(len(x))])
    np.testing.assert_array_equal(ok, reference)


def test_robot_area_term(ware_enc: LayoutEncoding) -> None:
    enc = ware_enc
    x = enc.encode(enc.scene)
    lo, hi = enc.scene.bounds
    col = enc.barrier_slice.start
    cases = [((6.0, 5.9), 0.0), ((6.0, 5.0), math.pi / 2), ((6.0, 5.0), 0.3), ((5.5, 5.9), math.pi / 2)]
    for n, (center, angle) in enumerate(cases):
        y = x.copy()
        frac = (np.array(center) - lo) / (hi - lo)
        y[col : col + 2] = np.log(frac / (1 - frac))
        y[col + 2] = angle
        y[enc.switch_slice.start] = 1.0
        batch = enc.decode(torch.as_tensor(y)[None])
        assert enc.violation(batch).item() > 0
        assert "robot" in " ".join(enc.violated(batch)[0])
        if n == 3:  # through the aisle: no corner inside either polygon, only crossing edges
            assert enc.violated(batch)[0] == ["robot-crossing"]
        assert not enc.feasible(y[None])[0]
        with pytest.raises(ConfigError, match="robot|search constraints"):
            enc.to_scene(y)


@pytest.mark.parametrize("which", ["table", "ware"])
def test_feasible_agrees_with_to_scene(which: str, table_enc: LayoutEncoding, ware_enc: LayoutEncoding) -> None:
    enc = table_enc if which == "table" else ware_enc
    x = enc.sample(120, 2)
    feasible = enc.feasible(x)
    assert feasible.any() and not feasible.all()
    loose = np.zeros(len(x), bool)
    for b, sol in enumerate(x):
        if feasible[b]:
            scene = enc.to_scene(sol)  # never raises
            assert len(scene.spec.barriers) == int((sol[enc.switch_slice] > 0).sum())
        else:
            with pytest.raises(ConfigError):
                enc.to_scene(sol)
        try:
            enc.to_scene(sol, strict=False)
            loose[b] = True
        except ConfigError:
            pass
    assert (loose | ~feasible).all()
    # The conservative discs reject some layouts the scene file would accept
    # (the warehouse's 0.6 m x 0.4 m bins most), but not most of them.
    assert feasible.sum() >= 0.6 * loose.sum()


def test_violation_gradient_matches_finite_differences(table_enc: LayoutEncoding, ware_enc: LayoutEncoding) -> None:
    for enc, seed in ((table_enc, 3), (ware_enc, 4)):
        x = enc.sample(40, seed)
        v = enc.violation(enc.decode(torch.as_tensor(x))).numpy()
        rows = np.flatnonzero(v > 0)[:6]
        x = torch.as_tensor(x[rows]).requires_grad_(True)
        (grad,) = torch.autograd.grad(enc.violation(enc.decode(x)).sum(), x)
        num = central_differences(lambda z, e=enc: e.violation(e.decode(z)), x)
        scale = num.abs().max().item()
        assert scale > 0
        torch.testing.assert_close(grad, num, atol=1e-6 * scale + 1e-9, rtol=1e-4)


def test_immovable_items_and_barriers_only(tabletop_barriers: Scene) -> None:
    data = tabletop_barriers.to_dict()
    data["items"][0]["movable"] = False
    scene = Scene.from_dict(data)
    enc = LayoutEncoding(scene, barriers=2)
    assert "red-square.x" not in enc.names and enc.solution_dim == 2 * 5 + 4 * 2
    x = enc.sample(5, 0)
    batch = enc.decode(torch.as_tensor(x))
    assert torch.equal(batch.items[:, 0], torch.tensor([[0.04, 0.28]] * 5, dtype=torch.float64))
    fixed = LayoutEncoding(scene, barriers=3, move_items=False)
    assert fixed.solution_dim == 12 and fixed.names[0] == "barrier[0].x"
    batch = fixed.decode(torch.as_tensor(fixed.sample(3, 0)))
    assert torch.equal(batch.items, scene.to_batch().items.expand(3, -1, -1))
    with pytest.raises(ValueError, match="more than"):
        LayoutEncoding(scene, barriers=1)


def test_encode_switches_off_empty_slots(tabletop: Scene) -> None:
    enc = LayoutEncoding(tabletop, barriers=2)
    x = enc.encode(tabletop)
    assert (x[enc.switch_slice] < 0).all()
    assert enc.decode(torch.as_tensor(x)).barrier_active.sum() == 0
    assert enc.to_scene(x).spec.barriers == []


def test_more_barriers_than_slots_is_refused(tabletop_barriers: Scene) -> None:
    with pytest.raises(ValueError, match="the scene has 2 barriers, more than the 1 barrier slots"):
        LayoutEncoding(tabletop_barriers, barriers=1)
    with pytest.raises(ValueError, match="barriers must be >= 0"):
        LayoutEncoding(tabletop_barriers, barriers=-1)
    narrow = LayoutEncoding(Scene.from_dict({**tabletop_barriers.to_dict(), "barriers": []}), barriers=1)
    with pytest.raises(ValueError, match="the layout has 2 barriers, more than the 1 barrier slots"):
        narrow.encode(tabletop_barriers)



def test_items_keep_clear_of_the_start_by_their_footprint_and_the_clearance(table_enc: LayoutEncoding) -> None:
    enc = table_enc
    base = enc.decode(torch.as_tensor(enc.encode(enc.scene))[None])
    i = enc.movable[0]
    need = enc.radii[i] + enc.clearance
    for gap in (0.98 * need, 1.02 * need):
        items = base.items.clone()
        items[0, i] = base.start[0] + torch.tensor([0.0, gap], dtype=items.dtype)
        batch = base.replace(items=items)
        broken = enc.violated(batch)[0]
        assert ("start-items" in broken) == (gap < need), (gap, need, broken)
        assert set(broken) <= {"start-items"}
        assert bool(enc.violation(batch)[0] > 0) == (gap < need)
