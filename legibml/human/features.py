"""Interpretable features of trajectories, the terms of the learned human cost.

A trajectory is ``L + 1`` waypoints ``x_0 … x_L`` (planar walking or 3-D hand
positions in the table frame, metres) at equal steps of normalised time
``τ = k / L``. Every feature is a scalar per trajectory and depends on the
scene only through its geometry (obstacle polygons, item positions), so a
cost learned in one room applies to any layout:

========================  =====================================================
``length``                ``Σ |Δx_k|`` (m)
``velocity``              ``L Σ |Δx_k|²`` = ∫|dx/dτ|² dτ (m²): uneven speed costs
``acceleration``          ``L³ Σ |Δ²x_k|²`` = ∫|d²x/dτ²|² dτ (m²): bending
``jerk``                  ``L⁵ Σ |Δ³x_k|²`` = ∫|d³x/dτ³|² dτ (m²)
``heading``               ``L³ |x_1 − 2x_0 + x_{−1}|²`` with the ghost point
                          ``x_{−1} = x_0 − h |x_L − x_0| / L``: turning away from
                          the incoming unit heading ``h`` (0 when at rest)
``obstacle``              ``Σ ℓ_k exp(−d_k / σ_o)``: nearness of waypoints to
                          obstacles and barriers (``d`` = distance to
                          the nearest edge)
``item``                  ``Σ ℓ_k exp(−|x_k − c|² / σ_i²)`` over non-goal items
``progress``              ``Σ max(0, |x_{k+1} − g| − |x_k − g|)``: moving away
                          from the goal ``g = x_L`` (m; the ramp is rounded
                          over :data:`SMOOTHING`)
``height``                ``Σ ℓ_k z_k`` (m², 3-D only): hand elevation above the
                          table
``elbow-height``          ``Σ ℓ_k (e_z,k − s_z)`` (m², 3-D only): elbow height
                          relative to the shoulder ``s``
``arm-motion``            ``L Σ_k (|Δe_k|² + a² Δθ_k²)`` (m², 3-D only): joint-space
                          effort of the shoulder (elbow travel) and the elbow
                          (flexion ``θ`` times the upper-arm length ``a``)
``elbow-extension``       ``Σ ℓ_k exp(−θ_k / θ_0)`` (m, 3-D only): reaching with a
                          nearly straight arm, close to the elbow's joint limit
========================  =====================================================

For reaching, the elbow ``e`` and the flexion ``θ`` of a human arm (the chain
of :class:`legibml.human.ArmChain`: shoulder 3 DoF, elbow 1, wrist 3) that
holds the hand at each waypoint come from closed-form inverse kinematics
with the elbow at the lowest point of its swivel circle ("elbow down"), the
posture :meth:`ArmChain.inverse` returns; being closed-form, they are
differentiable in the hand's position.

The *penetration* of waypoints into inflated obstacles, leaving the
workspace bounds, and for reaching, a hand below the table surface (by more
than :data:`TABLE_TOLERANCE`) or beyond the arm's reach (:func:`penetration`), are not features
but hard-constraint penalties (:data:`PENETRATION_WEIGHT`): a person does
not walk or reach through a barrier they can see (docs/architecture.md, idea 7), nor
through the table. Without the last two a cost that rewards a feature
(``height`` and ``elbow-height`` may have either sign) could be lowered
without end by a path under the table or out of reach.

The *spacing* penalty (:func:`spacing`, a model setting) keeps a
trajectory's waypoints at equal arc length, as recorded trajectories are
resampled before their features are taken. It vanishes on such a
trajectory, so it leaves the cost of a resampled recording as it is. Without
it the optimiser may slide waypoints along its path wherever the cost barely
notices (walking, whose ``velocity`` weight is 0, which would otherwise
space them): the features that are sums over the waypoints (``obstacle``,
``item``) then reward bunching them where the summand is small, which gives
the cost many near-equal optima that the smallest change of the problem
switches among, and rows converge slowly along the flat direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from legibml.geometry import compact_index, distance_to_segments, polygon_edges, ray_crossings, safe_norm
from legibml.scene import Polygons

#: All feature names, in the order of the cost's weight vector.
FEATURES: tuple[str, ...] = (
    "length",
    "velocity",
    "acceleration",
    "jerk",
    "heading",
    "obstacle",
    "item",
    "progress",
    "height",
    "elbow-height",
    "arm-motion",
    "elbow-extension",
)

#: Features whose weight is known to be non-negative (a cost, never a reward).
NONNEGATIVE: frozenset[str] = frozenset(FEATURES) - {"height", "elbow-height"}

#: Flexion scale ``θ_0`` of the ``elbow-extension`` feature, radians.
EXTENSION_SCALE = 0.35

#: Weight of the hard-constraint penalty, per metre of waypoint depth squared.
PENETRATION_WEIGHT = 1e4

#: Metres a hand may dip below the table plane unpenalised: the depth of the
#: Kinect recordings' noise about the fitted plane (their lowest sample is 2 cm below).
TABLE_TOLERANCE = 0.025

#: Metres over which the kinks of ``progress`` (a ramp) and of the nearest
#: obstacle edge (a minimum) are rounded, so the cost is smooth for the optimiser.
SMOOTHING = 1e-3

#: Metres over which a segment's length is rounded at zero (``√(|Δx|² + ε²) − ε``), so the
#: length-weighted features are smooth where a trajectory pauses.
SEGMENT_ROUNDING = 1e-5


@dataclass(frozen=True)
class Context:
    """The scene geometry that trajectories of ``B`` layouts see.

    Attributes:
        polygons: Obstacles and merged barriers, already inflated by
            the clearance, or ``None`` for free space.
        bounds: ``(B, 2, 2)`` workspace bounds, or ``None`` for unbounded.
        items: ``(B, M, D)`` item positions (``z = 0`` on the table for 3-D),
            or ``None``.
        obstacle_scale: ``σ_o`` of the ``obstacle`` feature, metres.
        item_scale: ``σ_i`` of the ``item`` feature, metres.
        shoulder: ``(B, 3)`` the reaching arm's shoulder in the table frame,
            or ``None`` (no arm features).
        upper_arm: Upper-arm length ``a``, metres.
        forearm: Forearm length, metres.
    """

    polygons: Polygons | None = None
    bounds: Tensor | None = None
    items: Tensor | None = None
    obstacle_scale: float = 0.1
    item_scale: float = 0.05
    shoulder: Tensor | None = None
    upper_arm: float = 0.3255
    forearm: float = 0.2555

    def detach(self) -> Context:
        """The same geometry without autograd history (for the optimiser's inner loop)."""
        polygons = None if self.polygons is None else Polygons(self.polygons.vertices.detach(), self.polygons.mask)
        bounds = None if self.bounds is None else self.bounds.detach()
        items = None if self.items is None else self.items.detach()
        shoulder = None if self.shoulder is None else self.shoulder.detach()
        return Context(polygons, bounds, items, self.obstacle_scale, self.item_scale, shoulder, self.upper_arm,
                       self.forearm)

    def select(self, layouts: Tensor) -> Context:
        """The geometry of the given layouts ``(K,)`` (indices, repeats allowed), as a batch of ``K``."""
        polygons = None if self.polygons is None else Polygons(self.polygons.vertices[layouts],
                                                               self.polygons.mask[layouts])
        bounds = None if self.bounds is None else self.bounds[layouts]
        items = None if self.items is None else self.items[layouts]
        shoulder = None if self.shoulder is None else self.shoulder[layouts]
        return Context(polygons, bounds, items, self.obstacle_scale, self.item_scale, shoulder, self.upper_arm,
                       self.forearm)


def trajectory_features(
    waypoints: Tensor, context: Context, heading: Tensor | None = None, distance: Tensor | None = None
) -> Tensor:
    """All features of trajectories.

    Args:
        waypoints: ``(B, R, L + 1, D)`` trajectories of ``B`` layouts, ``R``
            each, metres; ``L >= 3``.
        context: Scene geometry of the ``B`` layouts.
        heading: ``(B, R, D)`` incoming unit headings at ``x_0`` (zero
            vectors: at rest), or ``None``.
        distance: ``(B, R, L + 1)`` waypoint distances to the obstacles
            (the first of :func:`obstacle_distance`), if already computed.

    Returns:
        ``(B, R, len(FEATURES))``.
    """
    x = waypoints
    b, r, n, d = x.shape
    segs = n - 1
    dx = x[..., 1:, :] - x[..., :-1, :]
    seg_len = _segment_lengths(dx)
    length = seg_len.sum(-1)
    velocity = segs * (dx * dx).sum((-1, -2))
    d2 = dx[..., 1:, :] - dx[..., :-1, :]
    acceleration = segs**3 * (d2 * d2).sum((-1, -2))
    d3 = d2[..., 1:, :] - d2[..., :-1, :]
    jerk = segs**5 * (d3 * d3).sum((-1, -2))
    if heading is None:
        turn = torch.zeros_like(length)
    else:
        chord = safe_norm(x[..., -1, :] - x[..., 0, :]) / segs
        ghost = x[..., 0, :] - heading * chord.unsqueeze(-1)
        kink = x[..., 1, :] - 2 * x[..., 0, :] + ghost
        turn = segs**3 * (kink * kink).sum(-1)
    mid_len = torch.cat([seg_len[..., :1], 0.5 * (seg_len[..., 1:] + seg_len[..., :-1]), seg_len[..., -1:]], -1)
    obstacle = torch.zeros_like(length)
    if context.polygons is not None and context.polygons.mask.any():
        dist = obstacle_distance(x, context)[0] if distance is None else distance
        obstacle = (mid_len * torch.exp(-dist / context.obstacle_scale)).sum(-1)
    item = torch.zeros_like(length)
    if context.items is not None and context.items.shape[1]:
        centres = context.items[:, None, None]  # (B, 1, 1, M, D)
        sq = ((x.unsqueeze(-2) - centres) ** 2).sum(-1)  # (B, R, L + 1, M)
        ends = torch.stack([x[..., 0, :], x[..., -1, :]], -2)  # (B, R, 2, D)
        end_sq = ((ends.unsqueeze(-2) - context.items[:, None, None]) ** 2).sum(-1).min(-2).values  # (B, R, M)
        keep = end_sq > context.item_scale**2  # not the goal or the start
        near = torch.exp(-sq / context.item_scale**2) * keep.unsqueeze(-2)
        item = (mid_len.unsqueeze(-1) * near).sum((-1, -2))
    to_goal = safe_norm(x - x[..., -1:, :])
    away = to_goal[..., 1:] - to_goal[..., :-1]
    progress = (0.5 * (away + torch.sqrt(away * away + SMOOTHING**2))).sum(-1)
    height = (mid_len * x[..., 2]).sum(-1) if d == 3 else torch.zeros_like(length)
    elbow_height = arm_motion = extension = torch.zeros_like(length)
    if d == 3 and context.shoulder is not None:
        shoulder = context.shoulder[:, None, None, :]
        elbow, flexion = elbow_posture(x, shoulder, context.upper_arm, context.forearm)
        elbow_height = (mid_len * (elbow[..., 2] - shoulder[..., 2])).sum(-1)
        de = elbow[..., 1:, :] - elbow[..., :-1, :]
        dtheta = flexion[..., 1:] - flexion[..., :-1]
        arm_motion = segs * ((de * de).sum(-1) + (context.upper_arm * dtheta) ** 2).sum(-1)
        extension = (mid_len * torch.exp(-flexion / EXTENSION_SCALE)).sum(-1)
    return torch.stack([length, velocity, acceleration, jerk, turn, obstacle, item, progress, height,
                        elbow_height, arm_motion, extension], -1)


def elbow_posture(hand: Tensor, shoulder: Tensor, upper_arm: float, forearm: float) -> tuple[Tensor, Tensor]:
    """Elbow position and flexion of an arm holding the hand at given points, elbow down.

    Closed-form inverse kinematics of the shoulder–elbow–wrist triangle: the
    elbow lies on the circle of points at ``upper_arm`` from the shoulder and
    ``forearm`` from the hand, at its lowest point. Out-of-reach points are
    pulled in to 0.999 of the reach.

    Args:
        hand: ``(..., 3)`` hand (wrist) positions, metres.
        shoulder: ``(..., 3)`` shoulder positions (broadcast), metres.
        upper_arm: Upper-arm length, metres.
        forearm: Forearm length, metres.

    Returns:
        ``(elbow (..., 3), flexion (...))``; flexion 0 is a straight arm, radians.
    """
    a, b = upper_arm, forearm
    v = hand - shoulder
    dist = safe_norm(v)
    lo, hi = abs(a - b) * 1.001 + 1e-6, (a + b) * 0.999
    d = lo + torch.nn.functional.softplus(dist - lo, beta=200.0)
    d = hi - torch.nn.functional.softplus(hi - d, beta=200.0)
    n = v / dist.clamp(min=1e-9).unsqueeze(-1)
    along = (d * d + a * a - b * b) / (2 * d)
    radius = torch.sqrt((a * a - along * along).clamp(min=1e-12))
    down = torch.zeros_like(n)
    down[..., 2] = -1.0
    u = down - (down * n).sum(-1, keepdim=True) * n
    u = u / safe_norm(u).clamp(min=1e-9).unsqueeze(-1)
    elbow = shoulder + along.unsqueeze(-1) * n + radius.unsqueeze(-1) * u
    cos_inner = ((a * a + b * b - d * d) / (2 * a * b)).clamp(-1 + 1e-9, 1 - 1e-9)
    return elbow, torch.pi - torch.acos(cos_inner)


def penetration(waypoints: Tensor, context: Context, nearness: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """Hard-constraint penalty: depth of waypoints inside obstacles or outside the bounds.

    Args:
        waypoints: ``(B, R, L + 1, D)``.
        context: Scene geometry.
        nearness: ``(distance, inside)`` from :func:`obstacle_distance`, if
            already computed.

    Returns:
        ``(B, R)``: ``PENETRATION_WEIGHT × Σ_k depth_k²`` (zero when every
        waypoint is in free space); for 3-D waypoints the depth also counts
        below ``z = −TABLE_TOLERANCE`` and, with a shoulder in the context,
        beyond the arm's reach: farther from the shoulder than the arm's
        length ``upper_arm + forearm`` or, for an end beyond it (reached by
        leaning), than the farther end.
    """
    xy = waypoints[..., :2]
    total = torch.zeros(waypoints.shape[:2], dtype=waypoints.dtype)
    if waypoints.shape[-1] == 3:
        below = torch.relu(-TABLE_TOLERANCE - waypoints[..., 2])
        total = total + (below * below).sum(-1)
        if context.shoulder is not None:
            reach = safe_norm(waypoints - context.shoulder[:, None, None, :])  # (B, R, L + 1)
            # An item beyond the arm's length is reached by leaning, but never by a detour farther out.
            limit = torch.maximum(reach[..., [0, -1]].amax(-1), torch.full_like(reach[..., 0],
                                  context.upper_arm + context.forearm)).detach()
            beyond = torch.relu(reach - limit[..., None])
            total = total + (beyond * beyond).sum(-1)
    if context.bounds is not None:
        lo = context.bounds[:, None, None, 0]
        hi = context.bounds[:, None, None, 1]
        out = torch.relu(lo - xy) + torch.relu(xy - hi)
        total = total + (out * out).sum((-1, -2))
    if context.polygons is not None and context.polygons.mask.any():
        dist, inside = obstacle_distance(waypoints, context) if nearness is None else nearness
        # The soft distance lies up to SMOOTHING·log(E) below the exact one, so just inside an edge it can be
        # negative: clamped, the penalty rises from zero at the edge (continuous with its gradient).
        depth = torch.where(inside, dist.clamp(min=0.0), torch.zeros_like(dist))
        total = total + (depth * depth).sum(-1)
    return PENETRATION_WEIGHT * total


def _segment_lengths(dx: Tensor) -> Tensor:
    """``(…, L)`` lengths of the segments ``dx`` ``(…, L, D)``, rounded at zero by :data:`SEGMENT_ROUNDING`.

    Rounded: an optimum that holds the hand still for a step (a zero-length segment) sits at the kink
    of ``|Δx|``, where the optimiser stalls and the optimum stops being differentiable.
    """
    return torch.sqrt((dx * dx).sum(-1) + SEGMENT_ROUNDING**2) - SEGMENT_ROUNDING


def spacing(waypoints: Tensor, weight: float) -> Tensor:
    """Penalty on uneven waypoint spacing: ``weight × L Σ_k (ℓ_k − ℓ̄)²``.

    Args:
        waypoints: ``(B, R, L + 1, D)``, metres.
        weight: Per m².

    Returns:
        ``(B, R)``; zero where consecutive waypoints are equally far apart
        (``ℓ_k`` are the segment lengths rounded at zero, as in
        :func:`trajectory_features`, and ``ℓ̄`` their mean).
    """
    dx = waypoints[..., 1:, :] - waypoints[..., :-1, :]
    seg_len = _segment_lengths(dx)
    uneven = seg_len - seg_len.mean(-1, keepdim=True)
    return weight * dx.shape[-2] * (uneven * uneven).sum(-1)


def obstacle_distance(waypoints: Tensor, context: Context) -> tuple[Tensor, Tensor]:
    """Smoothed distance of waypoints (their ``x, y``) to the nearest obstacle edge, and whether they are inside.

    The distance is a soft minimum over edges (log-sum-exp at temperature
    :data:`SMOOTHING`), at most ``SMOOTHING · log(E)`` below the exact
    distance. The inside test is the even–odd rule on the same edges, counted
    per polygon.

    Returns:
        ``(distance, inside)``, each ``(B, R, L + 1)``.

    Raises:
        ValueError: The context has no obstacle polygons.
    """
    polygons = context.polygons
    if polygons is None:
        raise ValueError("obstacle_distance needs a context with obstacle polygons")
    xy = waypoints[..., :2]
    b, r, n, _ = xy.shape
    a, e = polygon_edges(polygons.vertices, polygons.mask)
    o, v = polygons.mask.shape[1:]
    a, e, mask = a.reshape(b, o * v, 2), e.reshape(b, o * v, 2), polygons.mask.reshape(b, o * v)
    # Padding edges (merged barriers, short polygons) out: the batch keeps only as many as its fullest layout.
    order = compact_index(mask)
    a, e, mask = (torch.gather(a, 1, order[..., None].expand(-1, -1, 2)),
                  torch.gather(e, 1, order[..., None].expand(-1, -1, 2)), torch.gather(mask, 1, order))
    points = xy.reshape(b, r * n, 2)
    dist = distance_to_segments(points, a, e, mask, softness=SMOOTHING)
    with torch.no_grad():
        hits = ray_crossings(points[:, :, None], a[:, None], e[:, None]) & mask[:, None]  # (B, N, E)
        owner = torch.nn.functional.one_hot(torch.div(order, v, rounding_mode="floor"), o).to(points.dtype)
        crossings = hits.to(points.dtype) @ owner  # (B, N, O): edges of each polygon crossed by the ray
        inside = (torch.remainder(crossings, 2) > 0.5).any(-1)
    return dist.reshape(b, r, n), inside.reshape(b, r, n)
