"""A scene's score under a human model: what ``legibml score`` reports.

:func:`score_scene` resolves the model and its settings
(:func:`~legibml.human.resolve_human`), takes the scene's objective (with a
``[[schedule]]``, each task state in its own barriers), exact or expected
under the draws asked for, and returns the report as a JSON-compatible dict
with the setup it was scored with.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import torch

from legibml.errors import ConfigError
from legibml.human.arm import REACH_TOLERANCE
from legibml.legibility.accuracy import prediction_accuracy
from legibml.legibility.schedule_objective import ScheduleObjective

if TYPE_CHECKING:
    from legibml.human import HumanModel, HumanSetup
    from legibml.legibility.objective import TaskObjective
    from legibml.scene import Scene, SceneBatch


@dataclasses.dataclass(frozen=True)
class SceneScore:
    """A scored scene.

    Attributes:
        report: The ``score --json`` output (:func:`score_scene`'s keys).
        setup: The model and settings it was scored with.
    """

    report: dict[str, Any]
    setup: HumanSetup

    @property
    def objective(self) -> float:
        """The task objective."""
        return float(self.report["objective"])

    @property
    def out_of_domain(self) -> float:
        """The share of planned reaches outside the model's training domain."""
        return float(self.report["out_of_domain"])

    @property
    def out_of_reach(self) -> dict[str, float]:
        """Goal item to the metres by which the seated person's arm falls short of it, for those it does not
        reach (empty for a model without an arm)."""
        return dict(self.report["out_of_reach"])


def score_scene(
    scene: Scene, model: str | Path | HumanModel | None = None, *, beta: float | None = None,
    clearance: float | None = None, spread: float | None = None,
    objective: Literal["exact", "expected"] | None = None, draws: int | None = None, draw_seed: int | None = None,
    model_iterations: int | None = None,
) -> SceneScore:
    """Score a scene under a human model.

    The report's keys: ``objective`` (the task objective, Tung et al.'s eq. 4,
    or its expectation over the model's drawn trajectories), ``ceiling`` (the
    most it can be), ``objective_kind`` (``kind``: ``"exact"`` or
    ``"expected"``, the ``draws`` and ``draw_seed``), ``prediction_accuracy``
    (per fraction, the share of (valid ordering, human step) pairs whose true
    goal is the posterior's strict argmax, on the same draws), ``orderings``,
    ``schedule`` (the number of ``[[schedule]]`` entries; 0: static
    barriers), ``reachable``, ``model``, ``settings`` (β, the clearance and
    the spread with where each came from, the penalty, fractions and start
    mode), ``out_of_domain`` (the share of planned reaches outside the
    model's training domain), ``out_of_reach`` (each goal item the seated
    person's arm does not reach, beyond
    :data:`~legibml.human.REACH_TOLERANCE`, with the metres it falls short;
    empty for a model without an arm) and ``states``: one entry per group of task
    states sharing a start and valid goals (and, with a ``[[schedule]]``, the
    barriers shown), with its weight (the number of ordering steps it stands
    for) and, for each valid true goal and fraction, the posterior over the
    valid goals, the margin and EnvLegibility.

    Args:
        scene: The scene.
        model: A model, its name or ``.pt`` path; ``None``: the scene's ``[human] model``.
        beta: β instead of the model's or the scene's.
        clearance: Metres by which obstacles are inflated, instead of the model's or the scene's.
        spread: The draws' scale ``κ`` instead of the model's card's.
        objective: ``"exact"`` or ``"expected"`` instead of the scene's ``[legibility] objective``.
        draws: Draws of the expected objective instead of the scene's (implies ``"expected"``).
        draw_seed: Their seed instead of the scene's (implies ``"expected"``).
        model_iterations: A trained model's optimiser iterations.

    Raises:
        ConfigError: The expected objective with a model that draws no trajectories.
        ValueError: A bad β, clearance or spread.
    """
    from legibml.human import LearnedModel, resolve_human

    setup = resolve_human(scene, model, beta, clearance, spread)
    human = setup.model
    if model_iterations is not None and isinstance(human, LearnedModel):
        human.iterations = model_iterations
    schedule, batches = ScheduleObjective.from_scene(scene, setup.beta)
    if objective == "exact":
        schedule = schedule.with_draws(None)
    elif objective == "expected" or draws is not None or draw_seed is not None:
        leg = scene.spec.legibility
        schedule = schedule.with_draws(draws if draws is not None else leg.draws,
                                       draw_seed if draw_seed is not None else leg.draw_seed)
    task_objective = schedule.objective
    if task_objective.expected and human.spread is None:
        raise ConfigError(scene.source, "legibility.objective", f"the expected objective needs a model that draws "
                          f"trajectories; the {human.name} model does not")
    with torch.no_grad():
        evaluation = schedule.evaluate(batches, human)
    outside = max(float(task_objective.outside_domain(batch, human)[0]) for batch in batches)
    short = _out_of_reach(scene, batches[0], human, task_objective)
    states = evaluation.breakdown(scene.task.subtasks, task_objective.fractions)
    leg = scene.spec.legibility
    accuracy = prediction_accuracy(evaluation, task_objective.task).accuracy[0]
    report = {
        "scene": scene.source,
        "objective": float(evaluation.objective[0]),
        "ceiling": task_objective.ceiling,
        "objective_kind": {"kind": "expected" if task_objective.expected else "exact", "draws": task_objective.draws,
                           "draw_seed": task_objective.draw_seed if task_objective.expected else None},
        "prediction_accuracy": [{"fraction": float(f), "accuracy": float(a)}
                                for f, a in zip(task_objective.fractions, accuracy)],
        "orderings": scene.task.count_orderings(),
        "reachable": bool(evaluation.reachable[0]),
        "model": repr(human),
        "out_of_domain": outside,
        "out_of_reach": short,
        "settings": {
            "beta": setup.beta,
            "beta_from": setup.origin["beta"],
            "clearance": setup.clearance,
            "clearance_from": setup.origin["clearance"],
            "spread": setup.spread,
            "spread_from": setup.origin["spread"],
            "penalty": leg.penalty,
            "fractions": list(leg.fractions),
            "start_mode": task_objective.start_mode.value,
        },
        "schedule": len(scene.schedule),
        "states": states,
    }
    return SceneScore(report, setup)


def _out_of_reach(scene: Scene, batch: SceneBatch, model: HumanModel, objective: TaskObjective) -> dict[str, float]:
    """Goal item id to the metres the seated person's arm falls short of it, for those beyond the tolerance
    (``batch``: the scene's layout; its barriers do not matter)."""
    shortfall = objective.reach_shortfall(batch, model)
    if shortfall is None:
        return {}
    ids = [scene.item_ids[i] for i in objective.goal_items]
    return {name: float(m) for name, m in zip(ids, shortfall[0].tolist()) if m > REACH_TOLERANCE}
