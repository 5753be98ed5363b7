"""The shortest-path human model against an independent shapely + networkx reference."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
import torch
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon, box
from shapely.ops import unary_union

from legibml.errors import ConfigError
from legibml.human import ShortestPathModel
from legibml.scene import Scene, stack_scenes

T = torch.float64


def t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, float), dtype=T)


def scene_dict(obstacles=(), barriers=(), items=((0.9, 0.9),), start=(0.05, 0.05), bounds=((0, 0), (1, 1)), clearance=0.0):
    return {
        "workspace": {"bounds": [list(b) for b in bounds], "start": list(start)},
        "items": [{"id": f"i{k}", "position": list(p), "size": [0.02, 0.02]} for k, p in enumerate(items)],
        "obstacles": [{"polygon": [list(v) for v in poly]} for poly in obstacles],
        "barriers": list(barriers),
        "task": {"subtasks": [f"i{k}" for k in range(len(items))]},
        "human": {"clearance": clearance},
    }


def make_scene(**kw) -> Scene:
    return Scene.from_dict(scene_dict(**kw))


# ---------------------------------------------------------------- reference
def _sees(p, q, polys, area) -> bool:
    """Segment ``pq`` stays in the bounds and enters no polygon's interior."""
    if p == q:
        return True
    line = LineString([p, q])
    if not area.covers(line):
        return False
    # "T********": the line's interior meets the polygon's interior, i.e.
    # line.crosses(poly) or line.within(poly). Running along an edge or
    # touching a corner is allowed.
    return not any(line.relate_pattern(poly, "T********") for poly in polys)


def reference_costs(scene: Scene, clearance: float, sources: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Visibility graph (shapely) + Dijkstra (networkx), one layout; ``(P, T)``."""
    polys = scene.obstacle_shapes(clearance)
    area = box(*scene.bounds.ravel())
    pts = [tuple(map(float, p)) for p in sources] + [tuple(map(float, p)) for p in targets]
    pts += [tuple(map(float, v)) for poly in polys for v in np.asarray(poly.exterior.coords)[:-1]]
    g = nx.Graph()
    g.add_nodes_from(range(len(pts)))
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            if _sees(pts[i], pts[j], polys, area):
                g.add_edge(i, j, weight=math.dist(pts[i], pts[j]))
    out = np.full((len(sources), len(targets)), np.inf)
    for i in range(len(sources)):
        lengths = nx.single_source_dijkstra_path_length(g, i)
        for j in range(len(targets)):
            out[i, j] = lengths.get(len(sources) + j, np.inf)
    return out


def assert_shapes_independent(scene: Scene, clearance: float) -> None:
    """The obstacles the reference uses equal shapely's own construction of them:
    mitre buffers of the static polygons and of the hulls of the barrier groups."""
    mitre = dict(join_style="mitre", mitre_limit=1e3)
    expected = [Polygon(ob.polygon).buffer(clearance, **mitre) if clearance else Polygon(ob.polygon) for ob in scene.spec.obstacles]
    for group in scene.barrier_groups():
        rects = []
        for k in group:
            vo = scene.spec.barriers[k]
            (cx, cy), (w, h) = vo.center, vo.size
            rects.append(affinity.rotate(box(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), vo.angle, origin=(cx, cy)))
        hull = unary_union(rects).convex_hull
        expected.append(hull.buffer(clearance, **mitre) if clearance else hull)
    got = scene.obstacle_shapes(clearance)
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        assert a.symmetric_difference(b).area < 1e-10


def assert_path_valid(scene: Scene, clearance: float, waypoints: np.ndarray, cost: float, src, dst) -> None:
    """Waypoints run from ``src`` to ``dst`` through free space, and their length is ``cost``."""
    assert np.allclose(waypoints[0], src, atol=1e-12) and np.allclose(waypoints[-1], dst, atol=1e-12)
    shrunk = [p.buffer(-1e-6, join_style="mitre", mitre_limit=100.0) for p in scene.obstacle_shapes(clearance)]
    area = box(*scene.bounds.ravel()).buffer(1e-9, join_style="mitre")
    length = 0.0
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        if np.array_equal(a, b):
            continue
        seg = LineString([a, b])
        length += seg.length
        assert area.covers(seg), (a, b)
        for poly in shrunk:
            assert not seg.relate_pattern(poly, "T********"), (a, b)
    assert length == pytest.approx(cost, abs=1e-9)


def free_points(rng, scene: Scene, clearance: float, n: int, margin: float = 1e-3) -> np.ndarray:
    """``n`` random points in the bounds, each ``margin`` away from every inflated obstacle."""
    polys = [p.buffer(margin) for p in scene.obstacle_shapes(clearance)]
    (x0, y0), (x1, y1) = scene.bounds
    out = []
    while len(out) < n:
        p = rng.uniform([x0, y0], [x1, y1])
        if not any(poly.contains(Point(p)) for poly in polys):
            out.append(p)
    return np.array(out)


def _random_rect(rng, lo=0.05, hi=0.4) -> list[list[float]]:
    c = rng.uniform(0.15, 0.85, 2)
    w, h = rng.uniform(lo, hi, 2)
    a = rng.uniform(0, math.pi)
    r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return (c + (np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2) @ r.T).tolist()


def _random_ell(rng) -> list[list[float]]:
    """An L shape (one reflex vertex), clockwise on purpose (scenes accept either)."""
    x, y = rng.uniform(0.1, 0.5, 2)
    s, w = rng.uniform(0.2, 0.4), rng.uniform(0.08, 0.15)
    ccw = [[x, y], [x + s, y], [x + s, y + w], [x + w, y + w], [x + w, y + s], [x, y + s]]
    return ccw[::-1]


def random_scene(rng, clearance: float) -> Scene:
    """1–4 random rectangles, L shapes and barriers (often overlapping, so that they merge)."""
    while True:
        obstacles, barriers = [], []
        for _ in range(int(rng.integers(1, 5))):
            kind = rng.integers(4)
            if kind == 0:
                obstacles.append(_random_rect(rng, hi=0.6))
            elif kind == 1:
                obstacles.append(_random_ell(rng))
            else:
                near = barriers and kind == 3
                centre = np.asarray(barriers[-1]["center"]) + rng.uniform(-0.1, 0.1, 2) if near else rng.uniform(0.1, 0.9, 2)
                barriers.append(
                    {
                        "center": centre.tolist(),
                        "size": [float(rng.uniform(0.1, 0.6)), float(rng.uniform(0.01, 0.05))],
                        "angle": float(rng.uniform(-180, 180)),
                    }
                )
        try:
            return make_scene(
                obstacles=obstacles,
                barriers=barriers,
                items=[rng.uniform(0.05, 0.95, 2).tolist()],
                start=rng.uniform(0.05, 0.95, 2).tolist(),
                clearance=clearance,
            )
        except ConfigError:
            continue  # an invalid draw (item under an obstacle, unreachable, ...)


# ------------------------------------------------------- reference agreement
@pytest.mark.parametrize("seed", range(36))
def test_costs_and_paths_match_visibility_graph_reference(seed):
    rng = np.random.default_rng(seed)
    clearance = [0.0, 0.02, 0.05][seed % 3]
    sc = random_scene(rng, clearance)
    sources = np.concatenate([sc.start[None], free_points(rng, sc, clearance, 2)])
    targets = np.concatenate([sc.item_positions, free_points(rng, sc, clearance, 3)])
    model = ShortestPathModel(clearance)
    batch = sc.to_batch()
    paths = model.plan(batch, t(sources)[None], t(targets)[None])
    cost = model.cost_to_go(batch, t(sources)[None], t(targets)[None])
    assert_shapes_independent(sc, clearance)
    ref = reference_costs(sc, clearance, sources, targets)
    got = cost[0].numpy()
    assert np.array_equal(np.isinf(got), np.isinf(ref)), (got, ref)
    finite = np.isfinite(ref)
    assert np.allclose(got[finite], ref[finite], atol=1e-6, rtol=0)
    assert torch.equal(paths.cost, cost)
    assert np.isfinite(got[0, 0])  # the scene's own goal is reachable (validated)
    assert not paths.waypoints.isnan().any()
    for i in range(len(sources)):
        for j in range(len(targets)):
            if finite[i, j]:
                assert_path_valid(sc, clearance, paths.waypoints[0, i, j].numpy(), got[i, j], sources[i], targets[j])


POCKET = dict(  # two walls cut off the corner x, y < 0.25 of the bounds
    obstacles=[
        [[0.25, -0.1], [0.3, -0.1], [0.3, 0.3], [0.25, 0.3]],
        [[-0.1, 0.25], [0.3, 0.25], [0.3, 0.3], [-0.1, 0.3]],
        [[0.5, 0.5], [0.7, 0.55], [0.6, 0.7]],
    ],
    barriers=[{"center": [0.7, 0.3], "size": [0.3, 0.02], "angle": 70.0}, {"center": [0.75, 0.3], "size": [0.3, 0.02], "angle": 110.0}],
    items=((0.9, 0.9), (0.1, 0.9)),
    start=(0.5, 0.1),
)


@pytest.mark.parametrize("clearance", [0.0, 0.03])
def test_fixed_scene_with_unreachable_pocket_matches_reference(clearance):
    sc = make_scene(**POCKET)
    grid = np.stack(np.meshgrid(np.linspace(0.03, 0.97, 7), np.linspace(0.03, 0.97, 7)), -1).reshape(-1, 2)
    polys = [p.buffer(1e-3) for p in sc.obstacle_shapes(clearance)]
    targets = np.array([g for g in grid if not any(p.contains(Point(g)) for p in polys)])
    sources = np.array([sc.start, [0.9, 0.1], [0.1, 0.1]])  # the last one is in the pocket
    got = ShortestPathModel(clearance).cost_to_go(sc.to_batch(), t(sources)[None], t(targets)[None])[0].numpy()
    ref = reference_costs(sc, clearance, sources, targets)
    assert np.isinf(ref).sum() > 0 and np.isfinite(ref).sum() > 0
    assert np.array_equal(np.isinf(got), np.isinf(ref))
    assert np.allclose(got[np.isfinite(ref)], ref[np.isfinite(ref)], atol=1e-6, rtol=0)


# --------------------------------------------------------------- hand cases
def test_free_space_cost_is_euclidean_distance():
    # No obstacles at all, and an obstacle off to the side.
    for obstacles in ([], [[[0.8, 0.0], [1.0, 0.0], [1.0, 0.1], [0.8, 0.1]]]):
        sc = make_scene(obstacles=obstacles)
        rng = np.random.default_rng(0)
        src = rng.uniform(0, 0.7, (1, 4, 2))
        dst = rng.uniform(0.2, 0.75, (1, 3, 2))
        model = ShortestPathModel(0.02)
        paths = model.plan(sc.to_batch(), t(src), t(dst))
        euclid = np.linalg.norm(src[0, :, None] - dst[0, None], axis=-1)
        assert np.allclose(paths.cost[0].numpy(), euclid, atol=1e-12)
        # Straight paths: source, then the target repeated.
        w = paths.waypoints[0].numpy()
        assert np.allclose(w[..., 0, :], src[0, :, None])
        assert np.allclose(w[..., 1:, :], dst[0, None, :, None])


WALL = dict(
    obstacles=[
        [[-0.1, 0.45], [0.4, 0.45], [0.4, 0.55], [-0.1, 0.55]],
        [[0.6, 0.45], [1.1, 0.45], [1.1, 0.55], [0.6, 0.55]],
    ],
    items=((0.1, 0.9),),
    start=(0.1, 0.1),
)


@pytest.mark.parametrize("clearance", [0.0, 0.04])
def test_wall_with_a_gap_detours_through_it(clearance):
    sc = make_scene(**WALL)
    model = ShortestPathModel(clearance)
    batch = sc.to_batch()
    paths = model.plan(batch, batch.start[:, None], batch.items)
    c = clearance
    corner_lo, corner_hi = (0.4 + c, 0.45 - c), (0.4 + c, 0.55 + c)
    expected = math.dist((0.1, 0.1), corner_lo) + (0.1 + 2 * c) + math.dist(corner_hi, (0.1, 0.9))
    assert paths.cost.item() == pytest.approx(expected, abs=1e-12)
    w = paths.waypoints[0, 0, 0].numpy()
    assert np.allclose(w[:4], [(0.1, 0.1), corner_lo, corner_hi, (0.1, 0.9)], atol=1e-12)
    assert np.allclose(w[4:], (0.1, 0.9))
    assert_path_valid(sc, clearance, w, paths.cost.item(), (0.1, 0.1), (0.1, 0.9))


def test_closing_the_gap_by_clearance_makes_the_goal_unreachable_for_the_model():
    sc = make_scene(**WALL)
    batch = sc.to_batch()
    cost = ShortestPathModel(0.11).cost_to_go(batch, batch.start[:, None], batch.items)
    assert cost.isinf().all()


BOX = [  # four overlapping walls enclosing (0.7, 0.7)
    [[0.55, 0.55], [0.85, 0.55], [0.85, 0.6], [0.55, 0.6]],
    [[0.55, 0.8], [0.85, 0.8], [0.85, 0.85], [0.55, 0.85]],
    [[0.55, 0.55], [0.6, 0.55], [0.6, 0.85], [0.55, 0.85]],
    [[0.8, 0.55], [0.85, 0.55], [0.85, 0.85], [0.8, 0.85]],
]


def test_enclosed_goal_is_unreachable_with_zero_gradient():
    sc = make_scene(obstacles=BOX, items=((0.3, 0.3),), barriers=[{"center": [0.3, 0.6], "size": [0.3, 0.02]}])
    batch = sc.to_batch()
    start = batch.start.clone().requires_grad_(True)
    obstacles = batch.obstacles.clone().requires_grad_(True)
    centers = batch.barrier_centers.clone().requires_grad_(True)
    targets = t([[[0.7, 0.7], [0.3, 0.9], [0.57, 0.7]]]).requires_grad_(True)  # enclosed, free, inside a wall
    b = batch.replace(start=start, obstacles=obstacles, barrier_centers=centers)
    model = ShortestPathModel(0.01)
    paths = model.plan(b, start[:, None], targets)
    cost = paths.cost
    assert cost[0, 0, 0].isinf() and cost[0, 0, 2].isinf() and cost[0, 0, 1].isfinite()
    assert not cost.isnan().any() and not paths.waypoints.isnan().any()
    # Unreachable: the path collapses onto the source.
    assert torch.equal(paths.waypoints[0, 0, 0], start.detach().expand_as(paths.waypoints[0, 0, 0]))
    inputs = (start, obstacles, centers, targets)
    for k in (0, 2):
        grads = torch.autograd.grad(cost[0, 0, k], inputs, retain_graph=True)
        for g in grads:
            assert not g.isnan().any() and (g == 0).all()
    # The reachable target's gradient is finite and reaches the start.
    grads = torch.autograd.grad(cost[0, 0, 1], inputs, retain_graph=True)
    assert all(g.isfinite().all() for g in grads) and grads[0].abs().sum() > 0
    # Summing over all targets (with an inf) still gives NaN-free gradients.
    obs = model.observe(b, paths, t([0.5, 1.0]))
    total = torch.where(cost.isfinite(), cost, 0.0).sum() + obs.points.sum() + obs.cost.sum()
    for g in torch.autograd.grad(total, inputs):
        assert not g.isnan().any()
    # A source inside the box reaches nothing outside it and nothing at all inside.
    inner = model.cost_to_go(batch, t([[[0.7, 0.7]]]), t([[[0.3, 0.9], [0.72, 0.7]]]))
    assert inner[0, 0, 0].isinf() and inner[0, 0, 1].item() == pytest.approx(0.02, abs=1e-12)


# --------------------------------------------------------------- batching
def test_batched_equals_one_by_one():
    base = make_scene(
        obstacles=[
            [[0.2, 0.3], [0.45, 0.3], [0.45, 0.4], [0.2, 0.4]],
            [[0.6, 0.5], [0.8, 0.45], [0.7, 0.7]],  # fewer vertices: padded
        ],
        barriers=[
            {"center": [0.5, 0.2], "size": [0.3, 0.02], "angle": 20.0},
            {"center": [0.3, 0.7], "size": [0.3, 0.02], "angle": -30.0},
            {"center": [0.8, 0.25], "size": [0.2, 0.03], "angle": 80.0},
        ],
        items=((0.1, 0.9), (0.9, 0.9), (0.5, 0.85)),
        start=(0.5, 0.05),
        clearance=0.02,
    )
    rng = np.random.default_rng(7)
    # One layout where barriers 0 and 2 cross (they merge), then random ones.
    layouts = [base.with_layout(barrier_centers=np.array([[0.75, 0.2], [0.3, 0.7], [0.8, 0.25]]))]
    while len(layouts) < 5:
        try:
            layouts.append(
                base.with_layout(
                    item_positions=rng.uniform(0.05, 0.95, (3, 2)), barrier_centers=rng.uniform(0.1, 0.9, (3, 2))
                )
            )
        except ConfigError:
            continue
    assert layouts[0].barrier_groups() == [[0, 2], [1]]
    assert any(len(sc.barrier_groups()) == 3 for sc in layouts)
    batch = stack_scenes(layouts)
    model = ShortestPathModel(0.02)
    sources = torch.cat([batch.start[:, None], t(rng.uniform(0, 1, (5, 2, 2)))], 1)
    cost = model.cost_to_go(batch, sources, batch.items)
    paths = model.plan(batch, sources, batch.items)
    assert torch.equal(paths.cost, cost)
    assert cost[:, 0].isfinite().all()  # the validated start reaches every item
    for k, sc in enumerate(layouts):
        one = sc.to_batch()
        one_paths = model.plan(one, sources[k : k + 1], one.items)
        assert torch.allclose(cost[k : k + 1], one_paths.cost, atol=1e-12, rtol=0)  # inf == inf
        # Planned trajectories are padded with their end point to the batch's node count, which depends on its fullest layout.
        mine, alone = paths.waypoints[k : k + 1], one_paths.waypoints
        pad = alone[..., -1:, :].expand(*alone.shape[:-2], mine.shape[-2] - alone.shape[-2], 2)
        assert torch.allclose(mine, torch.cat([alone, pad], -2), atol=1e-12)


# --------------------------------------------------------- finite differences
# A static quadrilateral and a merged pair of barriers; every path wraps a corner.
FD_MERGED = dict(
    bounds=((0, 0), (1.2, 0.8)),
    start=(0.05, 0.05),
    items=((0.35, 0.35), (1.0, 0.35), (0.7, 0.6)),
    obstacles=[[[0.45, 0.25], [0.75, 0.22], [0.78, 0.3], [0.48, 0.33]]],
    barriers=[
        {"center": [0.3, 0.2], "size": [0.2, 0.02], "angle": -40.0},
        {"center": [0.25, 0.25], "size": [0.2, 0.02], "angle": 50.0},
    ],
)
# A lone rotated barrier and a triangle.
FD_LONE = dict(
    start=(0.5, 0.05),
    items=((0.45, 0.8), (0.15, 0.9)),
    obstacles=[[[0.1, 0.6], [0.3, 0.6], [0.2, 0.75]]],
    barriers=[{"center": [0.5, 0.4], "size": [0.4, 0.03], "angle": 15.0}],
)
_FIELDS = ("bounds", "start", "items", "obstacles", "barrier_centers", "barrier_sizes", "barrier_angles")


def _fd_check(f, batch, field: str, h: float = 1e-6, rtol: float = 1e-5, atol: float = 1e-8) -> torch.Tensor:
    """Central finite differences of ``f(batch)`` in ``batch.<field>`` against autograd.

    ``f`` maps a batch to a ``(B, ...)`` tensor. All ``2n`` perturbed layouts
    are evaluated in one batch. Returns the ``(out, in)`` Jacobian.
    """
    x0 = getattr(batch, field).detach()
    x = x0.clone().requires_grad_(True)
    y = f(batch.replace(**{field: x})).reshape(-1)
    assert y.isfinite().all()
    jac = torch.stack([torch.autograd.grad(yi, x, retain_graph=True)[0].reshape(-1) for yi in y])
    n = x0.numel()
    step = h * torch.eye(n, dtype=T).reshape(n, *x0.shape[1:])
    big = batch.replace(**{k: getattr(batch, k).expand(2 * n, *getattr(batch, k).shape[1:]) for k in _FIELDS})
    big = big.replace(**{field: torch.cat([x0 + step, x0 - step])})
    with torch.no_grad():
        ys = f(big).reshape(2 * n, -1)
    num = ((ys[:n] - ys[n:]) / (2 * h)).T
    assert torch.allclose(jac, num, rtol=rtol, atol=atol), (field, (jac - num).abs().max())
    return jac


def _cost(model):
    return lambda b: model.cost_to_go(b, b.start[:, None], b.items)


@pytest.mark.parametrize("clearance", [0.0, 0.03])
@pytest.mark.parametrize("layout", ["merged", "lone"])
def test_cost_gradients_match_finite_differences(layout, clearance):
    sc = make_scene(**(FD_MERGED if layout == "merged" else FD_LONE))
    batch = sc.to_batch()
    model = ShortestPathModel(clearance)
    paths = model.plan(batch, batch.start[:, None], batch.items)
    # Every path wraps at least one corner: some waypoint between the ends.
    for j in range(batch.items.shape[1]):
        w = paths.waypoints[0, 0, j]
        assert (w != w[-1]).any(-1).sum() >= 2, j
    jac = {field: _fd_check(_cost(model), batch, field) for field in _FIELDS if field not in ("bounds", "barrier_sizes")}
    # The gradients are not trivially zero: each kind of input moves some cost.
    for name, j in jac.items():
        assert j.abs().max() > 1e-3, name
    if layout == "merged":
        assert sc.barrier_groups() == [[0, 1]]
        # The path to item 0 wraps hull vertices of both barriers: both pull on it.
        jc = jac["barrier_centers"].reshape(3, 2, 2)  # (item, barrier, xy)
        assert jc[0, 0].abs().sum() > 1e-3 and jc[0, 1].abs().sum() > 1e-3
        # The path to item 1 wraps the static quadrilateral.
        assert jac["obstacles"].reshape(3, 4, 2)[1].abs().sum() > 1e-3


def test_observe_gradients_match_finite_differences():
    batch = make_scene(**FD_MERGED).to_batch()
    model = ShortestPathModel(0.02)
    fractions = t([0.1, 0.35, 0.6, 0.9])

    def observed(what):
        def f(b):
            obs = model.observe(b, model.plan(b, b.start[:, None], b.items), fractions)
            return obs.points if what == "points" else obs.cost

        return f

    for what in ("points", "cost"):
        _fd_check(observed(what), batch, "start")
        _fd_check(observed(what), batch, "items")


# ------------------------------------------------------------------ observe
def test_observe_end_point_midpoint_and_partial_cost():
    sc = make_scene(**WALL)
    batch = sc.to_batch()
    model = ShortestPathModel(0.02)
    targets = torch.cat([batch.items, t([[[0.3, 0.3]]])], 1)  # around the wall, and straight
    paths = model.plan(batch, batch.start[:, None], targets)
    fractions = t([0.0, 0.25, 0.5, 1.0])
    obs = model.observe(batch, paths, fractions)
    assert obs.points.shape == (1, 1, 2, 4, 2) and obs.cost.shape == (1, 1, 2, 4)
    assert torch.allclose(obs.points[0, 0, :, -1], targets[0], atol=1e-12)
    assert torch.allclose(obs.points[0, 0, :, 0], batch.start.expand(2, 2), atol=1e-12)
    assert torch.allclose(obs.cost[0, 0], fractions * paths.cost[0, 0, :, None], atol=1e-12)
    # Straight path: the point at 0.5 is the midpoint.
    mid = (batch.start[0] + targets[0, 1]) / 2
    assert torch.allclose(obs.points[0, 0, 1, 2], mid, atol=1e-12)
    # Around the wall: the point at each fraction lies on the planned polyline,
    # at that arc length from the start.
    w = paths.waypoints[0, 0, 0].numpy()
    line = LineString(w[np.r_[True, np.any(w[1:] != w[:-1], -1)]])
    for k, f in enumerate(fractions.tolist()):
        q = obs.points[0, 0, 0, k].numpy()
        assert line.distance(Point(q)) < 1e-12
        assert line.project(Point(q)) == pytest.approx(f * paths.cost[0, 0, 0].item(), abs=1e-9)


@pytest.mark.parametrize("layout", ["merged", "lone"])
def test_observed_points_split_the_optimal_cost(layout):
    # Q on an optimal path (on inflated edges and corners, too) splits it:
    # C(S→Q) = f·C and C(Q→G) = (1 − f)·C.
    sc = make_scene(**(FD_MERGED if layout == "merged" else FD_LONE))
    batch = sc.to_batch()
    model = ShortestPathModel(0.03)
    paths = model.plan(batch, batch.start[:, None], batch.items)
    fractions = t([0.05, 0.3, 0.5, 0.75, 0.95])
    obs = model.observe(batch, paths, fractions)
    m = batch.items.shape[1]
    for j in range(m):
        q = obs.points[:, 0, j]  # (1, F, 2)
        total = paths.cost[0, 0, j]
        head = model.cost_to_go(batch, batch.start[:, None], q)[0, 0]
        tail = model.cost_to_go(batch, q, batch.items[:, j : j + 1])[0, :, 0]
        assert torch.allclose(head, fractions * total, atol=1e-9)
        assert torch.allclose(tail, (1 - fractions) * total, atol=1e-9)
        assert torch.allclose(obs.cost[0, 0, j], fractions * total, atol=1e-12)


def test_the_graph_reused_by_cost_to_go_gives_the_fresh_answer(tabletop_barriers) -> None:
    batch = tabletop_barriers.to_batch()
    model = ShortestPathModel(tabletop_barriers.clearance)
    sources = batch.items[:, :2] + 0.03
    with torch.no_grad():
        model.plan(batch, batch.start[:, None], batch.items)
        graph = model._graph_cache[3]
        reused = model.cost_to_go(batch, sources, batch.items)
        assert model._graph_cache[3] is graph  # the same batch: not rebuilt
        fresh = ShortestPathModel(tabletop_barriers.clearance).cost_to_go(batch, sources, batch.items)
        torch.testing.assert_close(reused, fresh, rtol=0, atol=0)
        moved = batch.replace(barrier_centers=batch.barrier_centers + 0.01)
        model.cost_to_go(moved, sources, batch.items)
        assert model._graph_cache[3] is not graph  # another batch: rebuilt
    import pickle

    assert pickle.loads(pickle.dumps(model))._graph_cache is None
