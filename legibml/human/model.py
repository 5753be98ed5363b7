"""The interface of human motion models (Tung et al.'s trajectory generator G_H).

A human motion model has a cost ``C`` over trajectories and returns, for
batches of (layout, source, target) triples, the optimal trajectory ``ξ*``
under it and its cost-to-go ``C(ξ*)``. The legibility objective needs three
things of it, all batched over a :class:`~legibml.scene.SceneBatch`:

* :meth:`HumanModel.cost_to_go` — ``C(ξ*_{X→Y})`` for many sources ``X`` and
  targets ``Y``;
* :meth:`HumanModel.plan` — the optimal trajectories themselves;
* :meth:`HumanModel.observe` — the point ``Q`` at a fraction of a planned
  trajectory's arc length and the cost ``C(ξ_{S→Q})`` of the part walked.

* :meth:`HumanModel.trajectory_cost` — ``C(ξ)`` of given (e.g. recorded)
  trajectories, for goal prediction on data.

Costs are differentiable with respect to the batch's positions wherever the
optimal trajectory's combinatorics (which obstacle corners it wraps) do not
change. Unreachable targets have infinite cost and zero gradient. A
``scene`` of ``None`` means free space (no obstacles, no bounds), where
points may have any dimension (3-D hand positions, for example).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch
from torch import Tensor

from legibml.human.arm import reach_shortfall
from legibml.human.distribution import Spread, keep_free, mode_basis, observed_draws
from legibml.human.domain import ModelDomain
from legibml.human.expansion import CostExpansion
from legibml.human.frame import ModelFrame
from legibml.scene import SceneBatch


@dataclass(frozen=True)
class PlannedTrajectories:
    """The trajectories a human model plans for every (layout, source, target): its optima ``ξ*``
    (:meth:`HumanModel.plan`), or draws about them (:func:`~legibml.human.noisy_paths`).

    Attributes:
        cost: ``(B, P, T)`` cost-to-go ``C(ξ*)`` of the optima; ``inf`` where unreachable.
        waypoints: ``(B, P, T, L, D)`` the trajectories, metres, each from
            its source to its target; shorter ones repeat their last point.
    """

    cost: Tensor
    waypoints: Tensor

    @property
    def reachable(self) -> Tensor:
        """``(B, P, T)`` whether the target is reachable."""
        return self.cost.isfinite()


@dataclass(frozen=True)
class Observation:
    """Partial trajectories: the first part of each planned path.

    Attributes:
        points: ``(B, P, T, F, D)`` the point ``Q`` at each fraction, metres.
        cost: ``(B, P, T, F)`` the cost ``C(ξ_{S→Q})`` of the part up to ``Q``.
        heading: ``(B, P, T, F, D)`` unit tangent of the trajectory at ``Q``,
            or ``None`` from a model whose cost-to-go takes no heading.
    """

    points: Tensor
    cost: Tensor
    heading: Tensor | None


class HumanModel(ABC):
    """A cost over trajectories and its optimal trajectory generator.

    Attributes:
        name: Short name used on the command line and in reports.
        beta: The rationality of goal posteriors made with this model, per
            unit of its cost (a trained model carries the one fitted on its
            training data).
        heading_window: Seconds of recent motion from which a recorded
            trajectory's current heading is estimated, or ``None`` when the
            model ignores headings.
        heading_lead: Seconds ahead a recorded heading is extrapolated at
            its current turn rate (:func:`legibml.observation.recorded_heading`).
        rest_speed: Speed (m/s) below which a recorded person counts as at rest.
        clearance: Metres by which obstacles are inflated for the human's path.
        frame: The frame a trained model works in (``None``: any planar
            frame, as the shortest-path model).
        domain: The extent of a trained model's training data, or ``None``.
        spread: How its trajectories vary about the optimum
            (:mod:`legibml.human.distribution`), or ``None`` (no draws).
    """

    name: str
    beta: float = 1.0
    heading_window: float | None = None
    heading_lead: float = 0.0
    rest_speed: float = 0.2
    clearance: float = 0.0
    frame: ModelFrame | None = None
    domain: ModelDomain | None = None
    spread: Spread | None = None

    def for_gradients(self) -> HumanModel:
        """The model to take gradients with: this one, or a more converged copy of an iterative one.

        A gradient emitter asks for gradients at few layouts (its mean), so
        they can afford an optimiser run to convergence, where the envelope
        and implicit-function derivatives hold.
        """
        return self

    def admissible(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """Observed points moved into the region the model's hard constraints allow.

        A recorded position that breaks a hard constraint only by sensor
        noise (a hand a few centimetres under the table) would otherwise put
        a hard-constraint penalty on every path from it and drive a goal
        posterior to ``log P`` of −50. Models without such constraints
        return the points unchanged.

        Args:
            points: ``(..., D)`` observed positions, metres.

        Returns:
            The moved points and ``(...)`` which of them were moved.
        """
        return points, torch.zeros(points.shape[:-1], dtype=torch.bool)

    def outside_domain(self, scene: SceneBatch | None, sources: Tensor, targets: Tensor) -> Tensor:
        """Which planned (source, target) pairs lie outside the model's training domain.

        Args:
            scene: ``B`` layouts (or ``None``).
            sources: ``(B, P, D)`` start points, metres.
            targets: ``(B, T, D)`` goals, metres.

        Returns:
            ``(B, P, T)`` boolean; all ``False`` for a model without a domain.
        """
        if self.domain is None:
            return torch.zeros((sources.shape[0], sources.shape[1], targets.shape[1]), dtype=torch.bool)
        return self.domain.outside(sources[:, :, None], targets[:, None], self._shoulder(scene))

    def _shoulder(self, scene: SceneBatch | None) -> Tensor | None:
        """``(B, 1, 1, 3)`` the reaching arm's shoulder in each layout, or ``None`` (no arm)."""
        return None

    @property
    def has_arm(self) -> bool:
        """Whether the model's person reaches with an arm from a shoulder (:meth:`reach_shortfall`)."""
        return False

    def reach_shortfall(self, scene: SceneBatch, targets: Tensor) -> Tensor | None:
        """How far the seated person's arm falls short of each target (:func:`~legibml.human.arm.reach_shortfall`).

        Args:
            scene: ``B`` layouts (their starts place the shoulder).
            targets: ``(B, T, 2)`` points on the table, metres.

        Returns:
            ``(B, T)`` metres (0 where the arm reaches), or ``None`` for a model without an arm.
        """
        shoulder = self._shoulder(scene) if self.has_arm else None
        if shoulder is None:
            return None
        lifted = torch.cat([targets, torch.zeros_like(targets[..., :1])], -1)  # on the table
        return reach_shortfall(shoulder[:, 0, 0], lifted)

    @abstractmethod
    def cost_to_go(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None,
        pairs: Tensor | None = None,
    ) -> Tensor:
        """Optimal costs from every source to every target.

        Args:
            scene: ``B`` layouts, or ``None`` for free space.
            sources: ``(B, P, D)`` start points, metres (``D = 2`` in a scene).
            targets: ``(B, T, D)`` goal points, metres.
            heading: ``(B, P, D)`` unit direction in which the human is
                already moving at each source (zero: at rest), or ``None``
                (at rest). Models without dynamics ignore it.
            pairs: ``(P, T)`` boolean: the (source, target) pairs the caller
                needs, or ``None`` (all). A model for which each pair has a
                cost of its own (an optimisation) computes only these and
                leaves the others NaN; others may compute every pair.

        Returns:
            ``(B, P, T)`` costs ``C(ξ*_{source→target})``; ``inf`` where no
            path exists.
        """

    @abstractmethod
    def plan(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None
    ) -> PlannedTrajectories:
        """Optimal trajectories from every source to every target (arguments as :meth:`cost_to_go`)."""

    @abstractmethod
    def observe(self, scene: SceneBatch | None, paths: PlannedTrajectories, fractions: Tensor) -> Observation:
        """The first part of each planned trajectory, up to each fraction of its arc length.

        Args:
            scene: The layouts the paths were planned in.
            paths: From :meth:`plan`.
            fractions: ``(F,)`` in ``(0, 1]``.

        Returns:
            The points, prefix costs and (for a model whose cost-to-go takes
            one) headings.
        """

    @abstractmethod
    def trajectory_cost(self, scene: SceneBatch | None, waypoints: Tensor) -> Tensor:
        """The cost of given trajectories.

        Args:
            scene: The layouts the trajectories move in, or ``None``.
            waypoints: ``(B, P, L, D)`` trajectories, metres; repeated
                trailing points pad shorter ones.

        Returns:
            ``(B, P)`` costs ``C(ξ)``.
        """

    # ------------------------------------------------------------ variability
    def bend_count(self, dim: int) -> int:
        """``M``, the bends a drawn trajectory of dimension ``dim`` takes (:func:`~legibml.human.distribution.mode_basis`)."""
        if self.spread is None:
            raise ValueError(f"the {self.name} model has no spread: it draws no trajectories")
        return self.spread.modes * (dim - 1)

    def draw_waypoints(self, paths: PlannedTrajectories) -> Tensor:
        """``(B, P, T, L', D)`` the waypoints of planned paths that draws bend (the paths' own by default)."""
        return paths.waypoints

    def bend_factor(self, scene: SceneBatch | None, waypoints: Tensor, basis: Tensor) -> Tensor:
        """``(B, P, T, M, M)`` ``F`` with ``F Fᵀ`` the covariance of the bends' amplitudes.

        Args:
            scene: The layouts the paths were planned in.
            waypoints: ``(B, P, T, L', D)`` from :meth:`draw_waypoints`.
            basis: ``(B, P, T, M, L', D)`` their bends.
        """
        raise NotImplementedError(f"the {self.name} model draws no trajectories")

    def draw(self, scene: SceneBatch | None, paths: PlannedTrajectories, noise: Tensor, free: bool = True) -> Tensor:
        """Trajectories drawn about planned optima (the model's distribution, G_H).

        Args:
            scene: ``B`` layouts (``None``: free space, no free-space check).
            paths: ``(B, P, T, L, D)`` optima from :meth:`plan`.
            noise: ``(P, T, K, M)`` standard normal numbers (``M`` from
                :meth:`bend_count`), the same for every layout.
            free: Keep the draws in free space; ``False`` leaves them as
                drawn (smooth in the layout: a pull-back's switch is a step).

        Returns:
            ``(B, P, T, K, L', D)`` draws, kept in free space
            (:func:`~legibml.human.distribution.keep_free`); an unreachable
            pair's draws are its planned path.
        """
        waypoints, basis, amplitude = self._bends(scene, paths, noise)
        bend = torch.einsum("bptkm,bptmld->bptkld", amplitude, basis)
        if scene is None or not free:
            return waypoints.unsqueeze(-3) + bend
        return keep_free(scene, waypoints, bend, self.clearance)

    def draw_observed(self, scene: SceneBatch, paths: PlannedTrajectories, noise: Tensor, fractions: Tensor,
                      heading: bool) -> tuple[Tensor, Tensor | None]:
        """Where :meth:`draw`'s trajectories pass at fractions of their arc length, without the trajectories.

        The same draws, pulled back into free space alike, in one compiled
        loop (:func:`~legibml.human.distribution.observed_draws`); values
        only (no gradient).

        Args:
            scene: ``B`` layouts.
            paths: As :meth:`draw`.
            noise: As :meth:`draw`.
            fractions: ``(F,)`` in ``[0, 1]``.
            heading: Also give the draws' unit tangents there.

        Returns:
            ``(B, P, T, K, F, D)`` points and, with ``heading``, tangents (else ``None``).
        """
        waypoints, basis, amplitude = self._bends(scene, paths, noise)
        points, tangents = observed_draws(scene, waypoints, basis, amplitude, fractions, self.clearance)
        return points, tangents if heading else None

    def _bends(self, scene: SceneBatch | None, paths: PlannedTrajectories, noise: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The waypoints draws bend ``(B, P, T, L', D)``, their bends ``(B, P, T, M, L', D)`` and each draw's
        amplitudes ``(B, P, T, K, M)`` (zero for an unreachable pair)."""
        if self.spread is None:
            raise ValueError(f"the {self.name} model has no spread: it draws no trajectories")
        waypoints = self.draw_waypoints(paths)
        basis = mode_basis(waypoints, self.spread.modes)
        factor = self.bend_factor(scene, waypoints, basis)
        amplitude = torch.einsum("bptmn,ptkn->bptkm", factor, noise.to(factor.dtype))
        amplitude = torch.where(paths.reachable[..., None, None], amplitude, torch.zeros_like(amplitude))
        return waypoints, basis, amplitude

    @abstractmethod
    def cost_to_go_expansion(
        self, scene: SceneBatch | None, sources: Tensor, targets: Tensor, heading: Tensor | None = None,
        pairs: Tensor | None = None,
    ) -> CostExpansion:
        """Optimal costs and their second-order expansion in the source (and heading) about each source.

        Arguments as :meth:`cost_to_go`. The expansion's ``value`` is
        ``(B, P, T)`` (NaN for pairs not asked for), its gradient
        ``(B, P, T, E)`` and Hessian ``(B, P, T, E, E)`` in ``u = (Q, h)``
        (``Q`` alone for a model without dynamics), zero where not finite.
        """
