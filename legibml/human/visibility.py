"""Which segments pass clear of a batch's obstacles: the shortest-path model's visibility test.

The test is combinatorial (no gradient flows through it), and it dominates
the shortest-path objective: every layout asks it about every pair of graph
nodes, and about every source and target against them. It runs as one
compiled loop over the batch (numba, parallel over layouts), which exits a
polygon at the first edge that separates it from the segment and skips
polygons whose bounding box the segment's misses; the equivalent tensor
expression evaluates every (segment, edge) pair in full.

* A **convex** obstacle blocks a segment that passes through its open
  interior: the segment is clipped against the half-planes left of the
  polygon's counter-clockwise edges (Cyrus–Beck). Touching a corner or
  running along an edge does not block.
* A **non-convex** obstacle blocks a segment that meets any of its edges,
  touching included (:func:`legibml.geometry.segments_intersect`).
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import Tensor

from legibml.geometry import compact_index, convex_polygons, polygon_edges


class Blockers:
    """A batch's obstacles as the visibility test sees them.

    Args:
        polygons: ``(B, O, V, 2)`` obstacle polygons, counter-clockwise, metres.
        mask: ``(B, O, V)`` their vertices (a prefix of each row; empty rows are absent).
    """

    def __init__(self, polygons: Tensor, mask: Tensor) -> None:
        vertices = polygons.detach().to(torch.float64)
        b, o, v = mask.shape
        convex = convex_polygons(vertices, mask)  # (B, O)
        keep = mask & convex[..., None]
        rows = compact_index(keep.any(-1))  # only the rows some layout has, as many vertices as the fullest
        width = int(keep.sum(-1).max()) if keep.numel() else 0
        self.convex = torch.gather(vertices[:, :, :width], 1, rows[:, :, None, None].expand(-1, -1, width, 2))
        self.counts = torch.gather(keep.sum(-1), 1, rows)  # (B, C)
        a, e = polygon_edges(vertices, mask)
        edge_mask = (mask & ~convex[..., None]).reshape(b, o * v)
        order = compact_index(edge_mask)  # each layout's edges first
        self.edge_a, self.edge_b = (torch.gather(x.reshape(b, o * v, 2), 1, order[..., None].expand(-1, -1, 2))
                                    for x in (a, e))
        self.edge_counts = edge_mask.sum(1)  # (B,)

    def visible(self, p: Tensor, q: Tensor) -> Tensor:
        """``(B, P, Q)``: segment ``p_i q_j`` enters no convex obstacle and meets no non-convex one's edge.

        Args:
            p: ``(B, P, 2)`` segment starts, metres.
            q: ``(B, Q, 2)`` segment ends, metres.
        """
        numba.set_num_threads(max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS)))
        out = _visible(*(np.ascontiguousarray(x.detach().to(torch.float64).numpy())
                         for x in (p, q, self.convex)),
                       self.counts.numpy().astype(np.int64),
                       *(np.ascontiguousarray(x.numpy()) for x in (self.edge_a, self.edge_b)),
                       self.edge_counts.numpy().astype(np.int64))
        return torch.from_numpy(out)


@numba.njit(cache=True, parallel=True)
def _visible(p: np.ndarray, q: np.ndarray, convex: np.ndarray, counts: np.ndarray, edge_a: np.ndarray,
             edge_b: np.ndarray, edge_counts: np.ndarray) -> np.ndarray:  # pragma: no cover (compiled)
    """The loop behind :meth:`Blockers.visible` (arrays as there, in float64 and int64)."""
    n_batch, n_p, n_q = p.shape[0], p.shape[1], q.shape[1]
    n_c = convex.shape[1]
    out = np.ones((n_batch, n_p, n_q), dtype=np.bool_)
    for b in numba.prange(n_batch):
        box = np.empty((n_c, 4))  # x_min, y_min, x_max, y_max of each convex polygon
        for c in range(n_c):
            box[c, 0], box[c, 1], box[c, 2], box[c, 3] = np.inf, np.inf, -np.inf, -np.inf
            for k in range(counts[b, c]):
                x, y = convex[b, c, k, 0], convex[b, c, k, 1]
                box[c, 0], box[c, 1] = min(box[c, 0], x), min(box[c, 1], y)
                box[c, 2], box[c, 3] = max(box[c, 2], x), max(box[c, 3], y)
        for i in range(n_p):
            px, py = p[b, i, 0], p[b, i, 1]
            for j in range(n_q):
                qx, qy = q[b, j, 0], q[b, j, 1]
                clear = True
                for c in range(n_c):
                    n = counts[b, c]
                    if (n == 0 or max(px, qx) <= box[c, 0] or min(px, qx) >= box[c, 2]
                            or max(py, qy) <= box[c, 1] or min(py, qy) >= box[c, 3]):
                        continue
                    enter, leave = 0.0, 1.0
                    for k in range(n):
                        ax, ay = convex[b, c, k, 0], convex[b, c, k, 1]
                        nxt = k + 1 if k + 1 < n else 0
                        nx, ny = ay - convex[b, c, nxt, 1], convex[b, c, nxt, 0] - ax  # inward normal
                        fp = nx * (px - ax) + ny * (py - ay)  # > 0 inside the edge's half-plane
                        fq = nx * (qx - ax) + ny * (qy - ay)
                        if fp <= 0.0 and fq <= 0.0:  # this edge separates segment and polygon
                            enter = leave
                            break
                        if fq > fp:
                            enter = max(enter, fp / (fp - fq))
                        elif fq < fp:
                            leave = min(leave, fp / (fp - fq))
                        if enter >= leave:
                            break
                    if enter < leave:
                        clear = False
                        break
                for e in range(edge_counts[b] if clear else 0):
                    ax, ay, bx, by = edge_a[b, e, 0], edge_a[b, e, 1], edge_b[b, e, 0], edge_b[b, e, 1]
                    d1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
                    d2 = (bx - ax) * (qy - ay) - (by - ay) * (qx - ax)
                    d3 = (qx - px) * (ay - py) - (qy - py) * (ax - px)
                    d4 = (qx - px) * (by - py) - (qy - py) * (bx - px)
                    if d1 * d2 <= 0.0 and d3 * d4 <= 0.0:
                        if not (d1 == 0.0 and d2 == 0.0):
                            clear = False
                            break
                        if (min(px, qx) <= max(ax, bx) and min(ax, bx) <= max(px, qx)
                                and min(py, qy) <= max(ay, by) and min(ay, by) <= max(py, qy)):
                            clear = False
                            break
                out[b, i, j] = clear
    return out
