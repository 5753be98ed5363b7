"""Searching a schedule: one barrier set per task state (``[layout] barriers_per_state = true``).

A state's barriers change only that state's terms of the objective
(docs/architecture.md, idea 9), so once the items are placed the search
over a schedule splits into one small search per task state. The job
(:func:`legibml.search.run_search`) runs two phases:

1. **Static phase**: the search as without the option (items and one
   barrier set; the config's algorithm, archive and measures) on
   ``1 − state_share`` of the budget, in ``<output>/static/`` with its own
   outputs and checkpoint.
2. **Per-state phase**: with the static phase's best items fixed, for each
   set of completed subtasks whose terms barriers can change
   (:func:`searched_states`: a scored state with at least two valid goals),
   a CMA-ES search (:func:`search_state`: pyribs' evolution-strategy
   emitter on a one-cell archive) over the ``K`` barrier slots (positions,
   angles, switches) maximising that state's weighted terms. It scores the
   static best's barriers first, so no state ends below the static set,
   then the barriers of the static archive's next best elites (up to a
   batch of them, beside the fixed items: :func:`transplant`), and the
   strategy starts from the best of those. States with one valid goal (its
   posterior is 1 whatever the barriers), the finished task and, with
   turn-taking, the robot's turns keep the top-level barriers: the static
   best's.

**Budget** (:func:`static_budget`, :func:`state_evaluations`): the unit is
the layout scored, as for a static search. With ``[budget] evaluations =
N``, the static phase gets ``round((1 − share) N)`` and the states the rest;
with ``iterations = I``, the static phase runs ``round((1 − share) I)``
iterations and the states get what the remaining iterations would have cost
at the static phase's mean rate (approximate for algorithms whose first
iteration scores more, as MAP-Elites' initial layouts; give
``evaluations`` for an exact budget); with ``seconds``, each phase gets its
share of the time. The static barriers' score of every state is taken
first (one layout per state, :func:`static_terms`); then each state in turn
gets the share of the per-state phase's evaluations (and seconds) still
left that its gap to its ceiling (every term at its most, 1:
:func:`state_ceiling`) is of the gaps of the states still to search
(:func:`gap_share`), so what a state leaves goes to the later ones. It
searches in whole batches of about ``[algorithm] batch_size``
(:func:`state_batch`) while they fit in its share, and stops early once it
reaches its ceiling. So the job scores at most its budget, provided the
per-state phase has at least one evaluation per state (a seconds budget:
at least one batch per state).

**States and done-sets**: the objective's state groups (a start and a set
of valid goals) are made of task states, each a set of completed subtasks
(and, with ``start_mode = "previous-goal"``, the last one). An AR display
knows the completed set, so the unit of a schedule is that set: its search
maximises the terms of every state with that set, and its entry in
``[[schedule]]`` lists it as ``done``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from ribs.archives import GridArchive
from ribs.emitters import EvolutionStrategyEmitter
from ribs.schedulers import Scheduler

from legibml.human import HumanModel
from legibml.legibility import TaskObjective
from legibml.scene import Scene, done_names
from legibml.search.config import AlgorithmSpec, BudgetSpec, LayoutSpec
from legibml.search.encoding import LayoutEncoding
from legibml.search.problem import LayoutProblem

#: A state's search stops once its best is within this share of the most its terms can score.
SATURATED = 1e-4


@dataclass(frozen=True)
class StateResult:
    """The outcome of one state's barrier search.

    Attributes:
        done: The set of completed subtasks searched (bitmask).
        solution: ``(4 K,)`` the best solution vector of :func:`state_encoding`.
        objective: The state's weighted terms with those barriers.
        static_objective: The same terms with the static best's barriers.
        evaluations: Layouts scored.
        seconds: Wall-clock seconds of the search.
    """

    done: int
    solution: np.ndarray
    objective: float
    static_objective: float
    evaluations: int
    seconds: float

    def to_state(self) -> dict[str, Any]:
        """Plain values and tensors, as a checkpoint holds them."""
        return {"done": self.done, "solution": torch.as_tensor(self.solution), "objective": self.objective,
                "static_objective": self.static_objective, "evaluations": self.evaluations, "seconds": self.seconds}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> StateResult:
        """The inverse of :meth:`to_state`."""
        return cls(int(state["done"]), state["solution"].numpy(), float(state["objective"]),
                   float(state["static_objective"]), int(state["evaluations"]), float(state["seconds"]))


def searched_states(objective: TaskObjective) -> list[int]:
    """The sets of completed subtasks whose barriers can change the objective, in the task's order.

    A set is searched when some scored state with it has at least two valid
    goals (with one, the posterior is 1 whatever the barriers).
    """
    sets = {done for group in objective.groups if len(group.valid) >= 2 for done in group.done}
    return [done for done in objective.task.down_sets() if done in sets]


def static_budget(budget: BudgetSpec, share: float) -> BudgetSpec:
    """The static phase's budget: ``1 − share`` of each limit (whole iterations and evaluations, at least 1)."""
    def part(value: float | None) -> int | None:
        return None if value is None else max(1, round((1 - share) * value))

    return BudgetSpec(iterations=part(budget.iterations), evaluations=part(budget.evaluations),
                      seconds=None if budget.seconds is None else (1 - share) * budget.seconds)


def state_evaluations(budget: BudgetSpec, static_evaluations: int, static_iterations: int) -> int | None:
    """The evaluations left to the per-state phase, or ``None`` when only time limits the search.

    Args:
        budget: The whole job's budget.
        static_evaluations: Layouts the static phase scored.
        static_iterations: Iterations it ran.

    Returns:
        The budget's evaluations (an ``evaluations`` limit, or the
        ``iterations`` at the static phase's evaluations per iteration, the
        smaller when both are given) less the static phase's.
    """
    totals = []
    if budget.evaluations is not None:
        totals.append(budget.evaluations)
    if budget.iterations is not None:
        totals.append(round(static_evaluations * budget.iterations / max(static_iterations, 1)))
    if not totals:
        return None
    return max(0, min(totals) - static_evaluations)


def state_encoding(scene: Scene, layout: LayoutSpec) -> LayoutEncoding:
    """The barrier-only encoding of a state's search: ``K`` slots, the scene's items fixed, its barriers first."""
    return LayoutEncoding(scene, barriers=layout.barriers, barrier_size=layout.barrier_size, move_items=False)


def search_state(
    scene: Scene,
    model: HumanModel,
    beta: float | None,
    done: int,
    layout: LayoutSpec,
    algorithm: AlgorithmSpec,
    evaluations: int | None,
    seconds: float | None,
    seed: int,
    stop: Callable[[], bool] = lambda: False,
    chunk_size: int | None = None,
    static_objective: float | None = None,
    starts: np.ndarray | None = None,
) -> StateResult:
    """CMA-ES over one state's barriers, the items fixed, from the best of the scene's own and ``starts``.

    Args:
        scene: The layout (its items stay; its barriers are the start).
        model: The human model.
        beta: The posterior's rationality (``None``: the scene's).
        done: The set of completed subtasks (bitmask) whose terms are maximised.
        layout: The barrier slots and size.
        algorithm: ``sigma0`` and ``batch_size`` of the evolution strategy,
            and the constraint weight.
        evaluations: Layouts to score at most (the scene's barriers, then
            whole batches of :func:`state_batch`); ``None``: no limit.
        seconds: Wall-clock limit, checked between batches (at least one
            batch); ``None``: none.
        seed: Random seed of the strategy.
        stop: Called between batches; ``True`` stops with ``KeyboardInterrupt``.
        chunk_size: Layouts per tensor computation (``None``: a batch at once).
        static_objective: The state's terms with the scene's own barriers,
            when :func:`static_terms` scored them already (counted as one of
            the ``evaluations``); ``None``: scored here first.
        starts: ``(S, 4 K)`` other barrier sets to score next (e.g. the
            static phase's other elites, :func:`transplant`), as many as
            the evaluations allow; the strategy starts from the best so far.

    Returns:
        The best barriers found for the state and their score. The search
        stops early once every term of the state is within
        :data:`SATURATED` of its most, 1.

    Raises:
        KeyboardInterrupt: ``stop()`` returned ``True``.
    """
    started = time.perf_counter()
    encoding = state_encoding(scene, layout)
    objective = TaskObjective.from_scene(scene, beta).for_states([done])
    problem = LayoutProblem(scene, model, encoding, [], algorithm.temperature, algorithm.constraint_weight,
                            chunk_size, beta, objective, domain=layout.domain, reach=layout.reach)
    archive = GridArchive(solution_dim=encoding.solution_dim, dims=[1], ranges=[(-1.0, 1.0)], learning_rate=1.0,
                          threshold_min=problem.floor, qd_score_offset=problem.floor, seed=seed)
    first = _seed(archive, problem, encoding.encode(scene), static_objective, starts, evaluations)
    scored_first = problem.evaluations
    batch = state_batch(algorithm.batch_size, None if evaluations is None else evaluations - problem.evaluations + 1)
    best = archive.best_elite
    assert best is not None  # the scene's own barriers are feasible and in the archive
    # Restart (from the one elite) only once the strategy has converged: with one cell most generations add
    # nothing, and pyribs' default rule would restart after each of them, before the step size adapts.
    emitter = EvolutionStrategyEmitter(archive, x0=np.asarray(best["solution"], dtype=np.float64),
                                       sigma0=algorithm.sigma0, ranker="obj", batch_size=batch, seed=seed,
                                       restart_rule="basic")
    scheduler = Scheduler(archive, [emitter])
    ceiling = state_ceiling(objective)
    while not top_reached(archive, ceiling):
        if evaluations is not None and problem.evaluations + batch > evaluations:
            break
        if problem.evaluations > scored_first and seconds is not None and time.perf_counter() - started >= seconds:
            break
        if stop():
            raise KeyboardInterrupt("stopped during a state's search")
        solutions = scheduler.ask()
        values, _, _ = problem.values(solutions)
        scheduler.tell(values, np.zeros((len(solutions), 1)))
    best = archive.best_elite
    assert best is not None  # the scene's own barriers are feasible and in the archive
    return StateResult(done, np.asarray(best["solution"], dtype=np.float64), float(best["objective"]), first,
                       problem.evaluations, time.perf_counter() - started)


def _seed(archive: GridArchive, problem: LayoutProblem, x0: np.ndarray, static_objective: float | None,
          starts: np.ndarray | None, evaluations: int | None) -> float:
    """Put the scene's own barriers ``x0`` (scored as ``static_objective`` when given) and as many of ``starts``
    as the evaluations allow into a state's archive; returns the scene's own barriers' value."""
    if static_objective is None:
        first = float(problem.values(x0[None])[0][0])
    else:
        first = static_objective
        problem.evaluations += 1
    archive.add(x0[None], [first], np.zeros((1, 1)))
    if starts is not None and len(starts):
        room = len(starts) if evaluations is None else max(0, evaluations - problem.evaluations)
        if room:
            values, _, _ = problem.values(starts[:room])
            archive.add(starts[:room], values, np.zeros((len(values), 1)))
    return first


def top_reached(archive: GridArchive, ceiling: float) -> bool:
    """Whether an archive's best is within :data:`SATURATED` of ``ceiling``."""
    top = archive.stats.obj_max
    return top is not None and float(top) >= ceiling * (1 - SATURATED)


def transplant(encoding: LayoutEncoding, solutions: np.ndarray, scene: Scene, layout: LayoutSpec) -> np.ndarray:
    """Barrier sets of another encoding's solutions, as solutions of a state's search in ``scene``.

    Args:
        encoding: The static phase's encoding.
        solutions: ``(S, n)`` its solutions (e.g. its archive's elites).
        scene: The state's layout, whose items replace the solutions' own.
        layout: The barrier slots.

    Returns:
        ``(S, 4 K)`` solutions of :func:`state_encoding`: the same barriers
        (places, angles, which are shown) beside ``scene``'s items.
    """
    with torch.no_grad():
        batch = encoding.decode(torch.as_tensor(np.asarray(solutions, dtype=np.float64)))
        items = scene.to_batch().items.expand(batch.size, -1, -1)
        return state_encoding(scene, layout).encode(batch.replace(items=items))


def state_ceiling(objective: TaskObjective) -> float:
    """The most an objective's terms can score: EnvLegibility is at most 1 per (state, goal, fraction)."""
    return float(sum(g.weight * len(g.valid) for g in objective.groups) * len(objective.fractions))


def static_terms(scene: Scene, model: HumanModel, beta: float | None, states: Sequence[int]) -> list[float]:
    """Each state's terms of the objective with the scene's own barriers, one layout scored per state.

    Args:
        scene: The layout.
        model: The human model.
        beta: The posterior's rationality (``None``: the scene's).
        states: Sets of completed subtasks (bitmasks).
    """
    whole = TaskObjective.from_scene(scene, beta)
    batch = scene.to_batch()
    with torch.no_grad():
        return [float(whole.for_states([done])(batch, model)[0]) for done in states]


def state_batch(batch_size: int, evaluations: int | None) -> int:
    """The batch of a state's search: about ``batch_size`` (at least 2), so that whole batches use its evaluations.

    Args:
        batch_size: ``[algorithm] batch_size``.
        evaluations: The state's evaluations, one of them the static barriers'
            (``None``: no limit, ``batch_size``).
    """
    if evaluations is None:
        return batch_size
    generations = max(1, round((evaluations - 1) / batch_size))
    return max(2, (evaluations - 1) // generations)


def state_seed(seed: int, done: int) -> int:
    """The seed of one state's search: from the job's seed and the state, so resuming repeats it."""
    return int(np.random.SeedSequence([seed, done]).generate_state(1)[0])


def schedule_scene(scene: Scene, layout: LayoutSpec, results: Sequence[StateResult]) -> Scene:
    """The scene with a ``[[schedule]]`` entry per searched state, validated.

    Args:
        scene: The static best (items, and the top-level barriers every other state shows).
        layout: The barrier slots searched.
        results: The states' searches.

    Raises:
        ConfigError: A state's barriers break the search's constraints (not
            expected: every archived solution is feasible).
    """
    encoding = state_encoding(scene, layout)
    data = scene.to_dict()
    data["schedule"] = [{"done": done_names(scene, r.done),
                         "barriers": encoding.to_scene(r.solution).to_dict()["barriers"]}
                        for r in results]
    name = scene.spec.workspace.name
    if name:
        data["workspace"]["name"] = f"{name}, barriers per task state"
    return Scene.from_dict(data, source=scene.source)


def gap_share(gaps: Sequence[float]) -> float:
    """The first state's share of what the per-state phase has left: its gap over the states' still to search.

    Args:
        gaps: The ceiling less the static barriers' score of each state
            still to search, the first one first.

    Returns:
        ``gaps[0] / Σ gaps`` (an even share when every gap is 0).
    """
    total = sum(gaps)
    return gaps[0] / total if total > 0 else 1 / len(gaps)
