"""The shortest-path human model (Tung et al.'s G_H baseline), batched in torch.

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
3. All-pairs shortest paths among the nodes come from Floyd–Warshall, run
   without gradient; the costs are then recomputed along the chosen paths
   from the vertex coordinates, so they are differentiable with respect to
   the start, the items and the obstacles' poses wherever the path's
   combinatorics do not change (docs/architecture.md, idea 3: no differentiation through
   the optimiser).

Everything is a tensor operation over the batch; there is no Python loop
over layouts, sources or targets (the loops run over graph nodes only).
Without a scene (free space), the optimal path is the straight segment, in
any dimension: Dragan's straight-line model. Obstacles are planar, so 3-D
points (hand positions) always go straight.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numba
import numpy as np
import torch
from torch import Tensor

from legibml.geometry import (
    compact_index,
    distances,
    points_at_arc_length,
    tangent_at_arc_length,
    safe_norm,
)
from legibml.human.model import HumanModel, Observation, Paths
from legibml.human.visibility import Blockers
from legibml.scene import SceneBatch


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


class ShortestPathModel(HumanModel):
    """Shortest paths around inflated obstacles; cost = length (metres).

    Args:
        clearance: Metres by which every obstacle is inflated (the hand's or
            body's half-width and a margin).
        eps: Metres by which obstacles shrink for the visibility test, so that
            paths may graze inflated boundaries. Keep it far above the
            floating-point resolution of the coordinates (the default suits
            float64).
    """

    name = "shortest-path"

    def __init__(self, clearance: float = 0.0, eps: float = 1e-7) -> None:
        if clearance < 0:
            raise ValueError(f"clearance must be >= 0 metres, got {clearance}")
        self.clearance = float(clearance)
        self.eps = float(eps)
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

        :meth:`plan` always builds it; :meth:`cost_to_go` reuses the last one
        when asked about the same batch object (with the same clearance and
        autograd mode), as the objective does right after planning from the
        starts, and the predictor does at every update.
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
        with torch.no_grad():
            see = blockers.visible(nodes, nodes) & valid[:, :, None] & valid[:, None, :]
            d = torch.where(see, distances(nodes, nodes), torch.full_like(see, float("inf"), dtype=nodes.dtype))
            n = nodes.shape[1]
            idx = torch.arange(n)
            d[:, idx, idx] = torch.where(valid, 0.0, float("inf")).to(d.dtype)
            hop = torch.where(d.isfinite(), idx.expand(b, n, n), -1)
            for k in range(n):
                alt = d[:, :, k : k + 1] + d[:, k : k + 1, :]
                better = alt < d
                d = torch.where(better, alt, d)
                hop = torch.where(better, hop[:, :, k : k + 1].expand(b, n, n), hop)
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
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None
    ) -> Tensor:
        """Shortest-path lengths; ``heading`` is ignored (no dynamics); 3-D points go straight."""
        if scene is None or sources.shape[-1] != 2:
            return distances(sources, targets)
        return self._solve(scene, sources, targets, want_paths=False)[0]

    def plan(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None
    ) -> Paths:
        """Shortest paths; ``heading`` is ignored (no dynamics); 3-D points go straight."""
        if scene is None or sources.shape[-1] != 2:
            b, p, t, d = *sources.shape[:2], targets.shape[1], sources.shape[2]
            ends = [sources[:, :, None, None, :].expand(b, p, t, 1, d), targets[:, None, :, None, :].expand(b, p, t, 1, d)]
            return Paths(distances(sources, targets), torch.cat(ends, 3))
        cost, waypoints = self._solve(scene, sources, targets, want_paths=True)
        assert waypoints is not None  # _solve returns waypoints when asked for paths
        return Paths(cost, waypoints)

    def observe(self, scene: SceneBatch | None, paths: Paths, fractions: Tensor) -> Observation:
        points, arc = points_at_arc_length(paths.waypoints, fractions.to(paths.waypoints.dtype))
        return Observation(points, arc, tangent_at_arc_length(paths.waypoints, fractions.to(paths.waypoints.dtype)))

    def trajectory_cost(self, scene: SceneBatch | None, waypoints: Tensor) -> Tensor:
        """Length of each trajectory, ``(B, P)`` metres (obstacles do not change it)."""
        return safe_norm(waypoints[..., 1:, :] - waypoints[..., :-1, :]).sum(-1)

    def _solve(
        self, scene: SceneBatch, sources: Tensor, targets: Tensor, want_paths: bool
    ) -> tuple[Tensor, Tensor | None]:
        g = self._graph(scene, reuse=not want_paths)
        b, n = g.nodes.shape[:2]
        inf = torch.tensor(float("inf"), dtype=g.nodes.dtype)
        free_s = g.blockers.free(sources)  # (B, P): outside every (shrunk) obstacle
        free_t = g.blockers.free(targets)
        direct_ok = g.blockers.visible(sources, targets) & free_s[:, :, None] & free_t[:, None, :]
        direct = torch.where(direct_ok, distances(sources, targets), inf)
        if n == 0:
            cost = direct
            head = tail = None
        else:
            s_ok = g.blockers.visible(sources, g.nodes) & g.valid[:, None, :] & free_s[:, :, None]
            t_ok = g.blockers.visible(g.nodes, targets) & g.valid[:, :, None] & free_t[:, None, :]
            d_sv = torch.where(s_ok, distances(sources, g.nodes), inf)  # (B, P, N)
            d_ut = torch.where(t_ok, distances(g.nodes, targets), inf)  # (B, N, T)
            # Cost from each node v to each target through its last node u.
            h, tail = _min_plus(g.dist, d_ut)  # (B, N(v), T), through node u = tail
            via, head = _min_plus(d_sv, h)  # (B, P, T), entering the graph at node v = head
            cost = torch.minimum(direct, via)
            use_direct = direct <= via
            # An infinite cost may still pick a finite source leg (finite + inf);
            # cut it off so unreachable targets get a zero gradient.
            cost = torch.where(cost.isfinite(), cost, inf)
        if not want_paths:
            return cost, None
        p, t = sources.shape[1], targets.shape[1]
        src = sources[:, :, None, None, :].expand(b, p, t, 1, 2)
        dst = targets[:, None, :, None, :].expand(b, p, t, 1, 2)
        if n == 0:
            waypoints = torch.cat([src, dst], 3)
        else:
            assert tail is not None and head is not None  # set above whenever there are nodes
            last = _gather_columns(tail, head)  # the last graph node of each chosen path
            chain = self._node_chain(g.next_hop, head, last)  # (B, P, T, N) node ids or -1
            chain = torch.where((use_direct | ~cost.isfinite())[..., None], -1, chain)
            pts = _gather_points(g.nodes, chain.clamp(min=0).reshape(b, p * t * n)).reshape(b, p, t, n, 2)
            pts = torch.where((chain >= 0)[..., None], pts, dst)
            waypoints = torch.cat([src, pts, dst], 3)
        waypoints = torch.where(cost.isfinite()[..., None, None], waypoints, src.expand_as(waypoints))
        return cost, waypoints

    @staticmethod
    def _node_chain(hop: Tensor, first: Tensor, last: Tensor) -> Tensor:
        """Node ids along the graph path ``first → last``, padded with ``-1``.

        Args:
            hop: ``(B, N, N)`` next-hop table.
            first, last: ``(B, P, T)`` end nodes.

        Returns:
            ``(B, P, T, N)``.
        """
        b, n = hop.shape[:2]
        shape = first.shape
        flat_hop = hop.reshape(b, n * n)
        cur = first.reshape(b, -1)
        end = last.reshape(b, -1)
        out = [cur]
        done = cur == end
        for _ in range(n - 1):
            nxt = torch.gather(flat_hop, 1, cur.clamp(min=0) * n + end)
            nxt = torch.where(done, torch.full_like(nxt, -1), nxt)
            out.append(nxt)
            done = done | (nxt == end) | (nxt < 0)
            cur = torch.where(nxt < 0, cur, nxt)
        return torch.stack(out, -1).reshape(*shape, n)


def _min_plus(a: Tensor, b: Tensor) -> tuple[Tensor, Tensor]:
    """The min-plus product ``min_k a[:, i, k] + b[:, k, j]`` and its first minimising ``k``.

    Args:
        a: ``(B, I, K)``.
        b: ``(B, K, J)``.

    Returns:
        ``(values, index)``, each ``(B, I, J)``: the values are the sums at
        ``index`` (differentiable in ``a`` and ``b``); the search for it, in
        a compiled loop, is not. Where every sum is infinite the index is 0.
    """
    index = torch.from_numpy(_argmin_plus(np.ascontiguousarray(a.detach().numpy()),
                                          np.ascontiguousarray(b.detach().numpy())))
    return torch.gather(a, 2, index) + _gather_columns(b, index), index  # a[:, i, index] + b[:, index, j]


@numba.njit(cache=True, parallel=True)
def _argmin_plus(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover (compiled)
    """The loop behind :func:`_min_plus`."""
    n_batch, n_i, n_k = a.shape
    n_j = b.shape[2]
    out = np.zeros((n_batch, n_i, n_j), dtype=np.int64)
    for r in numba.prange(n_batch):
        for i in range(n_i):
            for j in range(n_j):
                best = np.inf
                for k in range(n_k):
                    v = a[r, i, k] + b[r, k, j]
                    if v < best:
                        best, out[r, i, j] = v, k
    return out


def _gather_columns(table: Tensor, index: Tensor) -> Tensor:
    """``table[b, index[b, i, j], j]`` for ``table`` ``(B, K, J)`` and ``index`` ``(B, I, J)``; ``(B, I, J)``."""
    b, i, j = index.shape
    flat = table.reshape(b, -1)
    return torch.gather(flat, 1, (index * j + torch.arange(j)).reshape(b, i * j)).reshape(b, i, j)


def _gather_points(nodes: Tensor, index: Tensor) -> Tensor:
    """``nodes[b, index[b, ...]]`` for ``nodes`` of shape ``(B, N, 2)``."""
    b = nodes.shape[0]
    flat = index.reshape(b, -1)
    out = torch.gather(nodes, 1, flat[..., None].expand(b, flat.shape[1], 2))
    return out.reshape(*index.shape, 2)

