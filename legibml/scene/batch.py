"""The tensor view of scenes: many layouts of one structure, batched and differentiable.

A :class:`SceneBatch` holds ``B`` layouts that share their structure (the
same items, the same number of static obstacles with the same vertex counts,
the same number of barriers) as tensors, so one call scores a whole
pyribs batch. Barriers that overlap merge into their convex hull
(Tung et al. 2023, end of Sec. 3.3); the merge decision is combinatorial (made in a
compiled loop, without gradient) while the hull's vertices are gathered from the
rectangles' corners in torch, so gradients reach the barriers' centres and
angles wherever the merge pattern does not change.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from torch import Tensor

from legibml.compiled import njit
from legibml.geometry import offset_polygons, rectangle_corners


@dataclass(frozen=True)
class Polygons:
    """Padded obstacle polygons of a batch, counter-clockwise.

    Attributes:
        vertices: Shape ``(B, O, V, 2)``, metres.
        mask: Shape ``(B, O, V)``; each row's valid vertices are a prefix,
            and a polygon without vertices is absent (a merged barrier).
    """

    vertices: Tensor
    mask: Tensor

    def offset(self, distance: float) -> Polygons:
        """The polygons grown (or, for negative ``distance``, shrunk) with mitre joins."""
        return Polygons(offset_polygons(self.vertices, self.mask, distance), self.mask)

    def to_numpy(self, b: int) -> list[np.ndarray]:
        """The present polygons of layout ``b`` as ``(n, 2)`` arrays."""
        out = []
        for o in range(self.vertices.shape[1]):
            n = int(self.mask[b, o].sum())
            if n:
                out.append(self.vertices[b, o, :n].detach().cpu().numpy().astype(float))
        return out


@dataclass(frozen=True)
class SceneBatch:
    """``B`` layouts of one scene structure.

    Attributes:
        bounds: ``(B, 2, 2)``: ``[[xmin, ymin], [xmax, ymax]]``, metres.
        start: ``(B, 2)``: the human's start, metres.
        items: ``(B, M, 2)``: item centres (the goal points), metres.
        obstacles: ``(B, S, V, 2)``: static obstacle vertices, counter-clockwise, padded.
        obstacle_mask: ``(S, V)``: valid static vertices (shared by the batch).
        barrier_centers: ``(B, K, 2)``: barrier centres, metres.
        barrier_sizes: ``(B, K, 2)``: barrier (length, thickness), metres.
        barrier_angles: ``(B, K)``: barrier rotations, radians.
        barrier_active: ``(B, K)`` boolean: which barriers are shown
            (``None``: all). Search switches barriers on and off with it.
    """

    bounds: Tensor
    start: Tensor
    items: Tensor
    obstacles: Tensor
    obstacle_mask: Tensor
    barrier_centers: Tensor
    barrier_sizes: Tensor
    barrier_angles: Tensor
    barrier_active: Tensor | None = None

    @property
    def size(self) -> int:
        """Number of layouts ``B``."""
        return self.start.shape[0]

    @property
    def dtype(self) -> torch.dtype:
        """Floating dtype of the batch."""
        return self.start.dtype

    @classmethod
    def free(cls, bounds: Tensor, start: Tensor, items: Tensor) -> SceneBatch:
        """Layouts without obstacles or barriers.

        Args:
            bounds: ``(B, 2, 2)`` workspace bounds, metres.
            start: ``(B, 2)`` the human's start, metres.
            items: ``(B, M, 2)`` item centres, metres.
        """
        b, dtype = start.shape[0], start.dtype
        none = torch.zeros((b, 0, 2), dtype=dtype)
        return cls(bounds=bounds, start=start, items=items, obstacles=torch.zeros((b, 0, 0, 2), dtype=dtype),
                   obstacle_mask=torch.zeros((0, 0), dtype=torch.bool), barrier_centers=none, barrier_sizes=none,
                   barrier_angles=torch.zeros((b, 0), dtype=dtype))

    def replace(self, **fields: Tensor) -> SceneBatch:
        """A copy with some tensors replaced (e.g. ``items=...`` requiring grad)."""
        return replace(self, **fields)

    def _per_layout(self, fn: Callable[[Tensor], Tensor]) -> SceneBatch:
        """A copy with ``fn`` applied to every per-layout tensor (the shared ``obstacle_mask`` kept)."""
        names = ("bounds", "start", "items", "obstacles", "barrier_centers", "barrier_sizes", "barrier_angles")
        changed: dict[str, Any] = {name: fn(getattr(self, name)) for name in names}
        changed["barrier_active"] = None if self.barrier_active is None else fn(self.barrier_active)
        return replace(self, **changed)

    def select(self, rows: Tensor) -> SceneBatch:
        """The layouts ``rows`` (indices or a boolean mask over ``B``)."""
        return self._per_layout(lambda x: x[rows])

    def repeat(self, count: int) -> SceneBatch:
        """The batch repeated ``count`` times, copy-major: layout ``i·B + b`` is layout ``b``."""
        return self._per_layout(lambda x: x.repeat(count, *([1] * (x.dim() - 1))))

    def expand(self, count: int) -> SceneBatch:
        """A one-layout batch as ``count`` identical layouts, without copying (views).

        Raises:
            ValueError: The batch holds more than one layout.
        """
        if self.size != 1:
            raise ValueError(f"expand needs a batch of one layout, got {self.size}")
        return self._per_layout(lambda x: x.expand(count, *x.shape[1:]))

    def barrier_corners(self) -> Tensor:
        """Corners of every barrier before merging, ``(B, K, 4, 2)``."""
        return rectangle_corners(self.barrier_centers, self.barrier_sizes, self.barrier_angles)

    def polygons(self, clearance: float = 0.0) -> Polygons:
        """Static obstacles and merged barriers, inflated by ``clearance``.

        Args:
            clearance: Metres by which every obstacle grows (mitre joins).

        Returns:
            Polygons with ``O = S + K`` rows: the ``S`` static obstacles, then
            one row per merge group of barriers (rows left empty
            where barriers merged).
        """
        b, s, v = self.obstacles.shape[:3]
        k = self.barrier_centers.shape[1]
        corners = self.barrier_corners().reshape(b, 4 * k, 2)
        active = None if self.barrier_active is None else self.barrier_active.detach().cpu().numpy().astype(bool)
        index, bmask = _merge_index(corners.detach().cpu().numpy(), k, active)
        vmax = max(v, 4 * k)
        verts = self.obstacles.new_zeros((b, s + k, vmax, 2))
        mask = torch.zeros((b, s + k, vmax), dtype=torch.bool)
        if s:
            verts[:, :s, :v] = self.obstacles
            mask[:, :s, :v] = self.obstacle_mask
        if k:
            idx = torch.as_tensor(index)  # (B, K, 4K)
            gathered = torch.gather(corners[:, None].expand(b, k, 4 * k, 2), 2, idx[..., None].expand(b, k, 4 * k, 2))
            verts[:, s:, : 4 * k] = gathered
            mask[:, s:, : 4 * k] = torch.as_tensor(bmask)
        return Polygons(verts, mask).offset(clearance)


def merge_barriers(corners: np.ndarray) -> list[tuple[list[int], np.ndarray]]:
    """Merge overlapping (or touching) rectangles into convex hulls, repeatedly.

    Two polygons touch unless one of their edges' normals separates them
    (the separating axis theorem); a merged group's outline is the convex
    hull of its rectangles' corners (Andrew's monotone chain), and merging
    goes on until no two hulls touch. The loop is compiled; a batch's
    :meth:`SceneBatch.polygons` runs the same one over every layout.

    Args:
        corners: Rectangle corners, shape ``(K, 4, 2)``, counter-clockwise.

    Returns:
        One ``(members, hull)`` pair per merged group: the indices of the
        rectangles in it, and indices into ``corners.reshape(-1, 2)`` of the
        group's convex hull, counter-clockwise. A group that is one
        rectangle keeps its four corners.
    """
    k = len(corners)
    index, mask, members = _merge_kernel(np.ascontiguousarray(corners, dtype=np.float64).reshape(1, 4 * k, 2),
                                         np.ones((1, k), dtype=np.bool_))
    return [([int(m) for m in members[0, g] if m >= 0], index[0, g][mask[0, g]])
            for g in range(k) if mask[0, g].any()]


def _merge_index(corners: np.ndarray, k: int, active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Gather indices and masks of merged barrier polygons for a batch: :func:`merge_barriers` per layout.

    Args:
        corners: ``(B, 4K, 2)`` barrier corners.
        k: Number of barriers ``K``.
        active: ``(B, K)`` which barriers exist (``None``: all).

    Returns:
        ``(index, mask)`` of shapes ``(B, K, 4K)``: row ``g`` of layout ``b``
        lists the hull vertices of merge group ``g`` (padded with 0); rows of
        inactive or merged-away barriers are empty.
    """
    on = np.ones((corners.shape[0], k), dtype=bool) if active is None else active
    index, mask, _ = _merge_kernel(np.ascontiguousarray(corners, dtype=np.float64), np.ascontiguousarray(on))
    return index, mask


@njit()
def _hull(points: np.ndarray, members: np.ndarray, out: np.ndarray) -> int:  # pragma: no cover (compiled)
    """The convex hull of ``points[members]`` (Andrew's monotone chain), counter-clockwise from the leftmost
    (then lowest) point, collinear points on its edges dropped: indices into ``points`` written to ``out``;
    returns their count."""
    n = len(members)
    order = members[np.argsort(points[members, 1], kind="mergesort")]
    order = order[np.argsort(points[order, 0], kind="mergesort")]  # by x, ties by y
    chain = np.empty(2 * n, dtype=np.int64)
    size = 0
    for sweep in range(2):
        start = size
        for r in range(n):
            p = order[r] if sweep == 0 else order[n - 1 - r]
            while size - start >= 2:
                o, a = chain[size - 2], chain[size - 1]
                turn = ((points[a, 0] - points[o, 0]) * (points[p, 1] - points[o, 1])
                        - (points[a, 1] - points[o, 1]) * (points[p, 0] - points[o, 0]))
                if turn > 0:
                    break
                size -= 1
            chain[size] = p
            size += 1
        size -= 1  # each half's last point starts the other
    out[:size] = chain[:size]
    return size


@njit()
def _separated(points: np.ndarray, a: np.ndarray, na: int, b: np.ndarray, nb: int) -> bool:  # pragma: no cover
    """Whether convex polygons ``points[a[:na]]`` and ``points[b[:nb]]`` are apart (touching is not apart)."""
    for side in range(2):
        poly, n, other, m = (a, na, b, nb) if side == 0 else (b, nb, a, na)
        for e in range(n):
            p, q = poly[e], poly[(e + 1) % n]
            nx, ny = points[q, 1] - points[p, 1], points[p, 0] - points[q, 0]
            lo_own, hi_own, lo_other, hi_other = np.inf, -np.inf, np.inf, -np.inf
            for r in range(n):
                v = nx * points[poly[r], 0] + ny * points[poly[r], 1]
                lo_own, hi_own = min(lo_own, v), max(hi_own, v)
            for r in range(m):
                v = nx * points[other[r], 0] + ny * points[other[r], 1]
                lo_other, hi_other = min(lo_other, v), max(hi_other, v)
            if hi_own < lo_other or hi_other < lo_own:
                return True
    return False


@njit()
def _merge_kernel(corners: np.ndarray, on: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
    """The merging of :func:`merge_barriers` over a batch ``(B, 4K, 2)`` of the barriers ``on`` ``(B, K)``.

    Returns ``(index, mask, members)``: :func:`_merge_index`'s two, and
    ``(B, K, K)`` each group's barriers (padded with −1).
    """
    n_batch, k = on.shape
    index = np.zeros((n_batch, k, 4 * k), dtype=np.int64)
    mask = np.zeros((n_batch, k, 4 * k), dtype=np.bool_)
    members_out = np.full((n_batch, k, k), -1, dtype=np.int64)
    hulls = np.zeros((k, 4 * k), dtype=np.int64)
    sizes = np.zeros(k, dtype=np.int64)
    groups = np.zeros((k, k), dtype=np.int64)  # members of each group
    counts = np.zeros(k, dtype=np.int64)
    for b in range(n_batch):
        points = corners[b]
        n = 0
        for g in range(k):
            if on[b, g]:
                groups[n, 0], counts[n], sizes[n] = g, 1, 4
                hulls[n, :4] = np.arange(4 * g, 4 * g + 4)
                n += 1
        merged = True
        while merged:
            merged = False
            for i in range(n):
                for j in range(i + 1, n):
                    if _separated(points, hulls[i], sizes[i], hulls[j], sizes[j]):
                        continue
                    groups[i, counts[i] : counts[i] + counts[j]] = groups[j, : counts[j]]
                    counts[i] += counts[j]
                    for r in range(j, n - 1):  # drop group j, keeping the others' order
                        groups[r], counts[r], hulls[r], sizes[r] = groups[r + 1], counts[r + 1], hulls[r + 1], sizes[r + 1]
                    n -= 1
                    members = np.empty(4 * counts[i], dtype=np.int64)
                    for r in range(counts[i]):
                        members[4 * r : 4 * r + 4] = np.arange(4 * groups[i, r], 4 * groups[i, r] + 4)
                    sizes[i] = _hull(points, members, hulls[i])
                    merged = True
                    break
                if merged:
                    break
        for g in range(n):
            index[b, g, : sizes[g]] = hulls[g, : sizes[g]]
            mask[b, g, : sizes[g]] = True
            members_out[b, g, : counts[g]] = groups[g, : counts[g]]
    return index, mask, members_out
