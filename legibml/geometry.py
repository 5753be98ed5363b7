"""Batched, differentiable planar geometry in torch.

Functions that the objective calls without gradient (offsets, points at
fractions of arc length) compute their values in compiled loops (numba);
their tensor expressions run only when autograd records.

Polygons are held padded: ``vertices`` of shape ``(..., V, 2)`` with a
boolean ``mask`` of shape ``(..., V)`` whose ``True`` entries form a prefix
(the first ``n`` vertices are the polygon, counter-clockwise, without the
closing repeat). All lengths are in metres.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from legibml.compiled import njit


def rotation(angle: Tensor) -> Tensor:
    """Rotation matrices.

    Args:
        angle: Angles in radians, shape ``(...)``.

    Returns:
        Matrices of shape ``(..., 2, 2)``.
    """
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def rectangle_corners(center: Tensor, size: Tensor, angle: Tensor) -> Tensor:
    """Corners of rotated rectangles, counter-clockwise.

    Args:
        center: Centres, shape ``(..., 2)``, metres.
        size: Side lengths ``(width, height)``, shape ``(..., 2)``, metres.
        angle: Rotation about the centre, shape ``(...)``, radians.

    Returns:
        Corners, shape ``(..., 4, 2)``, starting at the local ``(-w/2, -h/2)``.
    """
    signs = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=center.dtype)
    local = 0.5 * size.unsqueeze(-2) * signs  # (..., 4, 2)
    return center.unsqueeze(-2) + local @ rotation(angle).transpose(-1, -2)


def neighbours(mask: Tensor) -> tuple[Tensor, Tensor]:
    """Indices of the previous and next vertex of each vertex of padded polygons.

    Args:
        mask: Valid vertices, shape ``(..., V)``, a prefix of each row.

    Returns:
        ``(prev, next)``, integer tensors of shape ``(..., V)``; padded
        vertices point to themselves.
    """
    v = mask.shape[-1]
    count = mask.sum(-1, keepdim=True).clamp(min=1)
    idx = torch.arange(v).expand(mask.shape)
    nxt = torch.where(mask, (idx + 1) % count, idx)
    prv = torch.where(mask, (idx - 1) % count, idx)
    return prv, nxt


def gather_vertices(vertices: Tensor, index: Tensor) -> Tensor:
    """``vertices[..., index[...], :]`` for padded polygons of shape ``(..., V, 2)``."""
    return torch.gather(vertices, -2, index.unsqueeze(-1).expand(*index.shape, 2))


def offset_polygons(vertices: Tensor, mask: Tensor, distance: float) -> Tensor:
    """Offset counter-clockwise polygons outward by ``distance`` with mitre joins.

    Each edge moves ``distance`` along its outward normal and each vertex to
    the meeting point of its two moved edges. A negative distance shrinks the
    polygon. Mitre joins keep the vertex count (and so the batch shape); at a
    vertex of interior angle θ the corner moves ``distance / sin(θ/2)``, so a
    very acute corner of a static obstacle is over-inflated (conservative).

    Args:
        vertices: Shape ``(..., V, 2)``, metres.
        mask: Shape ``(..., V)``.
        distance: Offset in metres.

    Returns:
        Offset vertices, shape ``(..., V, 2)``; padded entries unchanged.
        Without a gradient to record, a compiled loop computes them.
    """
    if distance == 0.0 or vertices.numel() == 0:
        return vertices
    if not (torch.is_grad_enabled() and vertices.requires_grad):
        flat = np.ascontiguousarray(vertices.detach().to(torch.float64).reshape(-1, *vertices.shape[-2:]).numpy())
        out = _offset_loop(flat, np.ascontiguousarray(mask.reshape(-1, mask.shape[-1]).numpy()), float(distance))
        return torch.from_numpy(out).reshape(vertices.shape).to(vertices.dtype)
    prv, nxt = neighbours(mask)
    p = gather_vertices(vertices, prv)
    n = gather_vertices(vertices, nxt)
    n_in = _unit_normal(vertices - p)
    n_out = _unit_normal(n - vertices)
    denom = (1.0 + (n_in * n_out).sum(-1, keepdim=True)).clamp(min=1e-6)
    shifted = vertices + distance * (n_in + n_out) / denom
    return torch.where(mask.unsqueeze(-1), shifted, vertices)


@njit()
def _offset_loop(vertices: np.ndarray, mask: np.ndarray, distance: float) -> np.ndarray:  # pragma: no cover
    """:func:`offset_polygons` without gradient, for polygons ``(R, V, 2)`` and masks ``(R, V)`` (compiled)."""
    out = vertices.copy()
    for r in range(vertices.shape[0]):
        count = 0
        for k in range(vertices.shape[1]):
            count += mask[r, k]
        for k in range(count):
            prv, nxt = (k - 1) % count, (k + 1) % count
            ex, ey = vertices[r, k, 0] - vertices[r, prv, 0], vertices[r, k, 1] - vertices[r, prv, 1]
            norm = max(math.sqrt(ey * ey + ex * ex), 1e-12)
            ix, iy = ey / norm, -ex / norm  # outward normal of the incoming edge
            ex, ey = vertices[r, nxt, 0] - vertices[r, k, 0], vertices[r, nxt, 1] - vertices[r, k, 1]
            norm = max(math.sqrt(ey * ey + ex * ex), 1e-12)
            ox, oy = ey / norm, -ex / norm  # and of the outgoing one
            denom = max(1.0 + (ix * ox + iy * oy), 1e-6)
            out[r, k, 0] = vertices[r, k, 0] + distance * (ix + ox) / denom
            out[r, k, 1] = vertices[r, k, 1] + distance * (iy + oy) / denom
    return out


def _unit_normal(edge: Tensor) -> Tensor:
    """Outward unit normal of counter-clockwise polygon edges, shape ``(..., 2)``."""
    normal = torch.stack([edge[..., 1], -edge[..., 0]], -1)
    return normal / normal.norm(dim=-1, keepdim=True).clamp(min=1e-12)


def polygon_edges(vertices: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Edge end points of padded polygons.

    Returns:
        ``(a, b)`` of shape ``(..., V, 2)`` each: edge ``i`` runs from vertex
        ``i`` to the next vertex. Padded entries are zero-length edges.
    """
    _, nxt = neighbours(mask)
    return vertices, gather_vertices(vertices, nxt)


def compact_index(mask: Tensor) -> Tensor:
    """Indices that gather each row's ``True`` entries first, as many columns as the fullest row has.

    Args:
        mask: ``(B, N)`` which entries exist (padding is ``False``).

    Returns:
        ``(B, K)`` indices into ``N``, ``K = max_b Σ mask[b]``: row ``b``'s
        existing entries in their order, then padding entries. Gathering
        with them drops the columns that are padding in every row.
    """
    keep = int(mask.sum(1).max()) if mask.numel() else 0
    return torch.argsort((~mask).to(torch.int8), dim=1, stable=True)[:, :keep]


def cross(o: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """z of ``(a - o) × (b - o)``, broadcast over leading dimensions."""
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def segments_intersect(p: Tensor, q: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Whether closed segments ``pq`` and ``ab`` meet (touching counts).

    All arguments broadcast; each has a trailing dimension of 2. Collinear
    segments are reported as meeting only when they overlap.

    Returns:
        Boolean tensor of the broadcast shape without the trailing 2.
    """
    d1 = cross(a, b, p)
    d2 = cross(a, b, q)
    d3 = cross(p, q, a)
    d4 = cross(p, q, b)
    straddle = (d1 * d2 <= 0) & (d3 * d4 <= 0)
    collinear = (d1 == 0) & (d2 == 0)
    lo_pq, hi_pq = torch.minimum(p, q), torch.maximum(p, q)
    lo_ab, hi_ab = torch.minimum(a, b), torch.maximum(a, b)
    overlap = ((lo_pq <= hi_ab) & (lo_ab <= hi_pq)).all(-1)
    return straddle & (~collinear | overlap)


def points_in_polygons(points: Tensor, vertices: Tensor, mask: Tensor) -> Tensor:
    """Even–odd point-in-polygon test for padded polygons.

    Args:
        points: Shape ``(B, P, 2)``.
        vertices: Shape ``(B, O, V, 2)``.
        mask: Shape ``(B, O, V)``; polygons without vertices contain nothing.

    Returns:
        Boolean ``(B, P, O)``: point ``p`` lies inside polygon ``o``
        (boundary points may fall either way).
    """
    a, b = polygon_edges(vertices, mask)  # (B, O, V, 2)
    hits = ray_crossings(points[:, :, None, None, :], a[:, None], b[:, None]) & mask[:, None]  # (B, P, O, V)
    return (hits.sum(-1) % 2) == 1


def ray_crossings(points: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Whether the ray from each point towards ``+x`` crosses edge ``ab``: the even–odd rule's count.

    Args:
        points: Shape ``(..., 2)``.
        a: Edge starts, ``(..., 2)``, broadcastable against ``points``.
        b: Edge ends, ``(..., 2)``, likewise.

    Returns:
        Boolean, the broadcast shape without the last axis. An edge counts
        when it spans the point's ``y`` (half-open: its upper end excluded)
        and crosses that line to the point's right.
    """
    ay, by, py = a[..., 1], b[..., 1], points[..., 1]
    spans = (ay > py) != (by > py)
    t = (py - ay) / torch.where(by == ay, torch.ones_like(by), by - ay)
    return spans & (points[..., 0] < a[..., 0] + t * (b[..., 0] - a[..., 0]))


def points_at_arc_length(waypoints: Tensor, fractions: Tensor) -> tuple[Tensor, Tensor]:
    """Points at given fractions of the arc length of polylines.

    Args:
        waypoints: Polylines, shape ``(..., L, D)``; repeated trailing points
            (zero-length segments) are allowed as padding.
        fractions: Fractions in ``[0, 1]``, shape ``(F,)``.

    Returns:
        ``(points, arc)``: points of shape ``(..., F, D)`` and the arc length
        from the first waypoint to each, shape ``(..., F)``, metres. A
        compiled loop computes the values; with a gradient to record, the
        tensor expressions below give it.
    """
    fast_points, fast_arc = _arc_length_loop(
        np.ascontiguousarray(waypoints.detach().to(torch.float64).reshape(-1, *waypoints.shape[-2:]).numpy()),
        np.ascontiguousarray(fractions.detach().to(torch.float64).numpy()))
    shape = (*waypoints.shape[:-2], fractions.shape[0])
    fast_points = torch.from_numpy(fast_points).reshape(*shape, waypoints.shape[-1]).to(waypoints.dtype)
    fast_arc = torch.from_numpy(fast_arc).reshape(shape).to(waypoints.dtype)
    if not (torch.is_grad_enabled() and (waypoints.requires_grad or fractions.requires_grad)):
        return fast_points, fast_arc
    # With a gradient: the tensor expressions below give it; the values stay the loop's.
    seg = waypoints[..., 1:, :] - waypoints[..., :-1, :]
    seg_len = safe_norm(seg)  # (..., L-1)
    cum = torch.cumsum(seg_len, -1)
    total = cum[..., -1:]
    target = fractions * total  # (..., F)
    before = torch.cat([torch.zeros_like(cum[..., :1]), cum[..., :-1]], -1)  # (..., L-1)
    # Segment holding each target: the last segment whose start lies at or before it.
    index = (before.unsqueeze(-2) <= target.unsqueeze(-1)).sum(-1) - 1
    index = index.clamp(0, seg_len.shape[-1] - 1)
    # Skip zero-length padding segments at the end: step back to a real one.
    length_at = torch.gather(seg_len, -1, index)
    nonzero = seg_len > 0
    last_real = torch.where(nonzero.any(-1), (nonzero * torch.arange(seg_len.shape[-1])).argmax(-1), 0)
    index = torch.where(length_at > 0, index, torch.minimum(index, last_real.unsqueeze(-1)))
    length_at = torch.gather(seg_len, -1, index)
    start_len = torch.gather(before, -1, index)
    local = ((target - start_len) / length_at.clamp(min=1e-12)).clamp(0.0, 1.0)
    idx = index.unsqueeze(-1).expand(*index.shape, waypoints.shape[-1])
    origin = torch.gather(waypoints[..., :-1, :], -2, idx)
    step = torch.gather(seg, -2, idx)
    points = origin + local.unsqueeze(-1) * step
    return fast_points + (points - points.detach()), fast_arc + (target - target.detach())


@njit()
def _arc_length_loop(waypoints: np.ndarray, fractions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """:func:`points_at_arc_length` for polylines ``(R, L, D)`` (compiled): points ``(R, F, D)``, arcs ``(R, F)``."""
    n_r, n_l, n_d = waypoints.shape
    n_f = fractions.shape[0]
    points = np.empty((n_r, n_f, n_d))
    arcs = np.zeros((n_r, n_f))
    if n_l == 1:  # a lone waypoint: every fraction is at it
        for f in range(n_f):
            points[:, f] = waypoints[:, 0]
    seg_len = np.empty(max(n_l - 1, 0))
    before = np.empty(max(n_l - 1, 0))
    for r in range(n_r if n_l > 1 else 0):
        total = 0.0
        last_real = 0
        for k in range(n_l - 1):
            sq = 0.0
            for d in range(n_d):
                step = waypoints[r, k + 1, d] - waypoints[r, k, d]
                sq += step * step
            seg_len[k] = math.sqrt(sq)
            before[k] = total
            total += seg_len[k]
            if seg_len[k] > 0:
                last_real = k
        for f in range(n_f):
            target = fractions[f] * total
            arcs[r, f] = target
            index = -1
            for k in range(n_l - 1):
                if before[k] <= target:
                    index += 1
            index = min(max(index, 0), n_l - 2)
            if seg_len[index] <= 0:  # a zero-length padding segment: step back to the last real one
                index = min(index, last_real)
            local = min(max((target - before[index]) / max(seg_len[index], 1e-12), 0.0), 1.0)
            for d in range(n_d):
                points[r, f, d] = waypoints[r, index, d] + local * (waypoints[r, index + 1, d] - waypoints[r, index, d])
    return points, arcs


def tangent_at_arc_length(waypoints: Tensor, fractions: Tensor) -> Tensor:
    """Unit tangents of polylines at fractions of their arc length.

    Args:
        waypoints: ``(..., L, D)`` (trailing repeats allowed).
        fractions: ``(F,)`` in ``[0, 1]``.

    Returns:
        ``(..., F, D)`` unit vectors along the segment holding each point
        (zero for a polyline of zero length).
    """
    eps = 1e-6
    ahead, _ = points_at_arc_length(waypoints, (fractions + eps).clamp(max=1.0))
    behind, _ = points_at_arc_length(waypoints, (fractions - eps).clamp(min=0.0))
    step = ahead - behind
    norm = safe_norm(step).unsqueeze(-1)
    return torch.where(norm > 0, step / norm.clamp(min=1e-300), torch.zeros_like(step))


def safe_norm(v: Tensor) -> Tensor:
    """Euclidean norm over the last axis, with zero (not NaN) gradient at the origin."""
    sq = (v * v).sum(-1)
    if not (v.requires_grad and torch.is_grad_enabled()):
        return torch.sqrt(sq)  # the same values, without the guards the gradient needs
    positive = sq > 0
    return torch.where(positive, torch.sqrt(torch.where(positive, sq, torch.ones_like(sq))), torch.zeros_like(sq))


def distances(a: Tensor, b: Tensor) -> Tensor:
    """Pairwise Euclidean distances with a NaN-free gradient.

    Args:
        a: Shape ``(..., N, D)``.
        b: Shape ``(..., M, D)``.

    Returns:
        Shape ``(..., N, M)``.
    """
    return safe_norm(a.unsqueeze(-2) - b.unsqueeze(-3))



def segment_distances(p: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Distance from points ``p`` to segments ``ab``, all broadcast, trailing dimension 2; NaN-free gradients.

    Returns:
        The broadcast shape without the trailing 2, metres.
    """
    # Component arithmetic: reductions over a trailing axis of 2 are slow.
    ax, ay = a[..., 0], a[..., 1]
    abx, aby = b[..., 0] - ax, b[..., 1] - ay
    apx, apy = p[..., 0] - ax, p[..., 1] - ay
    denom = (abx * abx + aby * aby).clamp(min=1e-18)
    t = ((apx * abx + apy * aby) / denom).clamp(0.0, 1.0)
    dx, dy = apx - t * abx, apy - t * aby
    sq = dx * dx + dy * dy
    positive = sq > 0
    return torch.where(positive, torch.sqrt(torch.where(positive, sq, torch.ones_like(sq))), torch.zeros_like(sq))


def distance_to_segments(points: Tensor, a: Tensor, b: Tensor, mask: Tensor, softness: float = 0.0) -> Tensor:
    """Distance from each point to the nearest of a set of segments.

    Args:
        points: ``(B, N, 2)``.
        a: ``(B, E, 2)`` segment starts.
        b: ``(B, E, 2)`` segment ends.
        mask: ``(B, E)`` which segments exist.
        softness: 0 for the exact minimum over segments; a positive
            temperature (metres) for a smooth log-sum-exp minimum.

    Returns:
        ``(B, N)`` distances in metres (``inf`` where no segment exists).
    """
    d = segment_distances(points[:, :, None, :], a[:, None], b[:, None])  # (B, N, E)
    d = torch.where(mask[:, None], d, torch.full_like(d, float("inf")))
    if softness > 0:
        return -softness * torch.logsumexp(-d / softness, -1)
    return d.min(-1).values


def resample_polyline(waypoints: Tensor, count: int) -> Tensor:
    """Resample polylines to ``count`` points equally spaced in arc length.

    Args:
        waypoints: ``(..., L, D)``.
        count: Number of output points (``>= 2``), the ends included.

    Returns:
        ``(..., count, D)``.
    """
    fractions = torch.linspace(0.0, 1.0, count, dtype=waypoints.dtype)
    return points_at_arc_length(waypoints, fractions)[0]
