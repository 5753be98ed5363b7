"""The learned human motion model: a cost fitted by inverse optimal control, and its optimiser.

The cost of a trajectory of ``L + 1`` waypoints is a weighted sum of the
interpretable features of :mod:`legibml.human.features` (each divided by a
fixed scale taken from the training data, so the weights are comparable),
plus the hard-constraint penalty for entering obstacles or leaving the
workspace:

    C(ξ) = Σ_i (w_i / s_i) f_i(ξ; scene) + penalty(ξ; scene)

The trajectory generator G_H minimises ``C`` over the interior waypoints, in
one batched tensor computation for many (layout, source, target) triples,
starting from the shortest path (so obstacles are respected from the first
step). The cost-to-go is ``C(ξ*)`` recomputed at the optimum with the
optimiser detached: by the envelope theorem its gradient with respect to the
scene's positions, the source and the target is the partial derivative
``∂C/∂θ`` at ``ξ*`` (docs/architecture.md, idea 3).

Checkpoints are plain tensors plus JSON metadata (:meth:`LearnedModel.save`),
loaded with ``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pydantic
import torch
from pydantic import Field
from torch import Tensor

from legibml.checkpoint import load_failure, save_tensors
from legibml.errors import ConfigError, validation_error
from legibml.geometry import points_at_arc_length, resample_polyline, tangent_at_arc_length
from legibml.human.arm import DEFAULT_SHOULDER, FOREARM_LENGTH, UPPER_ARM_LENGTH
from legibml.human.distribution import Spread, learned_precision, precision_factor
from legibml.human.domain import ModelDomain
from legibml.human.expansion import CostExpansion, learned_expansion
from legibml.human.features import (
    FEATURES,
    NONNEGATIVE,
    TABLE_TOLERANCE,
    Context,
    obstacle_distance,
    penetration,
    spacing,
    trajectory_features,
)
from legibml.human.frame import ModelFrame
from legibml.human.model import HumanModel, Observation, PlannedTrajectories
from legibml.human.optimiser import RELATIVE_TOLERANCE, TOLERANCE, minimise_trajectories
from legibml.human.shortest_path import ShortestPathModel
from legibml.scene import SceneBatch
from legibml.validation import Finite, Integer, NonNegative, Positive, Strict


#: L-BFGS iterations of the optimiser when gradients are taken (:meth:`LearnedModel.for_gradients`):
#: enough for every row of the shipped tabletop to stop by its own tolerance.
GRADIENT_ITERATIONS = 300

#: The optimiser's stopping tolerances when gradients are taken (the gradient's max-norm, the relative
#: decrease): at the values' (:data:`~legibml.human.optimiser.TOLERANCE`, 1e-7, and 1e-10) an optimum moves
#: with the layout in steps of about 1e-5 m, which make the smooth objective jump at the points a reach is
#: observed at early (5 % of the way); at these it is smooth to central differences of 1e-5.
GRADIENT_TOLERANCES = (1e-12, 1e-16)

#: Version of the checkpoint layout written by :meth:`LearnedModel.save` (2: with frame and domain; 3: with
#: the spacing weight; 4: with the heading lead; 5: with the heading continuation; 6: with the spread).
CHECKPOINT_FORMAT = 6


class LearnedSettings(Strict):
    """The settings of a learned model's cost and generator: one list for training configs, checkpoints and the model.

    A training config's ``[model]`` table holds them (with the model's
    name), a checkpoint's JSON ``config`` holds them (with what was
    learned), and :class:`LearnedModel` takes them as keyword arguments.
    """

    waypoints: Annotated[Integer, Field(ge=3, le=64)] = Field(default=16, description="segments L of a trajectory")
    clearance: NonNegative = Field(default=0.0, description="obstacle inflation, metres (hard constraint)")
    obstacle_scale: Positive = Field(default=0.1, description="sigma of the obstacle feature, metres")
    item_scale: Positive = Field(default=0.05, description="sigma of the item feature, metres")
    iterations: Annotated[Integer, Field(ge=1, le=5000)] = Field(default=40, description="L-BFGS iterations")
    heading_window: Positive = Field(default=0.4, description="seconds of motion giving the current heading")
    heading_lead: NonNegative = Field(
        default=0.0, description="seconds ahead a recorded heading is turned on at its turn rate (0: none)")
    heading_continuation: bool = Field(
        default=False, description="solve a trajectory with a heading from its optimum without one")
    rest_speed: NonNegative = Field(default=0.2, description="m/s below which a person counts as at rest")
    spacing: NonNegative = Field(
        default=0.0, description="weight of the spacing penalty, per m² of L Σ (ℓ_k − ℓ̄)² (0: none)")
    shoulder_offset: tuple[Finite, Finite, Finite] = Field(
        default=DEFAULT_SHOULDER, description="reaching: shoulder relative to the hand rest, metres")
    spread_modes: Annotated[Integer, Field(ge=1, le=16)] = Field(
        default=2, description="sine modes of the drawn trajectories' bends (legibml.human.distribution)")
    spread_scale: NonNegative = Field(
        default=0.0, description="kappa: draws from exp(-beta C / kappa^2), calibrated on recordings (0: none)")


class CheckpointSettings(LearnedSettings):
    """The settings a checkpoint's JSON ``config`` holds (validated on load; every field required)."""

    format: Integer
    features: list[str]
    name: str = Field(min_length=1)
    dim: Literal[2, 3]
    beta: Positive
    metadata: dict[str, Any]
    frame: dict[str, Any] | None
    domain: dict[str, Any] | None


class LearnedModel(HumanModel):
    """A learned trajectory cost and its batched optimiser.

    Args:
        weights: ``(len(FEATURES),)`` feature weights (non-negative where the
            sign is known, see :data:`~legibml.human.features.NONNEGATIVE`).
        scales: ``(len(FEATURES),)`` positive feature scales.
        dim: Spatial dimension of trajectories (2 for walking, 3 for reaching).
        waypoints: Number of segments ``L`` of a trajectory.
        clearance: Metres by which obstacles are inflated (hard constraint).
        obstacle_scale: ``σ_o`` of the ``obstacle`` feature, metres.
        item_scale: ``σ_i`` of the ``item`` feature, metres.
        iterations: L-BFGS iterations of the generator.
        beta: Rationality of the goal posterior, per unit of this cost.
        heading_window: Seconds of recent motion from which a recorded
            trajectory's current heading is taken.
        heading_lead: Seconds ahead a recorded heading is extrapolated at
            its current turn rate (:func:`legibml.observation.recorded_heading`;
            0 for none).
        heading_continuation: Solve each trajectory that has a heading in two
            stages, first without the heading from the shortest path, then
            with it from that optimum (:meth:`optimise`).
        rest_speed: Below this speed (m/s) a person counts as at rest (no heading).
        spacing: Weight of the spacing penalty, per m²
            (:func:`~legibml.human.features.spacing`): keeps the optimiser's
            waypoints at equal arc length, as recorded trajectories are
            resampled; 0 for none.
        shoulder_offset: For reaching: the shoulder relative to the
            workspace start (the hand rest, on the table), metres.
        spread_modes: ``J``, the sine modes of drawn trajectories' bends.
        spread_scale: ``κ``: trajectories are drawn from ``exp(−β C / κ²)``
            (:mod:`legibml.human.distribution`); 0 draws the optimum itself.
        metadata: Free-form JSON-compatible facts (data source, training time…).
        name: Short name used in reports.
        frame: The frame the model was trained in (:class:`~legibml.human.frame.ModelFrame`),
            or ``None`` for a model made by hand (no frame checks).
        domain: The extent of its training data (:class:`~legibml.human.domain.ModelDomain`),
            or ``None`` (no domain checks).
    """

    def __init__(
        self,
        weights: Tensor,
        scales: Tensor,
        dim: int = 2,
        waypoints: int = 16,
        clearance: float = 0.0,
        obstacle_scale: float = 0.1,
        item_scale: float = 0.05,
        iterations: int = 40,
        beta: float = 1.0,
        heading_window: float = 0.4,
        heading_lead: float = 0.0,
        heading_continuation: bool = False,
        rest_speed: float = 0.2,
        spacing: float = 0.0,
        shoulder_offset: tuple[float, float, float] = DEFAULT_SHOULDER,
        spread_modes: int = 2,
        spread_scale: float = 0.0,
        metadata: dict[str, Any] | None = None,
        name: str = "learned",
        frame: ModelFrame | None = None,
        domain: ModelDomain | None = None,
    ) -> None:
        if weights.shape != (len(FEATURES),) or scales.shape != (len(FEATURES),):
            raise ValueError(f"weights and scales must have shape ({len(FEATURES)},)")
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        if waypoints < 3:
            raise ValueError(f"waypoints must be >= 3, got {waypoints}")
        self.weights = weights.detach().to(torch.float64)
        self.scales = scales.detach().to(torch.float64)
        self.dim = dim
        self.waypoints = int(waypoints)
        self.clearance = float(clearance)
        self.obstacle_scale = float(obstacle_scale)
        self.item_scale = float(item_scale)
        self.iterations = int(iterations)
        self.beta = float(beta)
        self.heading_window: float = float(heading_window)
        if not 0 <= float(heading_lead) < math.inf:
            raise ValueError(f"heading_lead must be a finite number of seconds >= 0, got {heading_lead}")
        self.heading_lead = float(heading_lead)
        self.heading_continuation = bool(heading_continuation)
        self.rest_speed = float(rest_speed)
        if not 0 <= float(spacing) < math.inf:
            raise ValueError(f"spacing must be a finite weight >= 0, got {spacing}")
        self.spacing = float(spacing)
        self.shoulder_offset = tuple(float(v) for v in shoulder_offset)
        self.spread: Spread = Spread(int(spread_modes), float(spread_scale))
        self.metadata = dict(metadata or {})
        self.name = name
        if frame is not None and frame.dim != dim:
            raise ValueError(f"a {dim}-D model cannot work in a {frame.kind} frame ({frame.dim}-D)")
        self.frame = frame
        self.domain = domain
        self.tolerances = (TOLERANCE, RELATIVE_TOLERANCE)

    def __repr__(self) -> str:
        w = ", ".join(f"{n}={float(v):.3g}" for n, v in zip(FEATURES, self.weights) if float(v) != 0)
        return f"LearnedModel({self.name!r}, dim={self.dim}, {w})"

    # -------------------------------------------------------------------- cost
    def context(self, scene: SceneBatch | None) -> Context:
        """The geometry a batch of layouts presents to the cost (free space for ``None``)."""
        if scene is None:
            return Context(obstacle_scale=self.obstacle_scale, item_scale=self.item_scale)
        items = scene.items
        shoulder = None
        if self.dim == 3:
            items = torch.cat([items, torch.zeros_like(items[..., :1])], -1)
            rest = torch.cat([scene.start, torch.zeros_like(scene.start[..., :1])], -1)
            shoulder = rest + torch.tensor(self.shoulder_offset, dtype=rest.dtype)
        return Context(scene.polygons(self.clearance), scene.bounds, items, self.obstacle_scale, self.item_scale,
                       shoulder, UPPER_ARM_LENGTH, FOREARM_LENGTH)

    def cost(self, waypoints: Tensor, context: Context, heading: Tensor | None = None) -> Tensor:
        """``(B, R)`` cost of trajectories ``(B, R, L + 1, D)`` (any ``L``), hard penalty included."""
        nearness = None
        if context.polygons is not None and context.polygons.mask.any():
            nearness = obstacle_distance(waypoints, context)
        feats = trajectory_features(waypoints, context, heading, None if nearness is None else nearness[0])
        cost = (feats * (self.weights / self.scales)).sum(-1) + penetration(waypoints, context, nearness)
        return cost + spacing(waypoints, self.spacing) if self.spacing else cost

    @property
    def coefficients(self) -> Tensor:
        """``(COEFFICIENTS,)`` the compiled cost's coefficients: the weights divided by the scales, then :attr:`spacing`."""
        return torch.cat([self.weights / self.scales, self.weights.new_tensor([self.spacing])])

    def admissible(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """Observed 3-D points under the table by more than the tolerance are lifted onto its limit.

        See :meth:`HumanModel.admissible`. The arm's reach needs no such
        step: a path's ends are exempt from it.
        """
        if self.dim != 3 or points.shape[-1] != 3:
            return super().admissible(points)
        low = points[..., 2] < -TABLE_TOLERANCE
        lifted = torch.cat([points[..., :2], points[..., 2:].clamp(min=-TABLE_TOLERANCE)], -1)
        return lifted, low

    @property
    def has_arm(self) -> bool:
        """A reaching model (3-D, on the table) has the seated person's arm; a walking model none."""
        return self.dim == 3

    def _shoulder(self, scene: SceneBatch | None) -> Tensor | None:
        shoulder = self.context(scene).shoulder
        return None if shoulder is None else shoulder[:, None, None]

    def for_gradients(self) -> LearnedModel:
        """A copy whose optimiser runs to :data:`GRADIENT_ITERATIONS` at least, to the tighter
        :data:`GRADIENT_TOLERANCES` (rows stop earlier by them)."""
        model = self.with_weights(self.weights, self.scales)
        model.iterations = max(self.iterations, GRADIENT_ITERATIONS)
        model.tolerances = GRADIENT_TOLERANCES
        return model

    def with_weights(self, weights: Tensor, scales: Tensor) -> LearnedModel:
        """A copy with other weights and scales: the same settings, frame and domain."""
        return LearnedModel(weights, scales, frame=self.frame, domain=self.domain, **self.settings())

    @property
    def spread_modes(self) -> int:
        """``J`` of :attr:`spread`."""
        return self.spread.modes

    @property
    def spread_scale(self) -> float:
        """``κ`` of :attr:`spread`."""
        return self.spread.scale

    def settings(self) -> dict[str, Any]:
        """The constructor's keyword arguments other than the tensors, frame and domain."""
        return {**{name: getattr(self, name) for name in LearnedSettings.model_fields}, "dim": self.dim,
                "beta": self.beta, "metadata": dict(self.metadata), "name": self.name}

    # --------------------------------------------------------------- generator
    def optimise(self, init: Tensor, context: Context, heading: Tensor | None = None) -> Tensor:
        """Minimise the cost over the interior waypoints.

        L-BFGS over the interior waypoints of each row, compiled and
        parallel over rows (:func:`legibml.human.optimiser.minimise_trajectories`),
        preconditioned by the cost's smoothness terms (:meth:`metric`): the
        variables are ``y = Uᵀ z`` with ``A = U Uᵀ`` the Cholesky factor of
        the metric and ``z`` the waypoints' offsets in units of each
        trajectory's chord. The cost's quadratic part is then
        ``|y|²``, so walking across a room and reaching across a table are
        equally well conditioned, and a unit gradient step is the right
        first step.

        With ``heading_continuation``, rows with a heading are solved twice:
        without the heading from ``init``, then with it from that optimum.
        Turning from a heading makes the cost non-convex where a walk must
        pass an obstacle on one side or the other, and L-BFGS run from the
        shortest path picks among those local optima chaotically: a change
        of the layout by 1e-4 m can send it to an optimum 0.2 m away and 1 %
        costlier, and back at the next step. The optimum without the heading
        moves continuously with the layout, and so, from it, does the
        optimum with the heading (``benchmarks/RESULTS.md``).

        Args:
            init: ``(B, R, L + 1, D)`` initial trajectories; the ends stay fixed.
            context: Scene geometry.
            heading: ``(B, R, D)`` or ``None``.

        Returns:
            ``(B, R, L + 1, D)`` optimised trajectories (detached).
        """
        init = init.detach()
        b, r, n, d = init.shape
        layout = torch.arange(b).repeat_interleave(r)
        start = init.reshape(b * r, n, d)
        if heading is not None and self.heading_continuation:
            start, _ = minimise_trajectories(start, self.metric_terms(n - 1, False), layout, context.detach(),
                                             self.coefficients, None, self.iterations, tolerance=self.tolerances[0],
                                             relative_tolerance=self.tolerances[1])
        flat_heading = None if heading is None else heading.detach().reshape(b * r, d)
        best, _ = minimise_trajectories(start, self.metric_terms(n - 1, heading is not None),
                                        layout, context.detach(), self.coefficients, flat_heading,
                                        self.iterations, tolerance=self.tolerances[0],
                                        relative_tolerance=self.tolerances[1])
        return best.reshape(b, r, n, d)

    def metric_terms(self, segments: int, heading: bool) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)``: :meth:`metric` of chord ``c`` is ``c A + c² B`` (its ridge included), as float64 arrays."""
        one, two = (self.metric(torch.tensor([c], dtype=torch.float64), segments, heading)[0].numpy()
                    for c in (1.0, 2.0))
        quadratic = 0.5 * (two - 2 * one)
        return np.ascontiguousarray(one - quadratic), np.ascontiguousarray(quadratic)

    def metric(self, chord: Tensor, segments: int, heading: bool) -> Tensor:
        """``(R, L − 1, L − 1)``: the Hessian of the cost's smoothness terms in chord units.

        With the interior waypoints ``x_k = x⁰_k + c z_k`` (``c`` the chord,
        ``k = 1 … L − 1``), the velocity, acceleration and jerk features are
        quadratic in ``z`` with Hessians ``2 L^(2j−1) c² D_jᵀ D_j`` (``D_j``
        the ``j``-th difference operator restricted to the interior), the
        heading feature adds ``2 L³ c²`` on the first waypoint, the length
        bends like ``L c D_1ᵀ D_1`` about a straight line, and the arm's
        joint-space effort moves with the hand like the velocity. A small
        ridge keeps the metric positive definite; without any smoothness
        weight it is ``c I``.

        Args:
            chord: ``(R,)`` chord lengths ``c``, metres.
            segments: ``L``.
            heading: Whether the heading feature is on.
        """
        w = dict(zip(FEATURES, (self.weights / self.scales).tolist()))
        n = segments + 1
        dtype = chord.dtype
        diff = torch.eye(n, dtype=dtype)
        grams = []
        for _ in range(3):
            diff = diff[1:] - diff[:-1]
            inner = diff[:, 1:-1]
            grams.append(inner.T @ inner)
        c2 = chord[:, None, None] ** 2
        big = segments
        metric = (w["length"] * big * chord[:, None, None] + 2 * (w["velocity"] + w["arm-motion"]) * big * c2) * grams[0]
        metric = metric + 2 * w["acceleration"] * big**3 * c2 * grams[1] + 2 * w["jerk"] * big**5 * c2 * grams[2]
        if heading:
            first = torch.zeros((n - 2, n - 2), dtype=dtype)
            first[0, 0] = 1.0
            metric = metric + 2 * w["heading"] * big**3 * c2 * first
        size = metric.diagonal(dim1=-2, dim2=-1).mean(-1)[:, None, None]
        eye = torch.eye(n - 2, dtype=dtype)
        # Without any smoothness weight, chord · I: still linear in the chord, as :meth:`metric_terms` needs.
        return torch.where(size > 0, metric + 1e-6 * size * eye, chord[:, None, None] * eye)

    def _detour_planner(self) -> ShortestPathModel:
        """The shortest path at this model's clearance, kept so that it reuses a layout's visibility graph."""
        planner = self.__dict__.get("_planner")
        if planner is None or planner.clearance != self.clearance:
            planner = ShortestPathModel(self.clearance)
            self.__dict__["_planner"] = planner
        return planner

    def _initial(
        self, scene: SceneBatch | None, context: Context, sources: Tensor, targets: Tensor
    ) -> tuple[Tensor, Tensor | None]:
        """Shortest paths (straight lines in free space) resampled to ``(B, P, T, L + 1, D)``.

        A layout without obstacles starts from the straight lines whatever
        the batch holds, so its rows start, and end, the same alone as
        beside layouts with obstacles.

        Returns:
            The initial trajectories, and ``(B, P, T)`` whether each target is
            reachable at all (``None`` when the scene has no obstacles).
        """
        with torch.no_grad():
            frac = torch.linspace(0.0, 1.0, self.waypoints + 1, dtype=sources.dtype)
            s = sources[:, :, None, None, :]
            t = targets[:, None, :, None, :]
            line = s + frac[:, None] * (t - s)
            if scene is None or context.polygons is None or not context.polygons.mask.any():
                return line, None
            paths = self._detour_planner().plan(scene, sources[..., :2], targets[..., :2])
            planar = resample_polyline(paths.waypoints, self.waypoints + 1)
            # Reaching around barriers: the planar detour, with heights interpolated along it.
            detour = planar if self.dim == 2 else torch.cat([planar, line[..., 2:]], -1)
            obstacles = context.polygons.mask.flatten(1).any(1)[:, None, None, None, None]
            return torch.where(obstacles, detour, line), paths.reachable

    def plan(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None
    ) -> PlannedTrajectories:
        """Optimal trajectories; cost and trajectories differentiable w.r.t. sources, targets and the scene.

        The cost's gradient is the envelope theorem's (the partial ``∂C/∂θ``
        at ``ξ*``). The trajectories' is the implicit function theorem's
        (:meth:`_implicit`), computed only when autograd records a tensor of the problem, so points
        observed along ``ξ*`` move with the layout as the optimum does.

        A reaching (3-D) model lifts planar sources and targets onto the
        table (``z = 0``), so it plans in planar scenes as they are.
        """
        return self._plan(scene, sources, targets, heading, trajectories=True)

    def _plan(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None, trajectories: bool,
        pairs: Tensor | None = None,
    ) -> PlannedTrajectories:
        """Optimal trajectories of every (source, target) pair, or of the ``pairs`` ``(P, T)`` only (NaN elsewhere)."""
        sources, targets = self._lift(sources), self._lift(targets)
        if heading is not None:
            heading = self._lift(heading)
        b, p, t, d = sources.shape[0], sources.shape[1], targets.shape[1], sources.shape[-1]
        context = self.context(scene)
        init, reachable = self._initial(scene, context, sources, targets)
        chosen = None if pairs is None else pairs.reshape(-1).nonzero().squeeze(-1)  # (K,) of the P·T pairs

        def rows(x: Tensor) -> Tensor:  # (B, P·T, ...) → the rows optimised
            return x if chosen is None else x.index_select(1, chosen)

        head = None if heading is None else rows(heading[:, :, None, :].expand(b, p, t, d).reshape(b, p * t, d))
        best = self.optimise(rows(init.reshape(b, p * t, self.waypoints + 1, d)), context, head)
        # Envelope theorem: re-attach the fixed ends to the graph, keep the optimum's interior.
        src = rows(sources[:, :, None, None, :].expand(b, p, t, 1, d).reshape(b, p * t, 1, d))
        dst = rows(targets[:, None, :, None, :].expand(b, p, t, 1, d).reshape(b, p * t, 1, d))
        inner = best[..., 1:-1, :]
        if trajectories and _records(sources, targets, heading, context):
            inner = self._implicit(src, inner, dst, context, head)
        path = torch.cat([src, inner, dst], -2)
        cost = self.cost(path, context, head)
        if chosen is not None:
            cost = cost.new_full((b, p * t), math.nan).index_copy(1, chosen, cost)
            path = path.new_full((b, p * t, self.waypoints + 1, d), math.nan).index_copy(1, chosen, path)
        cost = cost.reshape(b, p, t)
        if reachable is not None:  # unreachable pairs cost inf; the ones not asked for stay NaN
            cost = torch.where(reachable | cost.isnan(), cost, torch.full_like(cost, math.inf))
        return PlannedTrajectories(cost, path.reshape(b, p, t, self.waypoints + 1, d))

    def _implicit(self, src: Tensor, inner: Tensor, dst: Tensor, context: Context, heading: Tensor | None) -> Tensor:
        """The optimum's interior ``(B, R, L − 1, D)``, differentiable in the problem by the implicit function theorem.

        At the optimum ``∇_y C(y*, θ) = 0``, so ``dy*/dθ = −H⁻¹ ∂(∇_y C)/∂θ``
        with ``H = ∇²_y C`` the Hessian in the interior waypoints ``y``. The
        result is ``y* − s + s.detach()`` with the Newton step
        ``s = H⁻¹ ∇_y C(y*, θ)`` (``H`` detached): the value stays ``y*``,
        the derivative is the theorem's. ``H`` comes from ``(L − 1)·D``
        Hessian-vector products, one per interior coordinate, taken in one
        backward pass batched over them (``is_grads_batched``) and over rows;
        a row whose ``H`` is not positive definite (not at a strict minimum)
        keeps the envelope theorem's zero derivative.
        """
        b, r, k, d = inner.shape
        n = k * d
        with torch.enable_grad():
            y = inner.detach().requires_grad_(True)
            grad = torch.autograd.grad(self.cost(torch.cat([src, y, dst], -2), context, heading).sum(), y,
                                       create_graph=True)[0].reshape(b * r, n)
            basis = torch.eye(n, dtype=grad.dtype)[:, None, :].expand(n, b * r, n)
            columns = torch.autograd.grad(grad, y, grad_outputs=basis, retain_graph=True, is_grads_batched=True)[0]
        hessian = columns.reshape(n, b * r, n).permute(1, 2, 0).detach()
        hessian = 0.5 * (hessian + hessian.transpose(-1, -2))
        factor, info = torch.linalg.cholesky_ex(hessian)
        strict = info == 0
        eye = torch.eye(n, dtype=hessian.dtype).expand_as(hessian)
        factor = torch.where(strict[:, None, None], factor, eye)
        step = torch.cholesky_solve(grad[..., None], factor)[..., 0] * strict[:, None]
        step = step.reshape(b, r, k, d)
        return inner.detach() - step + step.detach()

    def cost_to_go(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None,
        pairs: Tensor | None = None,
    ) -> Tensor:
        """Optimal costs of the pairs asked for (NaN elsewhere); see :meth:`HumanModel.cost_to_go`."""
        return self._plan(scene, sources, targets, heading, trajectories=False, pairs=pairs).cost

    def cost_to_go_expansion(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None,
        pairs: Tensor | None = None,
    ) -> CostExpansion:
        """The optima of the pairs asked for, expanded in their source and heading
        (:func:`~legibml.human.expansion.learned_expansion`); see :meth:`HumanModel.cost_to_go_expansion`.

        The value and the cone's offset are differentiable in the sources, targets and scene (the envelope
        theorem); the gradient (and slope) is autograd's, differentiable in the layout, the Hessian keeps the
        compiled values with the layout derivative of its autograd twin (:meth:`_recorded`).
        """
        context = self.context(scene)
        differentiable = _records(self._lift(sources), self._lift(targets),
                                  None if heading is None else self._lift(heading), context)
        # The optima: their cost differentiable by the envelope theorem, and with a gradient to record their
        # interior too (the implicit function theorem), for the expansion's gradient below.
        paths = self._plan(scene, sources, targets, heading, trajectories=differentiable, pairs=pairs)
        b, p, t = paths.cost.shape
        d = self.dim
        e = 2 * d if heading is not None else d
        rows = paths.cost.reshape(-1).isfinite().nonzero().squeeze(-1)
        gradient = torch.zeros((b * p * t, e), dtype=paths.cost.dtype)
        hessian = torch.zeros((b * p * t, e, e), dtype=paths.cost.dtype)
        if len(rows):
            layout = rows // (p * t)
            head = None
            if heading is not None:
                head = self._lift(heading)[:, :, None, :].expand(b, p, t, d).reshape(-1, d).index_select(0, rows)
            found = learned_expansion(paths.waypoints.detach().reshape(b * p * t, -1, d).index_select(0, rows),
                                      layout, self.context(scene).detach(), self.coefficients,
                                      None if head is None else head.detach())
            gradient = gradient.index_copy(0, rows, found.gradient)
            hessian = hessian.index_copy(0, rows, found.hessian)
        gradient, hessian = gradient.reshape(b, p, t, e), hessian.reshape(b, p, t, e, e)
        if differentiable and len(rows):  # the envelope gradient and the curvature as functions of the layout
            gradient, hessian = self._recorded(paths, context, heading, rows, gradient, hessian)
        offset = self._lift(sources)[:, :, None, :] - self._lift(targets)[:, None, :, :]  # the cone about the goal
        slope = gradient[..., :d].norm(dim=-1)
        return CostExpansion(paths.cost, gradient, hessian).with_cone(offset, slope)

    def schur_complement(self, waypoints: Tensor, context: Context, heading: Tensor | None = None) -> Tensor:
        """``(B, R, E, E)`` the cost-to-go's Hessian in ``u = (x_0, h)`` at optima, by autograd, differentiably.

        ``C_uu − C_uy C_yy⁻¹ C_yu`` of the cost's Hessian in ``(x_0, h, y)``
        (``y`` the interior waypoints), as
        :func:`~legibml.human.expansion.learned_expansion` takes it by
        compiled differences, but recorded: its derivative takes the cost's
        third derivatives and, through optima that carry the implicit
        function theorem's derivative (:meth:`plan`), follows the layout. A
        row whose interior block is not positive definite takes ``C_uu``, as
        the compiled one does.

        Args:
            waypoints: ``(B, R, L + 1, D)`` optimal trajectories (finite), metres.
            context: Their layouts' geometry.
            heading: ``(B, R, D)`` incoming headings, or ``None`` (``u = x_0``, ``E = D``).

        Returns:
            The symmetric matrices (``E = 2D`` with a heading).
        """
        return self._second_order(waypoints, context, heading)[1]

    def _second_order(self, waypoints: Tensor, context: Context,
                      heading: Tensor | None) -> tuple[Tensor, Tensor]:
        """``(B, R, E)`` the envelope gradient ``∂C/∂(x_0, h)`` and ``(B, R, E, E)`` :meth:`schur_complement` at
        optima, both recorded, from one evaluation of the cost."""
        b, r, n, d = waypoints.shape
        with torch.enable_grad():
            moves = [torch.zeros_like(waypoints[..., :1, :], requires_grad=True),
                     torch.zeros_like(waypoints[..., 1:-1, :], requires_grad=True)]
            if heading is not None:
                moves.insert(1, torch.zeros_like(heading, requires_grad=True))
            path = torch.cat([waypoints[..., :1, :] + moves[0], waypoints[..., 1:-1, :] + moves[-1],
                              waypoints[..., -1:, :]], -2)
            cost = self.cost(path, context, None if heading is None else heading + moves[1])
            grad = torch.cat([g.reshape(b, r, -1) for g in torch.autograd.grad(cost.sum(), moves, create_graph=True)],
                             -1)  # (B, R, E + (L − 1) D)
            nv = grad.shape[-1]
            basis = torch.eye(nv, dtype=grad.dtype)[:, None, None, :].expand(nv, b, r, nv)
            columns = torch.autograd.grad(grad, moves, grad_outputs=basis, create_graph=True, is_grads_batched=True)
        full = torch.cat([c.reshape(nv, b, r, -1) for c in columns], -1).permute(1, 2, 3, 0)  # (B, R, nv, nv)
        full = 0.5 * (full + full.transpose(-1, -2))
        e = 2 * d if heading is not None else d
        uu, uy, yy = full[..., :e, :e], full[..., :e, e:], full[..., e:, e:]
        factor, info = torch.linalg.cholesky_ex(yy)
        strict = (info == 0)[..., None, None]
        factor = torch.where(strict, factor, torch.eye(yy.shape[-1], dtype=yy.dtype).expand_as(factor))
        schur = uu - torch.where(strict, uy @ torch.cholesky_solve(uy.transpose(-1, -2), factor), torch.zeros_like(uu))
        return grad[..., :e], schur

    def _recorded(self, paths: PlannedTrajectories, context: Context, heading: Tensor | None, rows: Tensor, gradient: Tensor,
                  hessian: Tensor) -> tuple[Tensor, Tensor]:
        """The expansion's gradient ``(B, P, T, E)`` and Hessian ``(B, P, T, E, E)`` at the ``rows`` asked for
        as functions of the layout (:meth:`_second_order`, through the optima's implicit derivative): the
        gradient autograd's, the Hessian the compiled ``hessian`` with autograd's derivative; both as given
        elsewhere."""
        b, p, t, n, d = paths.waypoints.shape
        chosen = torch.unique(rows % (p * t))  # the (source, target) rows some layout asks for
        full = paths.waypoints.reshape(b, p * t, n, d).index_select(1, chosen)
        safe = torch.where(full.isfinite().all(-1).all(-1)[..., None, None], full, torch.zeros_like(full))
        head = None
        if heading is not None:
            head = self._lift(heading)[:, :, None, :].expand(b, p, t, d).reshape(b, p * t, d).index_select(1, chosen)
        exact, schur = self._second_order(safe, context, head)
        where = (rows // (p * t)) * len(chosen) + torch.searchsorted(chosen, rows % (p * t))
        exact, schur = exact.flatten(0, 1).index_select(0, where), schur.flatten(0, 1).index_select(0, where)
        e = hessian.shape[-1]
        flat = hessian.reshape(b * p * t, e, e)
        hessian = flat.index_copy(0, rows, flat.index_select(0, rows) + schur - schur.detach()).reshape(hessian.shape)
        return gradient.reshape(b * p * t, e).index_copy(0, rows, exact).reshape(gradient.shape), hessian

    def bend_factor(self, scene: SceneBatch | None, waypoints: Tensor, basis: Tensor) -> Tensor:
        """The Laplace approximation of ``exp(−β C / κ²)`` along the bends (see :mod:`legibml.human.distribution`).

        With a gradient to record, the precision is taken by autograd's Hessian-vector products instead of
        the compiled differences, so that the factor is differentiable in the layout too.
        """
        b, p, t, n, d = waypoints.shape
        m = basis.shape[3]
        if torch.is_grad_enabled() and (waypoints.requires_grad or basis.requires_grad) and self.spread.scale > 0:
            return self._differentiable_factor(scene, waypoints, basis)
        flat = waypoints.detach().reshape(b * p * t, n, d)
        ok = flat.isfinite().all(-1).all(-1)
        factor = torch.zeros((b * p * t, m, m), dtype=waypoints.dtype)
        rows = ok.nonzero().squeeze(-1)
        if self.spread.scale > 0 and len(rows):
            precision = learned_precision(flat.index_select(0, rows),
                                          basis.detach().reshape(b * p * t, m, n, d).index_select(0, rows),
                                          rows // (p * t), self.context(scene).detach(), self.coefficients)
            factor = factor.index_copy(0, rows, precision_factor(precision * (self.beta / self.spread.scale**2)))
        return factor.reshape(b, p, t, m, m)

    def _differentiable_factor(self, scene: SceneBatch | None, waypoints: Tensor, basis: Tensor) -> Tensor:
        """:meth:`bend_factor` by autograd, differentiable in the waypoints, the bends and the scene."""
        b, p, t, n, d = waypoints.shape
        m = basis.shape[3]
        ends = waypoints.reshape(b, p * t, n, d)
        bends = basis.reshape(b, p * t, m, n, d)[..., 1:-1, :]
        finite = ends.isfinite().all(-1).all(-1)  # (B, P·T)
        ends = torch.where(finite[..., None, None], ends, torch.zeros_like(ends))
        inner = ends[..., 1:-1, :]
        if not inner.requires_grad:
            inner = inner.clone().requires_grad_(True)
        cost = self.cost(torch.cat([ends[..., :1, :], inner, ends[..., -1:, :]], -2), self.context(scene))
        (grad,) = torch.autograd.grad(cost.sum(), inner, create_graph=True)
        columns = [torch.autograd.grad((grad * bends[:, :, j]).sum(), inner, create_graph=True)[0] for j in range(m)]
        precision = torch.einsum("jbrkd,brikd->brji", torch.stack(columns), bends)
        precision = 0.5 * (precision + precision.transpose(-1, -2)) * (self.beta / self.spread.scale**2)
        factor = precision_factor(precision) * finite[..., None, None]
        return factor.reshape(b, p, t, m, m)

    def _lift(self, points: Tensor) -> Tensor:
        """Planar points (or headings) on the table, ``z = 0``, for a 3-D model; others unchanged."""
        if self.dim == 3 and points.shape[-1] == 2:
            return torch.cat([points, torch.zeros_like(points[..., :1])], -1)
        if points.shape[-1] != self.dim:
            raise ValueError(f"a {self.dim}-D model got {points.shape[-1]}-D points")
        return points

    def observe(self, scene: SceneBatch | None, paths: PlannedTrajectories, fractions: Tensor) -> Observation:
        """Points at fractions of arc length; the prefix cost is that of the sub-trajectory up to ``Q``."""
        fractions = fractions.to(paths.waypoints.dtype)
        points, _ = points_at_arc_length(paths.waypoints, fractions)  # (B, P, T, F, D)
        heading = tangent_at_arc_length(paths.waypoints, fractions)
        b, p, t, n, d = paths.waypoints.shape
        f = fractions.shape[0]
        # The prefix up to each fraction, resampled to L + 1 waypoints by arc length.
        frac = torch.linspace(0.0, 1.0, n, dtype=fractions.dtype)
        sub = (frac[None, :] * fractions[:, None]).reshape(-1)  # (F·(L+1),)
        prefix, _ = points_at_arc_length(paths.waypoints, sub)
        prefix = prefix.reshape(b, p * t * f, n, d)
        cost = self.cost(prefix, self.context(scene)).reshape(b, p, t, f)
        return Observation(points, cost, heading)

    def trajectory_cost(self, scene: SceneBatch | None, waypoints: Tensor) -> Tensor:
        """Cost of given trajectories ``(B, P, L', D)``, resampled to ``L + 1`` waypoints by arc length."""
        b, p = waypoints.shape[:2]
        resampled = resample_polyline(waypoints, self.waypoints + 1)
        return self.cost(resampled, self.context(scene)).reshape(b, p)

    # ------------------------------------------------------------- checkpoint
    def config(self) -> dict[str, Any]:
        """The model's settings (everything but the tensors), JSON-compatible."""
        return {
            "format": CHECKPOINT_FORMAT,
            "features": list(FEATURES),
            **self.settings(),
            "shoulder_offset": list(self.shoulder_offset),
            "frame": None if self.frame is None else self.frame.to_json(),
            "domain": None if self.domain is None else self.domain.to_json(),
        }

    def save(self, path: str | Path) -> None:
        """Write a checkpoint (tensors and a JSON string only), atomically."""
        save_tensors(path, {"weights": self.weights, "scales": self.scales, "config": json.dumps(self.config())})

    @classmethod
    def load(cls, path: str | Path) -> LearnedModel:
        """Read a checkpoint written by :meth:`save`, never unpickling code.

        Raises:
            ConfigError: The file is missing, corrupt, or not a legibml model.
        """
        path = Path(path)
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise ConfigError(path, "", "no such model file") from None
        except Exception as exc:  # torch raises several kinds for corrupt or unsafe files
            raise ConfigError(path, "", f"not a loadable legibml checkpoint ({load_failure(exc)})") from None
        if not isinstance(state, dict) or not {"weights", "scales", "config"} <= set(state):
            raise ConfigError(path, "", "not a legibml model checkpoint (expected weights, scales and config)")
        try:
            config = json.loads(state["config"])
        except (TypeError, json.JSONDecodeError) as exc:
            raise ConfigError(path, "config", f"not valid JSON ({exc})") from None
        if not isinstance(config, dict):
            raise ConfigError(path, "config", f"expected a JSON object, got {type(config).__name__}")
        if config.get("format") != CHECKPOINT_FORMAT:
            raise ConfigError(path, "config.format", f"checkpoint format {config.get('format')!r} "
                              f"(expected {CHECKPOINT_FORMAT}; retrain with this version of legibml)")
        missing = [name for name in CheckpointSettings.model_fields if name not in config]
        if missing:  # a checkpoint states every setting: none falls back to a default
            raise ConfigError(path, f"config.{missing[0]}", "missing (expected a value)")
        try:
            settings = CheckpointSettings.model_validate(config, strict=False)
        except pydantic.ValidationError as exc:
            err = validation_error(path, exc)
            raise ConfigError(path, f"config.{err.field}", err.message) from None
        if settings.features != list(FEATURES):
            raise ConfigError(path, "config.features", f"features {settings.features} do not match this "
                              f"version of legibml (expected {list(FEATURES)})")
        weights, scales = state["weights"], state["scales"]
        if not (isinstance(weights, Tensor) and isinstance(scales, Tensor)) or weights.shape != (len(FEATURES),) \
                or scales.shape != (len(FEATURES),) or not torch.isfinite(weights).all() \
                or not torch.isfinite(scales).all() or not (scales > 0).all():
            raise ConfigError(path, "weights", f"expected finite weights and finite positive scales of shape "
                              f"({len(FEATURES)},)")
        negative = [n for n, w in zip(FEATURES, weights) if n in NONNEGATIVE and float(w) < 0]
        if negative:
            raise ConfigError(path, "weights", f"negative weights for cost features {negative}")
        frame = None if settings.frame is None else ModelFrame.from_json(settings.frame, str(path))
        domain = None if settings.domain is None else ModelDomain.from_json(settings.domain, str(path))
        kwargs = settings.model_dump(exclude={"format", "features", "frame", "domain"})
        try:
            return cls(weights, scales, frame=frame, domain=domain, **kwargs)
        except ValueError as exc:
            raise ConfigError(path, "config", str(exc)) from None


def _records(sources: Tensor, targets: Tensor, heading: Tensor | None, context: Context) -> bool:
    """Whether autograd records the problem: on, and some source, target, heading or scene tensor needs a gradient."""
    if not torch.is_grad_enabled():
        return False
    polygons = context.polygons
    tensors = [sources, targets, heading, context.bounds, context.items, context.shoulder,
               None if polygons is None else polygons.vertices]
    return any(t is not None and t.requires_grad for t in tensors)
