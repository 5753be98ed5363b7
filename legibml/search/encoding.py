"""Flat solution vectors ↔ layouts of one scene, and the layout constraints.

pyribs searches over real vectors; :class:`LayoutEncoding` maps each vector
to a layout of one scene (a :class:`~legibml.scene.SceneBatch` row) and back.
The parameterisation is *unbounded* (docs/architecture.md, idea 5: pyribs'
gradient-arborescence emitter takes no solution bounds), so every real
vector decodes to a layout inside the workspace:

* a movable item's centre is ``lo + m + (hi - lo - 2 m) · sigmoid(u)`` per
  axis, with ``m`` the item's margin (by default its circumscribed radius,
  so its whole footprint stays inside the bounds);
* a barrier of fixed size has its centre
  ``lo + (hi - lo) · sigmoid(u)`` per axis, its angle the variable itself in
  radians (angles are periodic, every real is fine), and is shown iff its
  switch variable is positive.

Variable order (a contract the measures rely on): the movable items'
``x, y`` pairs in file order, then each barrier's ``x, y, angle``, then all
the barriers' switches (the last ``K`` columns).

The remaining constraints (items apart from each other and from static
obstacles, shown barriers off the items, the start and the robot's area,
every goal reachable) are checked exactly by :meth:`LayoutEncoding.feasible`
and penalised smoothly by :meth:`LayoutEncoding.violation`, which is zero
exactly when the geometric ones hold. The geometric tests are conservative:
an item counts as the disc circumscribing its footprint.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import shapely
import torch
from shapely.geometry import Polygon
from torch import Tensor

from legibml.errors import ConfigError
from legibml.geometry import cross, points_in_polygons, polygon_edges, safe_norm, segment_distances
from legibml.scene import Scene, SceneBatch

#: Fraction of the sigmoid's range kept off its ends when encoding (so logits stay finite).
_EDGE = 1e-12


def footprint_radius(scene: Scene, i: int) -> float:
    """Radius of the disc circumscribing item ``i``'s footprint, metres."""
    item = scene.spec.items[i]
    w, h = item.size
    return w / 2 if item.shape == "circle" else 0.5 * math.hypot(w, h)


class LayoutEncoding:
    """Solution vectors of one scene's layouts: movable items and ``barriers`` switchable barriers.

    Args:
        scene: The scene searched (its structure, task, fixed items and
            static obstacles).
        barriers: Number of barrier slots ``K``. The scene's own virtual
            obstacles fill the first slots (keeping their sizes); the other
            slots have ``barrier_size``.
        barrier_size: ``(length, thickness)`` of new barriers, metres.
        move_items: Whether the movable items' positions are variables
            (``False``: only barriers are searched).
        margin: Metres kept between a moved item's centre and the bounds;
            ``None``: each item's circumscribed radius.

    Raises:
        ValueError: The scene has more barriers than ``barriers``,
            or a margin leaves no room.

    Attributes:
        scene: The scene.
        barriers: ``K``.
        movable: Indices of the moved items.
        radii: ``(M,)`` circumscribed radii of the items, metres.
        names: One label per variable, e.g. ``"red-square.x"``, ``"barrier[0].on"``.
    """

    def __init__(
        self,
        scene: Scene,
        barriers: int,
        barrier_size: tuple[float, float] = (0.2, 0.02),
        move_items: bool = True,
        margin: float | None = None,
    ) -> None:
        own = scene.spec.barriers
        if barriers < 0:
            raise ValueError(f"barriers must be >= 0, got {barriers}")
        if len(own) > barriers:
            raise ValueError(f"the scene has {len(own)} barriers, more than the {barriers} barrier slots")
        if len(barrier_size) != 2 or min(barrier_size) <= 0:
            raise ValueError(f"barrier_size must be two positive lengths, got {barrier_size}")
        self.scene = scene
        self.barriers = int(barriers)
        self.barrier_size = (float(barrier_size[0]), float(barrier_size[1]))
        self.move_items = bool(move_items)
        m = len(scene.item_ids)
        self.radii = np.array([footprint_radius(scene, i) for i in range(m)])
        self.movable = [i for i, item in enumerate(scene.spec.items) if item.movable] if move_items else []
        lo, hi = scene.bounds
        extent = hi - lo
        if margin is None:
            margins = self.radii * (1 + 1e-9) + 1e-12
        else:
            margins = np.full(m, float(margin))
        self.margins = margins
        for i in self.movable:
            if 2 * margins[i] >= extent.min():
                raise ValueError(f"margin {margins[i]:g} m of item {scene.item_ids[i]!r} leaves no room in the bounds")
        sizes = [tuple(v.size) for v in own] + [self.barrier_size] * (self.barriers - len(own))
        self.sizes = np.array(sizes, float).reshape(self.barriers, 2)
        self.clearance = scene.clearance
        self._base = scene.to_batch(torch.float64)
        self._robot = None if scene.spec.robot is None else np.asarray(scene.spec.robot.area, float)
        names = []
        for i in self.movable:
            names += [f"{scene.item_ids[i]}.x", f"{scene.item_ids[i]}.y"]
        for k in range(self.barriers):
            names += [f"barrier[{k}].x", f"barrier[{k}].y", f"barrier[{k}].angle"]
        names += [f"barrier[{k}].on" for k in range(self.barriers)]
        self.names: list[str] = names

    # ------------------------------------------------------------ the layout
    @property
    def solution_dim(self) -> int:
        """Number of variables ``n = 2·(moved items) + 4·K``."""
        return len(self.names)

    @property
    def item_slice(self) -> slice:
        """Columns of the moved items' ``x, y`` pairs."""
        return slice(0, 2 * len(self.movable))

    @property
    def barrier_slice(self) -> slice:
        """Columns of the barriers' ``x, y, angle`` triples."""
        start = 2 * len(self.movable)
        return slice(start, start + 3 * self.barriers)

    @property
    def switch_slice(self) -> slice:
        """Columns of the barriers' switches (the last ``K``)."""
        return slice(self.solution_dim - self.barriers, self.solution_dim)

    def _lo_extent(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.scene.bounds
        return lo, hi - lo

    def encode(self, layout: Scene | SceneBatch) -> np.ndarray:
        """The solution vector of a layout of this scene.

        Args:
            layout: A scene of the same structure (its items and its
                barriers, which fill the first barrier slots; the
                rest are switched off), or a batch of ``B`` layouts.

        Returns:
            ``(n,)`` for a scene, ``(B, n)`` for a batch, float64.
        """
        if isinstance(layout, Scene):
            return self.encode(layout.to_batch(torch.float64))[0]
        b = layout.size
        lo, extent = self._lo_extent()
        items = layout.items.detach().cpu().numpy().astype(float)
        out = np.zeros((b, self.solution_dim))
        col = 0
        for i in self.movable:
            m = self.margins[i]
            frac = (items[:, i] - lo - m) / (extent - 2 * m)
            out[:, col : col + 2] = _logit(frac)
            col += 2
        k_in = layout.barrier_centers.shape[1]
        if k_in > self.barriers:
            raise ValueError(f"the layout has {k_in} barriers, more than the {self.barriers} barrier slots")
        centers = layout.barrier_centers.detach().cpu().numpy().astype(float)
        angles = layout.barrier_angles.detach().cpu().numpy().astype(float)
        active = (
            np.ones((b, k_in), bool) if layout.barrier_active is None else layout.barrier_active.cpu().numpy().astype(bool)
        )
        for k in range(self.barriers):
            if k < k_in:
                out[:, col : col + 2] = _logit((centers[:, k] - lo) / extent)
                out[:, col + 2] = angles[:, k]
            col += 3
        switches = -np.ones((b, self.barriers))
        switches[:, :k_in] = np.where(active, 1.0, -1.0)
        out[:, col:] = switches
        return out

    def decode(self, solutions: Tensor) -> SceneBatch:
        """The layouts of solution vectors, differentiable in the continuous variables.

        Args:
            solutions: ``(B, n)`` (or ``(n,)``); any real values (NaN reads as 0).

        Returns:
            A batch of ``B`` layouts; immovable items and barrier sizes
            fixed, ``barrier_active`` from the switches.
        """
        x = torch.as_tensor(solutions)
        if not x.is_floating_point():
            x = x.to(torch.float64)
        if x.ndim == 1:
            x = x[None]
        if x.shape[-1] != self.solution_dim:
            raise ValueError(f"expected solutions with {self.solution_dim} columns, got shape {tuple(x.shape)}")
        x = torch.nan_to_num(x)
        dtype = x.dtype
        b = x.shape[0]
        base = self._base
        lo_np, ext_np = self._lo_extent()
        lo = torch.as_tensor(lo_np, dtype=dtype)
        ext = torch.as_tensor(ext_np, dtype=dtype)
        items = base.items.to(dtype).expand(b, -1, -1).clone()
        if self.movable:
            u = x[:, self.item_slice].reshape(b, len(self.movable), 2)
            m = torch.as_tensor(self.margins[self.movable], dtype=dtype)[:, None]
            pos = lo + m + (ext - 2 * m) * torch.sigmoid(u)
            items[:, self.movable] = pos
        k = self.barriers
        bar = x[:, self.barrier_slice].reshape(b, k, 3)
        centers = lo + ext * torch.sigmoid(bar[..., :2])
        angles = bar[..., 2]
        active = x[:, self.switch_slice] > 0
        sizes = torch.as_tensor(self.sizes, dtype=dtype).expand(b, k, 2)
        fixed = base.expand(b)  # bounds, start and static obstacles: the scene's
        return fixed.replace(bounds=fixed.bounds.to(dtype), start=fixed.start.to(dtype),
                             obstacles=fixed.obstacles.to(dtype), items=items, barrier_centers=centers,
                             barrier_sizes=sizes, barrier_angles=angles, barrier_active=active)

    def sample(self, count: int, rng: np.random.Generator | int | None = None, p_on: float = 0.5) -> np.ndarray:
        """Random solution vectors: positions uniform in the workspace, angles uniform, switches on with ``p_on``.

        Returns:
            ``(count, n)`` float64 (not necessarily feasible).
        """
        rng = np.random.default_rng(rng)
        out = np.zeros((count, self.solution_dim))
        nu = 2 * len(self.movable)
        out[:, :nu] = _logit(rng.uniform(size=(count, nu)))
        bar = out[:, self.barrier_slice].reshape(count, self.barriers, 3)
        bar[..., :2] = _logit(rng.uniform(size=(count, self.barriers, 2)))
        bar[..., 2] = rng.uniform(-math.pi, math.pi, size=(count, self.barriers))
        out[:, self.barrier_slice] = bar.reshape(count, -1)
        out[:, self.switch_slice] = np.where(rng.uniform(size=(count, self.barriers)) < p_on, 1.0, -1.0)
        return out

    # ----------------------------------------------------------- constraints
    def _terms(self, batch: SceneBatch) -> dict[str, tuple[Tensor, Tensor]]:
        """Every constraint as ``(slack, exact_ok)``: hinge arguments ``(B, ...)`` (> 0: violated) and exact tests."""
        dtype = batch.dtype
        m = batch.items.shape[1]
        s = batch.obstacles.shape[1]
        r = torch.as_tensor(self.radii, dtype=dtype)
        moving = torch.zeros(m, dtype=torch.bool)
        moving[self.movable] = True
        items = batch.items
        terms: dict[str, tuple[Tensor, Tensor]] = {}
        # Items inside the bounds (footprint disc): guaranteed by the default margin.
        lo, hi = batch.bounds[:, :1, :], batch.bounds[:, 1:, :]
        rr = r[None, :, None]
        slack = torch.cat([lo + rr - items, items - (hi - rr)], -1)  # (B, M, 4)
        slack = torch.where(moving[None, :, None], slack, torch.full_like(slack, -1.0))
        terms["bounds"] = (slack, slack <= 0)
        # Moved items clear of the start (the hand rest, the worker's repository): centre distance >= r_i + clearance.
        if self.movable:
            d = safe_norm(items[:, self.movable] - batch.start[:, None])
            need = r[self.movable] + self.clearance
            terms["start-items"] = (need - d, d >= need)
        # Item pairs (not both fixed): centre distance >= r_i + r_j.
        if m >= 2:
            i, j = np.triu_indices(m, 1)
            keep = moving[i] | moving[j]
            i, j = i[keep.numpy()], j[keep.numpy()]
            d = safe_norm(items[:, i] - items[:, j])
            slack = (r[i] + r[j]) - d
            terms["items"] = (slack, d >= r[i] + r[j])
        polys = batch.polygons(0.0)
        verts, mask = polys.vertices, polys.mask
        # Moved items vs static obstacles.
        if s and self.movable:
            pts = items[:, self.movable]
            sd = _signed_distance(pts, verts[:, :s], mask[:, :s])  # (B, P, S)
            need = r[self.movable][None, :, None]
            terms["static"] = (need - sd, sd >= need)
        k = batch.barrier_centers.shape[1]
        if k:
            bv, bm = verts[:, s:], mask[:, s:]
            # Items vs barriers: off the footprint disc, and the goal outside the inflated barrier.
            rho = torch.clamp(r, min=math.sqrt(2.0) * self.clearance)[None, :, None]
            sd = _signed_distance(items, bv, bm)  # (B, M, K)
            terms["barrier-items"] = (rho - sd, sd >= rho)
            # The start outside every barrier inflated by the clearance (mitre corners: √2 c).
            start_need = math.sqrt(2.0) * self.clearance
            sd = _signed_distance(batch.start[:, None], bv, bm)  # (B, 1, K)
            terms["barrier-start"] = (start_need - sd, sd >= start_need)
            if self._robot is not None:
                terms.update(self._robot_terms(bv, bm))
        return terms

    def _robot_terms(self, bv: Tensor, bm: Tensor) -> dict[str, tuple[Tensor, Tensor]]:
        """Barrier polygons ``(B, K, V, 2)`` vs the robot's area: no vertex inside the other, no proper crossing."""
        b, k, v, _ = bv.shape
        dtype = bv.dtype
        robot = torch.as_tensor(self._robot, dtype=dtype)
        n = robot.shape[0]
        rv = robot.expand(b, 1, n, 2)
        rmask = torch.ones((b, 1, n), dtype=torch.bool)
        out = {}
        # Barrier vertices strictly inside the robot's area.
        sd = _signed_distance(bv.reshape(b, k * v, 2), rv, rmask)[..., 0]  # (B, K·V)
        sd = torch.where(bm.reshape(b, k * v), sd, torch.full_like(sd, 1.0))
        out["robot-vertices"] = (-sd, sd >= 0)
        # Robot vertices strictly inside a barrier.
        sd = _signed_distance(rv[:, 0], bv, bm)  # (B, n, K)
        out["robot-area"] = (-sd, sd >= 0)
        # Proper crossings of a barrier edge pq and a robot edge ab: depth = the nearest endpoint's distance.
        p, q = polygon_edges(bv, bm)  # (B, K, V, 2)
        a = robot
        c = torch.roll(robot, -1, 0)
        p, q = p[..., None, :], q[..., None, :]  # (B, K, V, 1, 2)
        d1, d2 = cross(a, c, p), cross(a, c, q)
        d3, d4 = cross(p, q, a), cross(p, q, c)
        crossing = (d1 * d2 < 0) & (d3 * d4 < 0) & bm[..., None]
        depth = torch.stack(
            [segment_distances(p, a, c), segment_distances(q, a, c), segment_distances(a, p, q), segment_distances(c, p, q)],
            -1,
        ).min(-1).values
        slack = torch.where(crossing, depth, torch.full_like(depth, -1.0))
        out["robot-crossing"] = (slack, ~crossing)
        return out

    def violation(self, batch: SceneBatch) -> Tensor:
        """Smooth constraint penalty: the sum of squared hinge violations, square metres.

        Zero exactly when every geometric constraint holds (see
        :meth:`geometric_ok`); differentiable (C¹ in each term) with
        respect to item and barrier poses wherever the barriers' merge
        pattern does not change. Reachability is not penalised.

        Returns:
            ``(B,)`` non-negative.
        """
        total = batch.items.new_zeros(batch.size)
        for slack, _ in self._terms(batch).values():
            total = total + slack.clamp(min=0).square().reshape(batch.size, -1).sum(-1)
        return total

    def geometric_ok(self, batch: SceneBatch) -> np.ndarray:
        """The exact geometric tests, ``(B,)`` bool (reachability excluded)."""
        with torch.no_grad():
            ok = torch.ones(batch.size, dtype=torch.bool)
            for _, exact in self._terms(batch).values():
                ok &= exact.reshape(batch.size, -1).all(-1)
        return ok.numpy()

    def violated(self, batch: SceneBatch) -> list[list[str]]:
        """For each layout, the names of the geometric constraints it breaks."""
        with torch.no_grad():
            terms = {name: exact.reshape(batch.size, -1).all(-1) for name, (_, exact) in self._terms(batch).items()}
        return [[name for name, ok in terms.items() if not bool(ok[row])] for row in range(batch.size)]

    def reachable(self, batch: SceneBatch) -> np.ndarray:
        """Whether every item is reachable from the start under the shortest-path model, ``(B,)`` bool."""
        from legibml.human import ShortestPathModel

        if batch.size == 0:
            return np.zeros(0, bool)
        with torch.no_grad():
            cost = ShortestPathModel(self.clearance).cost_to_go(batch, batch.start[:, None], batch.items)
        return torch.isfinite(cost).reshape(batch.size, -1).all(-1).numpy()

    def feasible(self, solutions: np.ndarray) -> np.ndarray:
        """The exact feasibility of solution vectors, ``(B,)`` bool.

        Decodes, applies the geometric tests of :meth:`violation` exactly and
        then checks that every goal is reachable. A feasible solution's
        :meth:`to_scene` succeeds.
        """
        x = torch.as_tensor(np.asarray(solutions, dtype=np.float64))
        if x.ndim == 1:
            x = x[None]
        with torch.no_grad():
            batch = self.decode(x)
            ok = self.geometric_ok(batch)
            rows = np.flatnonzero(ok)
            if len(rows):
                ok[rows] = self.reachable(batch.select(torch.as_tensor(rows)))
        return ok

    # ------------------------------------------------------------ scene files
    def to_scene(self, solution: np.ndarray | Sequence[float], strict: bool = True) -> Scene:
        """The layout of one solution as a validated scene (shown barriers only).

        Args:
            solution: ``(n,)`` solution vector.
            strict: Also require the encoding's own (conservative)
                constraints, so that ``to_scene`` succeeds exactly when
                :meth:`feasible` holds (up to measure-zero boundary cases).

        Raises:
            ConfigError: The layout is invalid: the scene file's checks, a
                barrier overlapping the robot's area, or (``strict``) a
                broken encoding constraint.
        """
        x = np.asarray(solution, dtype=np.float64).reshape(-1)
        with torch.no_grad():
            batch = self.decode(torch.as_tensor(x)[None])
        items = batch.items[0].numpy()
        centers = batch.barrier_centers[0].numpy()
        angles = batch.barrier_angles[0].numpy()
        assert batch.barrier_active is not None  # decode sets it from the switches
        active = batch.barrier_active[0].numpy()
        data = self.scene.to_dict()
        for item, pos in zip(data["items"], items):
            item["position"] = [float(pos[0]), float(pos[1])]
        data["barriers"] = [
            {
                "center": [float(centers[k, 0]), float(centers[k, 1])],
                "size": [float(self.sizes[k, 0]), float(self.sizes[k, 1])],
                "angle": float(math.degrees(math.remainder(float(angles[k]), 2 * math.pi))),
            }
            for k in range(self.barriers)
            if active[k]
        ]
        source = f"{self.scene.source} (search layout)"
        scene = Scene.from_dict(data, source=source)
        if self._robot is not None and data["barriers"]:
            robot = Polygon(self._robot)
            statics = len(scene.spec.obstacles)
            for poly, members in zip(scene.obstacle_shapes(0.0)[statics:], scene.barrier_groups()):
                if shapely.intersection(poly, robot).area > 0:
                    raise ConfigError(source, f"barriers{members}", "overlaps robot.area (expected outside it)")
        if strict:
            broken = self.violated(batch)[0]
            if broken:
                raise ConfigError(source, "", f"breaks the search constraints: {', '.join(broken)}")
        return scene


# ---------------------------------------------------------------- helpers
def _logit(frac: np.ndarray) -> np.ndarray:
    f = np.clip(frac, _EDGE, 1 - _EDGE)
    return np.log(f) - np.log1p(-f)


def _signed_distance(points: Tensor, vertices: Tensor, mask: Tensor) -> Tensor:
    """Signed distance from points to padded polygons: negative inside, ``inf`` for absent polygons.

    Args:
        points: ``(B, P, 2)``.
        vertices: ``(B, O, V, 2)``.
        mask: ``(B, O, V)``.

    Returns:
        ``(B, P, O)``.
    """
    a, c = polygon_edges(vertices, mask)  # (B, O, V, 2)
    d = segment_distances(points[:, :, None, None, :], a[:, None], c[:, None])  # (B, P, O, V)
    d = torch.where(mask[:, None], d, torch.full_like(d, math.inf))
    d = d.min(-1).values
    inside = points_in_polygons(points.detach(), vertices.detach(), mask)
    return torch.where(inside, -d, d)
