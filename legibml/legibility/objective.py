"""The task legibility objective (Tung et al. 2023, eq. 4), by dynamic programming over task states.

Tung et al.'s objective sums, over every precedence-valid ordering ``T'`` of the
task and every step of it, the EnvLegibility of every valid goal at that
step. EnvLegibility at a step depends only on where the human starts and on
the set 𝒢 of valid goals, so the sum over orderings equals a sum over the
distinct (start, 𝒢) pairs of the task's states, each weighted by the number
of valid orderings passing through them (docs/architecture.md, idea 1; counts from
:meth:`legibml.task.Task.states`). For each valid true goal, ``Q`` lies at
each configured fraction of ``ξ*_{S→G_true}`` by arc length, and the goal's
score sums over the fractions.

One call scores a whole :class:`~legibml.scene.SceneBatch`: the human model
plans every (start, goal) path once, observes each at every fraction, and
evaluates the cost-to-go from every observed point (moving along the path's
tangent there; the human starts at rest) to every goal in two batched calls; the rest is tensor algebra over layouts × states × goals ×
fractions × goals.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from legibml.human import REACH_TOLERANCE, HumanModel, PlannedTrajectories
from legibml.legibility.expectation import Method, expected_evaluation
from legibml.legibility.posterior import (
    exact_env_legibility,
    goal_posterior,
    margin,
    smooth_env_legibility,
)
from legibml.scene import Scene, SceneBatch
from legibml.task import StartMode, Task, TurnTaking, mask_indices


@dataclass(frozen=True)
class StateGroup:
    """Task states that share a start and a set of valid goals.

    Attributes:
        start: Subtask whose item the human starts from, or ``-1`` for the
            workspace start.
        valid: Indices of the valid subtasks 𝒢, ascending.
        weight: Number of (ordering, step) pairs with this start and 𝒢; with
            a robot policy other than ``any``, their total probability weight.
        done: The sets of completed subtasks (bitmasks) in the group.
    """

    start: int
    valid: tuple[int, ...]
    weight: int | float
    done: tuple[int, ...]


@dataclass(frozen=True)
class Evaluation:
    """The objective of a batch with its per-state breakdown.

    Attributes:
        objective: ``(B,)`` the task objective (Tung et al. 2023, eq. 4).
        groups: The ``K`` state groups, in the order of the breakdown axes.
        posterior: ``(B, K, m, F, m)``: ``P(G' | ξ_{S→Q})`` for true subtask
            ``g`` (axis 2) observed at fraction ``f`` (axis 3), over goals
            ``G'`` (axis 4); zero outside the group's 𝒢, and for true
            subtasks outside it.
        legibility: ``(B, K, m, F)``: EnvLegibility (or its surrogate) of
            each true goal at each fraction; zero for goals outside 𝒢.
        group_cost: ``(B, K, m)`` optimal cost from each group's start to
            each subtask's item.
        reachable: ``(B,)`` whether every subtask's item is reachable from
            every start used.
        correct: ``(B, K, m, F)`` for the expected objective: the share of
            draws whose posterior's strict argmax is the true goal (zero for
            goals outside 𝒢); ``None`` for the exact objective, whose
            ``posterior`` decides.
    """

    objective: Tensor
    groups: tuple[StateGroup, ...]
    posterior: Tensor
    legibility: Tensor
    group_cost: Tensor
    reachable: Tensor
    correct: Tensor | None = None

    @staticmethod
    def concat(parts: Sequence[Evaluation]) -> Evaluation:
        """One evaluation of parts that score disjoint task states of the same layouts.

        The objectives add, the state groups follow each other in the order
        of ``parts`` (axis 1 of the per-group tensors), and a layout is
        reachable when it is in every part.

        Args:
            parts: At least one evaluation, all of ``B`` layouts.
        """
        if not parts:
            raise ValueError("Evaluation.concat needs at least one part")
        if len(parts) == 1:
            return parts[0]
        reachable = parts[0].reachable
        for part in parts[1:]:
            reachable = reachable & part.reachable
        corrects = [part.correct for part in parts]
        return Evaluation(
            objective=sum((part.objective for part in parts[1:]), parts[0].objective),
            groups=tuple(group for part in parts for group in part.groups),
            posterior=torch.cat([part.posterior for part in parts], 1),
            legibility=torch.cat([part.legibility for part in parts], 1),
            group_cost=torch.cat([part.group_cost for part in parts], 1),
            reachable=reachable,
            correct=None if any(c is None for c in corrects) else torch.cat(corrects, 1),  # type: ignore[arg-type]
        )

    def breakdown(self, names: Sequence[str], fractions: Sequence[float], layout: int = 0) -> list[dict[str, Any]]:
        """One layout's objective by state group, JSON-compatible (what ``legibml score --json`` prints).

        Args:
            names: The subtasks' names, in the task's order.
            fractions: The fractions observed (the objective's).
            layout: Which layout of the batch.

        Returns:
            One entry per state group: the completed sets (``done``), the
            ``start``, the ``valid`` goals, the ``weight`` (ordering steps
            it stands for), its ``score``, and per valid true goal its score
            and, per fraction, the posterior over the valid goals, the
            margin and EnvLegibility.
        """
        states = []
        for k, group in enumerate(self.groups):
            valid = list(group.valid)
            goals = []
            for g in valid:
                rows = []
                for j, f in enumerate(fractions):
                    post = self.posterior[layout, k, g, j]
                    vmask = torch.zeros_like(post, dtype=torch.bool)
                    vmask[valid] = True
                    rows.append({
                        "fraction": float(f),
                        "posterior": {names[h]: float(post[h]) for h in valid},
                        "margin": float(margin(post, vmask)),
                        "env_legibility": float(self.legibility[layout, k, g, j]),
                    })
                goals.append({"goal": names[g], "score": float(self.legibility[layout, k, g].sum()),
                              "fractions": rows})
            states.append({
                "done": [[names[i] for i in range(len(names)) if (d >> i) & 1] for d in group.done],
                "start": "workspace" if group.start < 0 else names[group.start],
                "valid": [names[g] for g in valid],
                "weight": group.weight,
                "score": float(self.legibility[layout, k].sum()),
                "goals": goals,
            })
        return states


class TaskObjective:
    """The legibility objective of a task, for batches of layouts.

    Args:
        task: The subtasks and their precedence.
        goal_items: For each subtask, the index of its item in the scene's items.
        beta: Rationality, per unit of cost.
        penalty: The cost ``c`` of a wrong prediction.
        fractions: Fractions of the path to the true goal where ``Q`` lies.
        start_mode: Whether each subtask starts at the workspace start or at
            the previous goal.
        turns: Who takes which step; with turn-taking only the human's
            steps are scored (default: every step the human's).
        done: Score only the task states whose set of completed subtasks
            (a bitmask) is one of these (``None``: every state). The
            objectives of a partition of the sets add up to the whole
            objective; a schedule of barriers scores each part with its own
            barriers (:class:`~legibml.legibility.ScheduleObjective`).
        draws: ``None`` for the exact objective (Tung et al.'s, on the
            model's optima); a count ``K`` for the expected objective,
            EnvLegibility averaged over ``K`` trajectories drawn from the
            model's distribution (:mod:`legibml.legibility.expectation`).
        draw_seed: The seed of the draws (the same for every layout).
    """

    def __init__(
        self,
        task: Task,
        goal_items: list[int],
        beta: float,
        penalty: float,
        fractions: list[float],
        start_mode: StartMode | str = StartMode.FIXED,
        turns: TurnTaking | None = None,
        done: Collection[int] | None = None,
        draws: int | None = None,
        draw_seed: int = 0,
    ) -> None:
        if draws is not None and not (isinstance(draws, int) and draws >= 1):
            raise ValueError(f"draws must be None (the exact objective) or an integer >= 1, got {draws!r}")
        if not (isinstance(draw_seed, int) and draw_seed >= 0):
            raise ValueError(f"draw_seed must be an integer >= 0, got {draw_seed!r}")
        self.draws = draws
        self.draw_seed = draw_seed
        if len(goal_items) != task.size:
            raise ValueError(f"goal_items has {len(goal_items)} entries for {task.size} subtasks")
        if not fractions or any(not 0 < f <= 1 for f in fractions):
            raise ValueError(f"fractions must be a non-empty list in (0, 1], got {fractions}")
        self.task = task
        self.goal_items = list(goal_items)
        self.beta = float(beta)
        self.penalty = float(penalty)
        self.fractions = [float(f) for f in fractions]
        self.start_mode = StartMode(start_mode)
        merged: dict[tuple[int, tuple[int, ...]], list[int | float]] = {}
        done_sets: dict[tuple[int, tuple[int, ...]], list[int]] = {}
        self.turns = TurnTaking() if turns is None else turns
        self.done = None if done is None else frozenset(done)
        for state in task.states(self.start_mode, self.turns):
            if self.done is not None and state.done not in self.done:
                continue
            key = (state.last, tuple(mask_indices(state.valid)))
            merged.setdefault(key, []).append(state.weight)
            done_sets.setdefault(key, []).append(state.done)
        self.groups: tuple[StateGroup, ...] = tuple(
            StateGroup(start, valid, sum(w), tuple(done_sets[(start, valid)]))
            for (start, valid), w in merged.items()
        )
        m = task.size
        k = len(self.groups)
        self._start_index = torch.tensor([g.start + 1 for g in self.groups], dtype=torch.long)  # 0: workspace start
        self._valid = torch.zeros((k, m), dtype=torch.bool)
        for i, g in enumerate(self.groups):
            self._valid[i, list(g.valid)] = True
        self._weight = torch.tensor([float(g.weight) for g in self.groups], dtype=torch.float64)
        self._pair_group, self._pair_goal = self._valid.nonzero(as_tuple=True)  # the (group, true goal) pairs scored
        # (start, true goal, goal): the costs-to-go from points on the first's path to the second that some pair uses.
        self._needed = torch.zeros((m + 1 if self.uses_previous_goal else 1, m, m), dtype=torch.bool)
        for group, together in zip(self.groups, self._valid):
            self._needed[group.start + 1, together] |= together

    def for_states(self, done: Collection[int] | None) -> TaskObjective:
        """This objective over the task states whose completed set is in ``done`` only (``None``: all)."""
        return TaskObjective(self.task, self.goal_items, self.beta, self.penalty, self.fractions, self.start_mode,
                             self.turns, done, self.draws, self.draw_seed)

    def with_draws(self, draws: int | None, draw_seed: int | None = None) -> TaskObjective:
        """This objective with other draws (``None``: the exact objective) and, if given, another seed."""
        return TaskObjective(self.task, self.goal_items, self.beta, self.penalty, self.fractions, self.start_mode,
                             self.turns, self.done, draws, self.draw_seed if draw_seed is None else draw_seed)

    @property
    def expected(self) -> bool:
        """Whether this is the expected objective (scored on draws)."""
        return self.draws is not None

    @property
    def ceiling(self) -> float:
        """The largest value the objective can take: every term at most 1, times its weight, per fraction."""
        return float(sum(g.weight * len(g.valid) for g in self.groups) * len(self.fractions))

    @classmethod
    def from_scene(cls, scene: Scene, beta: float | None = None) -> TaskObjective:
        """The objective configured by a scene file's ``[task]`` and ``[legibility]`` tables.

        Args:
            scene: The scene.
            beta: The rationality to use (e.g. a :class:`~legibml.human.HumanSetup`'s);
                ``None`` takes ``[legibility] beta``.
        """
        leg = scene.spec.legibility
        return cls(
            scene.task,
            scene.goal_indices(),
            beta=leg.beta if beta is None else beta,
            penalty=leg.penalty,
            fractions=list(leg.fractions),
            start_mode=scene.spec.task.start_mode,
            turns=scene.turns,
            draws=leg.draws if leg.objective == "expected" else None,
            draw_seed=leg.draw_seed,
        )

    def outside_domain(self, batch: SceneBatch, model: HumanModel) -> Tensor:
        """``(B,)`` the share of planned reaches (start → valid goal of some state) outside the model's domain.

        See :class:`~legibml.human.ModelDomain`; 0 for a model without one.
        """
        goals = batch.items[:, self.goal_items]
        starts = batch.start[:, None]
        if self.uses_previous_goal:
            starts = torch.cat([starts, goals], 1)
        outside = model.outside_domain(batch, starts, goals)  # (B, S, m)
        pairs = torch.zeros(outside.shape[1:], dtype=torch.bool)
        for group in self.groups:
            pairs[group.start + 1, list(group.valid)] = True
        return (outside & pairs).sum((1, 2)).to(torch.float64) / pairs.sum()

    def reach_shortfall(self, batch: SceneBatch, model: HumanModel) -> Tensor | None:
        """``(B, m)`` metres by which a seated person's arm falls short of each goal item from the layout's start
        (:meth:`~legibml.human.HumanModel.reach_shortfall`); ``None`` for a model without an arm."""
        return model.reach_shortfall(batch, batch.items[:, self.goal_items])

    def out_of_reach(self, batch: SceneBatch, model: HumanModel) -> Tensor:
        """``(B,)`` the share of goal items the arm falls short of by more than
        :data:`~legibml.human.arm.REACH_TOLERANCE` (:meth:`reach_shortfall`); 0 for a model without an arm."""
        shortfall = self.reach_shortfall(batch, model)
        if shortfall is None:
            return torch.zeros(batch.size, dtype=torch.float64)
        return (shortfall > REACH_TOLERANCE).to(torch.float64).mean(-1)

    @property
    def uses_previous_goal(self) -> bool:
        """Whether starts other than the workspace start occur."""
        return self.start_mode is StartMode.PREVIOUS_GOAL

    def __call__(self, batch: SceneBatch, model: HumanModel, temperature: float | None = None) -> Tensor:
        """``(B,)`` the objective of every layout (see :meth:`evaluate`)."""
        return self.evaluate(batch, model, temperature).objective

    def evaluate(
        self,
        batch: SceneBatch,
        model: HumanModel,
        temperature: float | None = None,
        observed: Callable[[PlannedTrajectories], PlannedTrajectories] | None = None,
        method: Method | None = None,
    ) -> Evaluation:
        """Score a batch of layouts.

        The expected objective (:attr:`draws` set) is
        :func:`~legibml.legibility.expectation.expected_evaluation`'s: by
        ``method`` ``"expansion"`` (the default; with a ``temperature``, the
        smooth surrogate, differentiable) or, as the reference,
        ``"optimiser"``; ``observed`` is then not allowed.

        Args:
            batch: ``B`` layouts of the scene structure this objective was made for.
            model: The human motion model (trajectory generator G_H).
            temperature: ``None`` for the exact objective (a step function of
                the layout, computed by :func:`exact_env_legibility`: its values
                carry no gradient); a positive τ for the smooth surrogate
                (:func:`smooth_env_legibility`), which gives the gradients.
            observed: Maps the planned optima ``ξ*`` to the trajectories the
                observer watches (``Q``, its heading and ``C(ξ_{S→Q})`` come
                from them; any number of waypoints), e.g. noisy human reaches
                (:func:`~legibml.legibility.sampled_prediction_accuracy`).
                ``C(ξ*_{S→G})`` and reachability stay the optima's. ``None``:
                the optima themselves.

        Returns:
            The objective and its breakdown. Unreachable goals have
            probability 0, and an unreachable true goal scores ``-penalty``.
        """
        if self.draws is not None:
            if observed is not None:
                raise ValueError("the expected objective watches its own draws: no observed trajectories")
            return expected_evaluation(self, batch, model, temperature, "expansion" if method is None else method)
        b = batch.size
        dtype = batch.dtype
        goals = batch.items[:, self.goal_items]  # (B, m, 2)
        m = goals.shape[1]
        starts = batch.start[:, None]
        if self.uses_previous_goal:
            starts = torch.cat([starts, goals], 1)  # (B, 1 + m, 2)
        s = starts.shape[1]
        fractions = torch.tensor(self.fractions, dtype=dtype)
        f = len(self.fractions)
        paths = model.plan(batch, starts, goals)  # cost (B, S, m)
        watched = paths if observed is None else observed(paths)
        obs = model.observe(batch, watched, fractions)  # points (B, S, m, F, 2)
        d = obs.points.shape[-1]  # 3 for a reaching model, which plans above the table
        heading = None if obs.heading is None else obs.heading.reshape(b, s * m * f, d)
        needed = self._needed[:, :, None, :].expand(s, m, f, m).reshape(s * m * f, m)
        from_q = model.cost_to_go(batch, obs.points.reshape(b, s * m * f, d), goals, heading=heading,
                                  pairs=needed).reshape(b, s, m, f, m)
        # Only the (group, true goal) pairs that occur: axes (B, P, F, G').
        pk, pg = self._pair_group, self._pair_goal
        n_pairs = len(pk)
        sp = self._start_index[pk]
        pair = sp * m + pg  # index into the (start, goal) axes flattened: index_select, not advanced indexing
        prefix = obs.cost.reshape(b, s * m, f).index_select(1, pair)  # (B, P, F)
        from_q = from_q.reshape(b, s * m, f, m).index_select(1, pair)  # (B, P, F, m)
        from_s = paths.cost.index_select(1, sp)  # (B, P, m)
        if temperature is None:  # the exact objective, a step function of the layout: values only
            post, leg = exact_env_legibility(prefix, from_q, from_s, self._valid[pk], pg, self.beta, self.penalty)
        else:
            valid = self._valid[pk][None, :, None, :].expand(b, n_pairs, f, m)
            post = goal_posterior(prefix, from_q, from_s[:, :, None, :].expand(b, n_pairs, f, m), valid, self.beta)
            true = pg.view(1, n_pairs, 1).expand(b, n_pairs, f)
            leg = smooth_env_legibility(post, true, valid, self.penalty, temperature)
            true_ok = from_s.gather(2, pg.view(1, n_pairs, 1).expand(b, n_pairs, 1)).isfinite()  # (B, P, 1)
            leg = torch.where(true_ok, leg, torch.full_like(leg, -self.penalty))
        per_group = leg.new_zeros((b, len(self.groups))).index_add(1, pk, leg.sum(-1))  # (B, K)
        objective = (per_group * self._weight.to(dtype)).sum(-1)
        k = len(self.groups)
        slots = pk * m + pg
        full_post = post.new_zeros((b, k * m, f, m)).index_copy_(1, slots, post).reshape(b, k, m, f, m)
        full_leg = leg.new_zeros((b, k * m, f)).index_copy_(1, slots, leg).reshape(b, k, m, f)
        used = torch.zeros(s, dtype=torch.bool)
        used[self._start_index] = True
        reachable = paths.cost[:, used].isfinite().all(-1).all(-1)
        return Evaluation(objective, self.groups, full_post, full_leg, paths.cost.index_select(1, self._start_index),
                          reachable)
