"""The shortest-path human model (Tung et al.'s G_H baseline), batched over layouts.

The optimal trajectory between two points is the shortest polyline that
avoids every static obstacle and barrier, each inflated by a clearance, and
stays inside the workspace; its cost is its length in metres. It is found on
the visibility graph over the inflated obstacles' vertices:

1. Nodes are the obstacles' vertices that lie inside the bounds and outside
   every other obstacle.
2. Two points see each other when the segment between them passes through
   no obstacle shrunk by ``eps`` (so a path may run along an inflated edge or
   touch an inflated corner, but never pass through an interior). Convex
   obstacles (every barrier, and most static ones) clip the segment against
   their edges' half-planes, a few operations per segment and edge; a
   non-convex one blocks a segment that meets any of its edges.
3. All-pairs shortest paths among the nodes come from Floyd–Warshall; a
   route from a source to a target is the direct segment where the two see
   each other, otherwise the best entry and exit nodes of the graph.

The combinatorial work (visibility, Floyd–Warshall, the routes, their
polylines) runs in compiled loops over the batch, without gradient. Where
a gradient is wanted, the routes' lengths and polylines are recomputed by
tensor expressions from the coordinates along the routes the loops chose,
so they are differentiable with respect to the start, the items and the
obstacles' poses wherever the routes' combinatorics do not change
(docs/architecture.md, idea 3: no differentiation through the optimiser);
the values stay the loops'. Without a scene (free space), the optimal path
is the straight segment, in any dimension: Dragan's straight-line model.
Obstacles are planar, so 3-D points (hand positions) always go straight.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numba
import numpy as np
import torch
from torch import Tensor

from legibml.compiled import njit
from legibml.geometry import (
    compact_index,
    distances,
    points_at_arc_length,
    safe_norm,
)
from legibml.human.distribution import Spread
from legibml.human.expansion import CostExpansion, corner_cone, shortest_path_expansion
from legibml.human.model import HumanModel, Observation, PlannedTrajectories
from legibml.human.perturbations import densify
from legibml.human.visibility import (
    Blockers,
    bounding_boxes,
    float64_array,
    point_free,
    segment_clear,
    use_torch_threads,
)
from legibml.scene import SceneBatch
from legibml.scene.schema import SHORTEST_PATH_BETA


@dataclass(frozen=True)
class _Graph:
    """The visibility graph of a batch.

    Attributes:
        nodes: ``(B, N, 2)`` vertex positions (differentiable).
        valid: ``(B, N)`` usable vertices.
        blockers: The obstacles shrunk by eps, for visibility and inside tests.
        next_hop: ``(B, N, N)`` next node on the shortest path ``i → j``
            (``-1`` where unreachable).
        dist: ``(B, N, N)`` shortest-path lengths between nodes, differentiable in the
            nodes when a gradient is wanted.
    """

    nodes: Tensor
    valid: Tensor
    blockers: Blockers
    next_hop: Tensor
    dist: Tensor


#: Sine modes of the shortest path's drawn bends (the spectrum of :func:`~legibml.human.smooth_perturbations`).
SPREAD_MODES = 4

#: Points added to a route before it is bent (its corners kept, :func:`~legibml.human.densify`).
DRAW_POINTS = 24


class ShortestPathModel(HumanModel):
    """Shortest paths around inflated obstacles; cost = length (metres).

    Its rationality :attr:`beta` is :data:`~legibml.scene.schema.SHORTEST_PATH_BETA` (10 per metre, as a
    scene's default) until a caller sets it (a scene's ``[legibility] beta``, ``--beta``, a fitted value).

    Args:
        clearance: Metres by which every obstacle is inflated (the hand's or
            body's half-width and a margin).
        eps: Metres by which obstacles shrink for the visibility test, so that
            paths may graze inflated boundaries. Keep it far above the
            floating-point resolution of the coordinates (the default suits
            float64).
        spread: The relative amplitude ``κ`` of its drawn trajectories' bends
            (standard deviation ``κ c / j`` for mode ``j`` of a path of chord
            ``c``, :data:`SPREAD_MODES` modes; :mod:`legibml.human.distribution`),
            calibrated on recordings of the domain it is used in (0: the
            path itself).
    """

    name = "shortest-path"

    def __init__(self, clearance: float = 0.0, eps: float = 1e-7, spread: float = 0.0) -> None:
        if clearance < 0:
            raise ValueError(f"clearance must be >= 0 metres, got {clearance}")
        self.beta = SHORTEST_PATH_BETA
        self.clearance = float(clearance)
        self.eps = float(eps)
        self.spread: Spread = Spread(SPREAD_MODES, float(spread))
        self._graph_cache: tuple[weakref.ref, float, bool, _Graph] | None = None

    def __repr__(self) -> str:
        return f"ShortestPathModel(clearance={self.clearance})"

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_graph_cache"] = None  # a weak reference does not travel (Dask workers get the model pickled)
        return state

    # ----------------------------------------------------------------- graph
    def _graph(self, scene: SceneBatch, reuse: bool) -> _Graph:
        """The visibility graph of a batch.

        :meth:`cost_to_go`, and :meth:`plan` without autograd, reuse the last
        one when asked about the same batch object (with the same clearance
        and autograd mode), as the objective does right after planning from
        the starts, and the predictor does at every update; :meth:`plan` with
        autograd always builds it.
        """
        grad = torch.is_grad_enabled()
        cached = self._graph_cache
        if reuse and cached is not None and cached[0]() is scene and cached[1] == self.clearance and cached[2] == grad:
            return cached[3]
        graph = self._build_graph(scene)
        self._graph_cache = (weakref.ref(scene), self.clearance, grad, graph)
        return graph

    def _build_graph(self, scene: SceneBatch) -> _Graph:
        polys = scene.polygons(self.clearance)
        b, o, v, _ = polys.vertices.shape
        nodes = polys.vertices.reshape(b, o * v, 2)
        shrunk = polys.offset(-self.eps)
        blockers = Blockers(shrunk.vertices, shrunk.mask)
        lo, hi = scene.bounds[:, :1, :], scene.bounds[:, 1:, :]
        valid = polys.mask.reshape(b, o * v) & ((nodes >= lo) & (nodes <= hi)).all(-1)
        if o:
            valid = valid & blockers.free(nodes)
        # Only as many nodes as the fullest layout has: padding (merged barriers, short polygons,
        # corners inside other obstacles) would cost visibility tests and relaxations.
        keep = compact_index(valid)
        nodes, valid = torch.gather(nodes, 1, keep[..., None].expand(-1, -1, 2)), torch.gather(valid, 1, keep)
        use_torch_threads()
        d, hop = (torch.from_numpy(a) for a in _connect(float64_array(nodes), np.ascontiguousarray(valid.numpy()),
                                                           *blockers.arrays))
        # Differentiable lengths only where a gradient is wanted; else the relaxation's own sums.
        dist = self._path_lengths(nodes, hop, d.isfinite()) if torch.is_grad_enabled() and nodes.requires_grad else d
        return _Graph(nodes, valid, blockers, hop, dist)

    @staticmethod
    def _path_lengths(nodes: Tensor, hop: Tensor, reachable: Tensor) -> Tensor:
        """Differentiable lengths of the node-to-node paths encoded by ``hop``, ``(B, N, N)``."""
        b, n = hop.shape[:2]
        target = torch.arange(n).expand(b, n, n)
        cur = torch.arange(n)[:, None].expand(b, n, n).clone()
        total = nodes.new_zeros((b, n, n))
        flat = nodes.reshape(b, n, 2)
        for _ in range(max(n - 1, 0)):
            moving = reachable & (cur != target)
            if not moving.any():
                break
            nxt = torch.gather(hop.reshape(b, n * n), 1, (cur * n + target).reshape(b, n * n)).reshape(b, n, n)
            nxt = torch.where(moving, nxt, cur)
            step = _gather_points(flat, cur) - _gather_points(flat, nxt)
            total = total + torch.where(moving, safe_norm(step), torch.zeros_like(total))
            cur = nxt
        return torch.where(reachable, total, torch.full_like(total, float("inf")))

    # ------------------------------------------------------------- interface
    def cost_to_go(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None,
        pairs: Tensor | None = None,
    ) -> Tensor:
        """Shortest-path lengths (NaN for pairs not asked for in a scene); ``heading`` is ignored (no dynamics);
        3-D points go straight."""
        if scene is None or sources.shape[-1] != 2:
            return distances(sources, targets)
        return self._solve(scene, sources, targets, want_paths=False, pairs=pairs)[0]

    def plan(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None
    ) -> PlannedTrajectories:
        """Shortest paths; ``heading`` is ignored (no dynamics); 3-D points go straight."""
        if scene is None or sources.shape[-1] != 2:
            b, p, t, d = *sources.shape[:2], targets.shape[1], sources.shape[2]
            ends = [sources[:, :, None, None, :].expand(b, p, t, 1, d), targets[:, None, :, None, :].expand(b, p, t, 1, d)]
            return PlannedTrajectories(distances(sources, targets), torch.cat(ends, 3))
        cost, waypoints = self._solve(scene, sources, targets, want_paths=True)
        assert waypoints is not None  # _solve returns waypoints when asked for paths
        return PlannedTrajectories(cost, waypoints)

    def observe(self, scene: SceneBatch | None, paths: PlannedTrajectories, fractions: Tensor) -> Observation:
        """Points at fractions of arc length; the prefix cost is the arc length; no heading (lengths take none)."""
        points, arc = points_at_arc_length(paths.waypoints, fractions.to(paths.waypoints.dtype))
        return Observation(points, arc, None)

    def trajectory_cost(self, scene: SceneBatch | None, waypoints: Tensor) -> Tensor:
        """Length of each trajectory, ``(B, P)`` metres (obstacles do not change it)."""
        return safe_norm(waypoints[..., 1:, :] - waypoints[..., :-1, :]).sum(-1)

    def draw_waypoints(self, paths: PlannedTrajectories) -> Tensor:
        """The routes with :data:`DRAW_POINTS` points added along them, their corners kept."""
        return densify(paths.waypoints, DRAW_POINTS)[0]

    def bend_factor(self, scene: SceneBatch | None, waypoints: Tensor, basis: Tensor) -> Tensor:
        """Independent bends, mode ``j``'s of standard deviation ``κ c / j`` (``c`` the chord)."""
        m = basis.shape[3]
        per_mode = m // self.spread.modes
        j = torch.arange(1, self.spread.modes + 1, dtype=waypoints.dtype).repeat_interleave(per_mode)
        chord = (waypoints[..., -1, :] - waypoints[..., 0, :]).norm(dim=-1)
        sd = self.spread.scale * chord[..., None] / j
        return torch.diag_embed(torch.nan_to_num(sd))

    def cost_to_go_expansion(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None,
        pairs: Tensor | None = None,
    ) -> CostExpansion:
        """Route lengths and their exact local expansion in the source
        (:func:`~legibml.human.expansion.shortest_path_expansion`); ``heading`` is ignored."""
        if scene is None or sources.shape[-1] != 2:
            with torch.no_grad():
                paths = self.plan(scene, sources, targets)
            found = shortest_path_expansion(paths.waypoints, paths.cost)
            if pairs is None:
                return found
            value = torch.where(pairs[None], found.value, torch.full_like(found.value, math.nan))
            return CostExpansion(value, found.gradient, found.hessian, found.offset, found.slope, found.quadratic)
        g = self._graph(scene, reuse=True)
        cost, direct, head, _, _, _ = _routes(g, sources, targets, pairs, False)
        if _records(sources, targets, g):  # the routes' lengths and corners differentiable in the layout
            cost = self._solve(scene, sources, targets, want_paths=False, pairs=pairs)[0]
        p = sources.shape[1]
        corner = targets[:, None].expand(-1, p, -1, -1)
        if g.nodes.shape[1]:
            corner = torch.where(direct[..., None], corner, _gather_points(g.nodes, head))
        return corner_cone(sources[:, :, None] - corner, cost)

    def _solve(
        self, scene: SceneBatch, sources: Tensor, targets: Tensor, want_paths: bool, pairs: Tensor | None = None
    ) -> tuple[Tensor, Tensor | None]:
        g = self._graph(scene, reuse=not (want_paths and torch.is_grad_enabled()))
        b, n = g.nodes.shape[:2]
        p, t = sources.shape[1], targets.shape[1]
        cost, direct, head, last, chain, waypoints = _routes(g, sources, targets, pairs, want_paths)  # cost inf: none
        records = _records(sources, targets, g)
        if records:
            # The gradient of the same routes' lengths, recomputed from the coordinates; the values stay the loop's.
            reachable = cost.isfinite()
            lengths = safe_norm(sources[:, :, None, :] - targets[:, None, :, :])
            if n:
                enter = _gather_points(g.nodes, head)  # (B, P, T, 2)
                leave = _gather_points(g.nodes, last)
                inside = torch.gather(g.dist.reshape(b, n * n), 1, (head * n + last).reshape(b, p * t)).reshape(b, p, t)
                through = safe_norm(sources[:, :, None, :] - enter) + inside + safe_norm(leave - targets[:, None, :, :])
                lengths = torch.where(direct, lengths, through)
            lengths = torch.where(reachable, lengths, torch.zeros_like(lengths))
            cost = cost + (lengths - lengths.detach())
        if not want_paths:
            return cost, None
        waypoints = waypoints.to(sources.dtype)
        if records:  # the same polylines from the differentiable coordinates, for the gradient
            src = sources[:, :, None, None, :].expand(b, p, t, 1, 2)
            dst = targets[:, None, :, None, :].expand(b, p, t, 1, 2)
            tracked = torch.cat([src, dst], 3)
            if n:
                pts = _gather_points(g.nodes, chain.clamp(min=0).reshape(b, p * t * n)).reshape(b, p, t, n, 2)
                tracked = torch.cat([src, torch.where((chain >= 0)[..., None], pts, dst), dst], 3)
            tracked = torch.where(reachable[..., None, None], tracked, src.expand_as(tracked))
            waypoints = waypoints + (tracked - tracked.detach())
        return cost, waypoints


def _routes(graph: _Graph, sources: Tensor, targets: Tensor, pairs: Tensor | None,
            want_paths: bool) -> tuple[Tensor, ...]:
    """:func:`_route`'s outputs as tensors, the cost in the sources' dtype (the pairs ``(P, T)`` asked for)."""
    wanted = (np.ones((sources.shape[1], targets.shape[1]), dtype=np.bool_) if pairs is None
              else np.ascontiguousarray(pairs.numpy()))
    use_torch_threads()
    cost, *rest = (torch.from_numpy(a) for a in _route(
        float64_array(sources), float64_array(targets), float64_array(graph.nodes),
        np.ascontiguousarray(graph.valid.numpy()), float64_array(graph.dist),
        np.ascontiguousarray(graph.next_hop.numpy()), want_paths, wanted, *graph.blockers.arrays))
    return (cost.to(sources.dtype), *rest)


def _records(sources: Tensor, targets: Tensor, graph: _Graph) -> bool:
    """Whether autograd records the problem: on, and the sources, targets or the graph's nodes need a gradient."""
    return torch.is_grad_enabled() and any(x.requires_grad for x in (sources, targets, graph.nodes, graph.dist))


@njit(parallel=True)
def _connect(nodes: np.ndarray, valid: np.ndarray, convex: np.ndarray, counts: np.ndarray, concave: np.ndarray,
             concave_counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover (compiled)
    """The visibility graph's shortest paths: lengths ``(B, N, N)`` and next hops (``-1``: unreachable).

    An edge joins two valid nodes that see each other (each direction tested
    as :meth:`Blockers.visible` does); Floyd–Warshall then relaxes through
    every node in turn, a path taking a detour only when strictly shorter.
    """
    n_batch, n = valid.shape
    dist = np.full((n_batch, n, n), np.inf)
    hop = np.full((n_batch, n, n), -1, dtype=np.int64)
    for b in numba.prange(n_batch):
        box = bounding_boxes(b, convex, counts)
        for i in range(n):
            if not valid[b, i]:
                continue
            xi, yi = nodes[b, i, 0], nodes[b, i, 1]
            for j in range(n):
                if i == j:
                    dist[b, i, i], hop[b, i, i] = 0.0, i
                elif valid[b, j] and segment_clear(b, xi, yi, nodes[b, j, 0], nodes[b, j, 1], convex, counts, box,
                                                   concave, concave_counts):
                    dx, dy = xi - nodes[b, j, 0], yi - nodes[b, j, 1]
                    dist[b, i, j], hop[b, i, j] = math.sqrt(dx * dx + dy * dy), j
        for k in range(n):
            for i in range(n):
                dik = dist[b, i, k]
                if dik == np.inf:
                    continue
                for j in range(n):
                    alt = dik + dist[b, k, j]
                    if alt < dist[b, i, j]:
                        dist[b, i, j], hop[b, i, j] = alt, hop[b, i, k]
    return dist, hop


@njit(parallel=True)
def _route(sources: np.ndarray, targets: np.ndarray, nodes: np.ndarray, valid: np.ndarray, dist: np.ndarray,
           hop: np.ndarray, chains: bool, wanted: np.ndarray, convex: np.ndarray, counts: np.ndarray, concave: np.ndarray,
           concave_counts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                np.ndarray]:  # pragma: no cover (compiled)
    """Shortest routes from every source to every target of each layout (the loop behind ``_solve``).

    A route is the direct segment, when both ends are free and see each
    other; otherwise it enters the graph at a node ``v`` that the source
    sees and leaves it at a node ``u`` that sees the target (the first
    minimising ``u`` for each ``v``, then the first minimising ``v``).

    Only the (source, target) pairs ``wanted`` ``(P, T)`` are routed.

    Returns:
        ``cost`` ``(B, P, T)``, the route's length (inf where there is
        none, NaN for a pair not wanted); ``direct`` ``(B, P, T)``, whether it is the direct segment;
        the entry and exit nodes ``(B, P, T)`` of a route through the graph
        (0 elsewhere); and with ``chains`` the nodes along each such route
        ``(B, P, T, N)``, padded with ``-1``, and the routes as polylines
        ``(B, P, T, N + 2, 2)``: the source, the nodes, then the target
        repeated (the source repeated where there is no route). Without
        ``chains`` the last two are empty.
    """
    n_batch, n_s, n_t = sources.shape[0], sources.shape[1], targets.shape[1]
    n = nodes.shape[1]
    direct = np.full((n_batch, n_s, n_t), np.inf)
    via = np.full((n_batch, n_s, n_t), np.inf)
    head = np.zeros((n_batch, n_s, n_t), dtype=np.int64)
    last = np.zeros((n_batch, n_s, n_t), dtype=np.int64)
    chain = np.full((n_batch, n_s, n_t, n if chains else 0), -1, dtype=np.int64)
    polyline = np.empty((n_batch, n_s, n_t, n + 2 if chains else 0, 2))
    for b in numba.prange(n_batch):
        box = bounding_boxes(b, convex, counts)
        free_t = np.empty(n_t, dtype=np.bool_)
        for t in range(n_t):
            free_t[t] = point_free(b, targets[b, t, 0], targets[b, t, 1], convex, counts, concave, concave_counts)
        leg = np.full((n, n_t), np.inf)  # node u → target t
        onward = np.full((n, n_t), np.inf)  # node v → target t through the graph, leaving it at tail[v, t]
        tail = np.zeros((n, n_t), dtype=np.int64)
        graph_ready = False
        entry = np.empty(n)
        for s in range(n_s):
            sx, sy = sources[b, s, 0], sources[b, s, 1]
            free_s = point_free(b, sx, sy, convex, counts, concave, concave_counts)
            blocked = False
            for t in range(n_t):
                if not wanted[s, t]:
                    continue
                tx, ty = targets[b, t, 0], targets[b, t, 1]
                if free_s and free_t[t] and segment_clear(b, sx, sy, tx, ty, convex, counts, box, concave,
                                                          concave_counts):
                    dx, dy = sx - tx, sy - ty
                    direct[b, s, t] = math.sqrt(dx * dx + dy * dy)
                else:
                    blocked = True
            # A clear direct segment is never longer than a route through the graph (the triangle
            # inequality): the graph is searched only for the targets the source cannot see.
            if not (blocked and free_s and n):
                continue
            if not graph_ready:
                for u in range(n):
                    if not valid[b, u]:
                        continue
                    for t in range(n_t):
                        if free_t[t] and segment_clear(b, nodes[b, u, 0], nodes[b, u, 1], targets[b, t, 0],
                                                       targets[b, t, 1], convex, counts, box, concave, concave_counts):
                            dx, dy = nodes[b, u, 0] - targets[b, t, 0], nodes[b, u, 1] - targets[b, t, 1]
                            leg[u, t] = math.sqrt(dx * dx + dy * dy)
                for v in range(n):
                    for t in range(n_t):
                        best, arg = np.inf, 0
                        for u in range(n):
                            x = dist[b, v, u] + leg[u, t]
                            if x < best:
                                best, arg = x, u
                        onward[v, t], tail[v, t] = best, arg
                graph_ready = True
            for v in range(n):
                entry[v] = np.inf
                if valid[b, v] and segment_clear(b, sx, sy, nodes[b, v, 0], nodes[b, v, 1], convex, counts, box,
                                                 concave, concave_counts):
                    dx, dy = sx - nodes[b, v, 0], sy - nodes[b, v, 1]
                    entry[v] = math.sqrt(dx * dx + dy * dy)
            for t in range(n_t):
                if direct[b, s, t] < np.inf or not wanted[s, t]:
                    continue
                best, first = np.inf, 0
                for v in range(n):
                    x = entry[v] + onward[v, t]
                    if x < best:
                        best, first = x, v
                end = tail[first, t]
                via[b, s, t], head[b, s, t], last[b, s, t] = best, first, end
                if chains and best < np.inf:
                    cur = first
                    chain[b, s, t, 0] = cur
                    k = 1
                    while cur != end and k < n:
                        cur = hop[b, cur, end]
                        if cur < 0:
                            break
                        chain[b, s, t, k] = cur
                        k += 1
        for s in range(n_s if chains else 0):
            for t in range(n_t):
                reached = min(direct[b, s, t], via[b, s, t]) < np.inf
                for d in range(2):
                    polyline[b, s, t, 0, d] = sources[b, s, d]
                    end = targets[b, t, d] if reached else sources[b, s, d]
                    for k in range(n + 1):
                        node = chain[b, s, t, k] if k < n and reached else -1
                        polyline[b, s, t, k + 1, d] = nodes[b, node, d] if node >= 0 else end
    cost = np.minimum(direct, via)
    for s in range(n_s):
        for t in range(n_t):
            if not wanted[s, t]:
                cost[:, s, t] = np.nan
    return cost, direct <= via, head, last, chain, polyline


def _gather_points(nodes: Tensor, index: Tensor) -> Tensor:
    """``nodes[b, index[b, ...]]`` for ``nodes`` of shape ``(B, N, 2)``."""
    b = nodes.shape[0]
    flat = index.reshape(b, -1)
    out = torch.gather(nodes, 1, flat[..., None].expand(b, flat.shape[1], 2))
    return out.reshape(*index.shape, 2)

