"""Which segments pass clear of a batch's obstacles, and which points lie outside them.

These are the shortest-path model's visibility and free-space tests.

The test is combinatorial (no gradient flows through it), and it dominates
the shortest-path objective: every layout asks it about every pair of graph
nodes, and about every source and target against them. The tests are
compiled functions (numba: :func:`segment_clear`, :func:`point_free`,
inlined into the shortest-path model's loops over the batch, and into
:meth:`Blockers.visible` and :meth:`Blockers.free`), which exit a polygon
at the first edge that separates it from the segment and skip polygons
whose bounding box the segment's misses; the equivalent tensor expression
evaluates every (segment, edge) pair in full.

* A **convex** obstacle blocks a segment that passes through its open
  interior: the segment is clipped against the half-planes left of the
  polygon's counter-clockwise edges (Cyrus–Beck). Touching a corner or
  running along an edge does not block.
* A **non-convex** obstacle blocks a segment that meets any of its edges,
  touching included (:func:`legibml.geometry.segments_intersect`).
* A point is inside a convex obstacle when it lies strictly left of every
  edge, and inside a non-convex one by the even–odd rule.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import Tensor

from legibml.compiled import njit



class Blockers:
    """A batch's obstacles as the visibility test sees them.

    Args:
        polygons: ``(B, O, V, 2)`` obstacle polygons, counter-clockwise, metres.
        mask: ``(B, O, V)`` their vertices (a prefix of each row; empty rows are absent).
    """

    def __init__(self, polygons: Tensor, mask: Tensor) -> None:
        # The compiled loops' arrays, made once for the many calls a graph's queries make.
        self.arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] = _pack(
            float64_array(polygons), np.ascontiguousarray(mask.numpy()))
        """``(convex (B, O, V, 2), counts (B, O), concave (B, O', V', 2), counts (B, O'))``, float64 and
        int64: the obstacles as compiled loops take them (:func:`segment_clear`, :func:`point_free`)."""

    def free(self, points: Tensor) -> Tensor:
        """``(B, P)``: points inside no obstacle (boundary points may fall either way).

        Args:
            points: ``(B, P, 2)``, metres.
        """
        use_torch_threads()
        return torch.from_numpy(_free(float64_array(points), *self.arrays))

    def pull_back(self, base: Tensor, bend: Tensor, bounds: Tensor, scales: tuple[float, ...]) -> Tensor:
        """``(B, N, K)``: for each bend of a polyline, the first of ``scales`` at which ``base + scale · bend``
        stays inside ``bounds`` and every segment passes clear (:meth:`visible`'s test); the last scale if none.

        Args:
            base: ``(B, N, L, D)`` polylines, metres (the first two coordinates count).
            bend: ``(B, N, K, L, D)`` bends of each.
            bounds: ``(B, 2, 2)`` the workspace's lower and upper corners.
            scales: Scales to try, in order.
        """
        use_torch_threads()
        return torch.from_numpy(_pull_back(float64_array(base), float64_array(bend), float64_array(bounds),
                                           np.asarray(scales, dtype=np.float64), *self.arrays))

    def visible(self, p: Tensor, q: Tensor) -> Tensor:
        """``(B, P, Q)``: segment ``p_i q_j`` enters no convex obstacle and meets no non-convex one's edge.

        Args:
            p: ``(B, P, 2)`` segment starts, metres.
            q: ``(B, Q, 2)`` segment ends, metres.
        """
        use_torch_threads()
        return torch.from_numpy(_visible(float64_array(p), float64_array(q), *self.arrays))


@njit()
def _pack(vertices: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                            np.ndarray]:  # pragma: no cover (compiled)
    """Each layout's present polygons, split into convex and non-convex ones, packed first (:class:`Blockers`).

    A polygon is convex when no vertex turns right by more than the
    rounding of its coordinates (``1e-12`` of their largest magnitude, at
    least 1 m, squared); one without vertices is absent.
    """
    n_b, n_o, n_v = mask.shape
    counts = np.zeros((n_b, n_o), dtype=np.int64)
    convex = np.zeros((n_b, n_o), dtype=np.bool_)
    for b in range(n_b):
        for o in range(n_o):
            n = 0
            scale = 1.0
            for k in range(n_v):
                n += mask[b, o, k]
                scale = max(scale, abs(vertices[b, o, k, 0]), abs(vertices[b, o, k, 1]))
            counts[b, o] = n
            flat = True
            for k in range(n):
                ox, oy = vertices[b, o, (k - 1) % n, 0], vertices[b, o, (k - 1) % n, 1]
                ax, ay = vertices[b, o, k, 0], vertices[b, o, k, 1]
                bx, by = vertices[b, o, (k + 1) % n, 0], vertices[b, o, (k + 1) % n, 1]
                if (ax - ox) * (by - oy) - (ay - oy) * (bx - ox) < -1e-12 * scale * scale:
                    flat = False
                    break
            convex[b, o] = flat
    arrays = []
    for kind in (True, False):
        rows, width = 0, 0
        for b in range(n_b):
            here = 0
            for o in range(n_o):
                if counts[b, o] and convex[b, o] == kind:
                    here += 1
                    width = max(width, counts[b, o])
            rows = max(rows, here)
        packed = np.zeros((n_b, rows, width, 2))
        packed_counts = np.zeros((n_b, rows), dtype=np.int64)
        for b in range(n_b):
            r = 0
            for o in range(n_o):
                if counts[b, o] and convex[b, o] == kind:
                    packed[b, r, : counts[b, o]] = vertices[b, o, : counts[b, o]]
                    packed_counts[b, r] = counts[b, o]
                    r += 1
        arrays.append((packed, packed_counts))
    return arrays[0][0], arrays[0][1], arrays[1][0], arrays[1][1]


def float64_array(x: Tensor) -> np.ndarray:
    """A float64, C-contiguous array of a tensor's values."""
    return np.ascontiguousarray(x.detach().to(torch.float64).numpy())


def use_torch_threads() -> None:
    """The compiled loops use as many threads as torch does, and torch keeps its count.

    numba's OpenMP threading layer, when it starts, sets the process's OpenMP
    thread count (which torch's is) to every core; torch's is put back.
    """
    wanted = torch.get_num_threads()
    numba.set_num_threads(max(1, min(wanted, numba.config.NUMBA_NUM_THREADS)))
    if torch.get_num_threads() != wanted:
        torch.set_num_threads(wanted)


@njit(inline="always")
def bounding_boxes(b: int, convex: np.ndarray, counts: np.ndarray) -> np.ndarray:  # pragma: no cover (compiled)
    """``(O, 4)``: x_min, y_min, x_max, y_max of layout ``b``'s convex polygons (for :func:`segment_clear`)."""
    n_c = convex.shape[1]
    box = np.empty((n_c, 4))
    for c in range(n_c):
        box[c, 0], box[c, 1], box[c, 2], box[c, 3] = np.inf, np.inf, -np.inf, -np.inf
        for k in range(counts[b, c]):
            x, y = convex[b, c, k, 0], convex[b, c, k, 1]
            box[c, 0], box[c, 1] = min(box[c, 0], x), min(box[c, 1], y)
            box[c, 2], box[c, 3] = max(box[c, 2], x), max(box[c, 3], y)
    return box


@njit(inline="always")
def point_free(b: int, px: float, py: float, convex: np.ndarray, counts: np.ndarray, concave: np.ndarray,
               concave_counts: np.ndarray) -> bool:  # pragma: no cover (compiled)
    """Whether ``(px, py)`` lies inside none of layout ``b``'s obstacles (:meth:`Blockers.free`)."""
    for c in range(convex.shape[1]):
        n = counts[b, c]
        inside = n > 0
        for k in range(n):
            ax, ay = convex[b, c, k, 0], convex[b, c, k, 1]
            nxt = k + 1 if k + 1 < n else 0
            if (ay - convex[b, c, nxt, 1]) * (px - ax) + (convex[b, c, nxt, 0] - ax) * (py - ay) <= 0.0:
                inside = False
                break
        if inside:
            return False
    for c in range(concave.shape[1]):
        n = concave_counts[b, c]
        odd = False
        for k in range(n):
            ax, ay = concave[b, c, k, 0], concave[b, c, k, 1]
            nxt = k + 1 if k + 1 < n else 0
            bx, by = concave[b, c, nxt, 0], concave[b, c, nxt, 1]
            if (ay > py) != (by > py):  # the rule of legibml.geometry.ray_crossings
                t = (py - ay) / (by - ay)
                if px < ax + t * (bx - ax):
                    odd = not odd
        if odd:
            return False
    return True


@njit(inline="always")
def segment_clear(b: int, px: float, py: float, qx: float, qy: float, convex: np.ndarray, counts: np.ndarray,
                  box: np.ndarray, concave: np.ndarray, concave_counts: np.ndarray) -> bool:  # pragma: no cover
    """Whether segment ``p q`` passes clear of layout ``b``'s obstacles (:meth:`Blockers.visible`).

    ``box`` is :func:`bounding_boxes` of the layout.
    """
    for c in range(convex.shape[1]):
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
            return False
    for c in range(concave.shape[1]):
        n = concave_counts[b, c]
        for k in range(n):
            ax, ay = concave[b, c, k, 0], concave[b, c, k, 1]
            nxt = k + 1 if k + 1 < n else 0
            bx, by = concave[b, c, nxt, 0], concave[b, c, nxt, 1]
            d1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
            d2 = (bx - ax) * (qy - ay) - (by - ay) * (qx - ax)
            d3 = (qx - px) * (ay - py) - (qy - py) * (ax - px)
            d4 = (qx - px) * (by - py) - (qy - py) * (bx - px)
            if d1 * d2 <= 0.0 and d3 * d4 <= 0.0 and (
                    not (d1 == 0.0 and d2 == 0.0)
                    or (min(px, qx) <= max(ax, bx) and min(ax, bx) <= max(px, qx)
                        and min(py, qy) <= max(ay, by) and min(ay, by) <= max(py, qy))):
                return False
    return True


@njit(parallel=True)
def _free(points: np.ndarray, convex: np.ndarray, counts: np.ndarray, concave: np.ndarray,
          concave_counts: np.ndarray) -> np.ndarray:  # pragma: no cover (compiled)
    """The loop behind :meth:`Blockers.free`: half-planes for convex obstacles, even–odd for the rest."""
    n_batch, n_p = points.shape[0], points.shape[1]
    out = np.ones((n_batch, n_p), dtype=np.bool_)
    for b in numba.prange(n_batch):
        for i in range(n_p):
            out[b, i] = point_free(b, points[b, i, 0], points[b, i, 1], convex, counts, concave, concave_counts)
    return out


@njit(parallel=True)
def _visible(p: np.ndarray, q: np.ndarray, convex: np.ndarray, counts: np.ndarray, concave: np.ndarray,
             concave_counts: np.ndarray) -> np.ndarray:  # pragma: no cover (compiled)
    """The loop behind :meth:`Blockers.visible` (arrays as there, in float64 and int64)."""
    n_batch, n_p, n_q = p.shape[0], p.shape[1], q.shape[1]
    out = np.ones((n_batch, n_p, n_q), dtype=np.bool_)
    for b in numba.prange(n_batch):
        box = bounding_boxes(b, convex, counts)
        for i in range(n_p):
            for j in range(n_q):
                out[b, i, j] = segment_clear(b, p[b, i, 0], p[b, i, 1], q[b, j, 0], q[b, j, 1], convex, counts, box,
                                             concave, concave_counts)
    return out


@njit(inline="always")
def bent_clear(b: int, base: np.ndarray, bend: np.ndarray, t: float, bounds: np.ndarray, convex: np.ndarray,
               counts: np.ndarray, box: np.ndarray, concave: np.ndarray,
               concave_counts: np.ndarray) -> bool:  # pragma: no cover (compiled)
    """Whether ``base + t · bend`` (each ``(L, D)``; the first two coordinates count) stays inside layout ``b``'s
    ``bounds`` ``(B, 2, 2)`` and every segment of it passes clear (:func:`segment_clear`)."""
    lo_x, lo_y = bounds[b, 0, 0] - 1e-9, bounds[b, 0, 1] - 1e-9
    hi_x, hi_y = bounds[b, 1, 0] + 1e-9, bounds[b, 1, 1] + 1e-9
    px, py = base[0, 0] + t * bend[0, 0], base[0, 1] + t * bend[0, 1]
    for j in range(1, base.shape[0]):
        qx, qy = base[j, 0] + t * bend[j, 0], base[j, 1] + t * bend[j, 1]
        if qx < lo_x or qx > hi_x or qy < lo_y or qy > hi_y or not segment_clear(
                b, px, py, qx, qy, convex, counts, box, concave, concave_counts):
            return False
        px, py = qx, qy
    return True


@njit(parallel=True)
def _pull_back(base: np.ndarray, bend: np.ndarray, bounds: np.ndarray, scales: np.ndarray, convex: np.ndarray,
               counts: np.ndarray, concave: np.ndarray, concave_counts: np.ndarray) -> np.ndarray:  # pragma: no cover
    """The loop behind :meth:`Blockers.pull_back`."""
    n_batch, n, n_k = bend.shape[0], bend.shape[1], bend.shape[2]
    out = np.full((n_batch, n, n_k), scales[-1])
    for b in numba.prange(n_batch):
        box = bounding_boxes(b, convex, counts)
        for i in range(n):
            for k in range(n_k):
                for t in scales:
                    if bent_clear(b, base[b, i], bend[b, i, k], t, bounds, convex, counts, box, concave,
                                  concave_counts):
                        out[b, i, k] = t
                        break
    return out
