"""Goal-prediction accuracy of layouts: how often the posterior's argmax is the subtask being done.

The objective (Tung et al. 2023, eq. 4) scores every valid goal of every step. A
prediction study instead watches people doing the task: every step of every
valid ordering ``T'`` has exactly one true goal, the subtask done at that
step. :func:`prediction_accuracy` counts over those (ordering, step) pairs:
for each state group it weights true goal ``g`` by the number of valid
orderings whose step from one of the group's states does ``g``
(:func:`true_goal_weights`); the weights of a group's goals sum to the
group's ``weight`` and all weights to ``m × (number of valid orderings)``.
The prediction at a step is Dragan's posterior over that step's 𝒢 after
observing the model's trajectory to the true goal up to each fraction.

Observing the model's own optima ``ξ*`` makes the accuracy trivial: the
true goal's excess cost is zero and no rival's is negative, so the true
goal is (but for ties) always the argmax. :func:`sampled_prediction_accuracy`
observes noisy reaches instead: each planned optimum plus a smooth random
bump that keeps its end points (:func:`noisy_paths`, the perturbations of
:func:`legibml.human.smooth_perturbations`), at an amplitude measured on
recorded trajectories (:func:`legibml.evaluation.trajectory_spread`), and
averages the accuracy over the samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from legibml.human import HumanModel, PlannedTrajectories, noisy_paths
from legibml.legibility.objective import Evaluation, StateGroup, TaskObjective
from legibml.legibility.posterior import _others_max
from legibml.scene import SceneBatch
from legibml.task import Task


@dataclass(frozen=True)
class PredictionAccuracy:
    """Goal-prediction figures of a batch of layouts, per fraction observed.

    Attributes:
        accuracy: ``(B, F)`` fraction of the (valid ordering, step) pairs at
            which the true goal is the strict argmax of the posterior over 𝒢:
            its probability exceeds every other valid goal's and 0 (ties and
            unreachable true goals count as wrong), in ``[0, 1]``.
        p_true: ``(B, F)`` mean posterior probability of the true goal over
            the same pairs (0 for an unreachable true goal).
    """

    accuracy: Tensor
    p_true: Tensor


def true_goal_weights(task: Task, groups: Sequence[StateGroup]) -> Tensor:
    """Number of (valid ordering, step) pairs at each state group with each true goal.

    A step from a state with completed set ``D`` does ``g`` in
    ``before(D) × completions(D ∪ {g})`` orderings, where ``before(D)`` is
    the number of orderings reaching that state: ``prefixes(D)`` when the
    group's start is the workspace start, and ``prefixes(D \\ {last})``
    (orderings of ``D`` ending with ``last``) when the group starts from the
    previously reached subtask ``last``. A group sums this over its states.

    Args:
        task: The task the groups were built from.
        groups: ``K`` state groups (:attr:`TaskObjective.groups`).

    Returns:
        ``(K, m)`` float64 weights, zero outside each group's 𝒢; row ``k``
        sums to ``groups[k].weight``.
    """
    out = torch.zeros((len(groups), task.size), dtype=torch.float64)
    for k, group in enumerate(groups):
        for done in group.done:
            before = task.prefixes(done if group.start < 0 else done & ~(1 << group.start))
            for g in group.valid:
                out[k, g] += before * task.completions(done | (1 << g))
    return out


def prediction_accuracy(evaluation: Evaluation, task: Task) -> PredictionAccuracy:
    """Goal-prediction accuracy and mean P(true goal) of each layout at each fraction.

    Args:
        evaluation: From :meth:`TaskObjective.evaluate` (its fractions are
            the ``F`` axis; use the exact objective, ``temperature=None``).
        task: The objective's task (:attr:`TaskObjective.task`).

    Returns:
        ``(B, F)`` accuracy and mean probability of the true goal, each
        weighted by :func:`true_goal_weights` (one count per step of every
        valid ordering).
    """
    post = evaluation.posterior  # (B, K, g_true, F, G')
    b, k, m, f, _ = post.shape
    groups = evaluation.groups
    weights = true_goal_weights(task, groups).to(post.dtype)  # (K, m)
    valid = torch.zeros((k, m), dtype=torch.bool)
    for i, group in enumerate(groups):
        valid[i, list(group.valid)] = True
    true = torch.arange(m).view(1, 1, m, 1).expand(b, k, m, f)
    p_true, p_rival = _others_max(post, true, valid[None, :, None, None, :].expand_as(post))
    reachable = evaluation.group_cost.isfinite()[..., None]  # (B, K, m, 1)
    p_true = torch.where(reachable, p_true, torch.zeros_like(p_true))
    if evaluation.correct is not None:  # the expected objective: the share of its draws predicted right
        correct = torch.where(reachable, evaluation.correct, torch.zeros_like(evaluation.correct))
    else:
        correct = (reachable & (p_true > p_rival)).to(post.dtype)
    w = weights[None, :, :, None]
    total = weights.sum()
    return PredictionAccuracy((correct * w).sum((1, 2)) / total, (p_true * w).sum((1, 2)) / total)


def sampled_prediction_accuracy(
    objective: TaskObjective,
    batch: SceneBatch,
    model: HumanModel,
    amplitude: float,
    samples: int,
    generator: torch.Generator,
    chunk: int = 16,
) -> PredictionAccuracy:
    """Goal-prediction accuracy and mean P(true goal) when watching noisy reaches.

    Every planned path (every state group's start to every true goal) is
    observed ``samples`` times with independent smooth noise of relative
    ``amplitude`` (:func:`noisy_paths`, checked against the layout's
    obstacles and bounds); the posterior scores the noisy ``Q`` and its
    heading with the model's costs, the prior term ``C(ξ*_{S→G})`` stays
    the optimum's. Figures are :func:`prediction_accuracy`'s, averaged over
    the samples. Sample ``i`` draws from its own generator, seeded from
    ``generator``, so the result depends on the seed but not on ``chunk``.
    With ``amplitude = 0`` it equals :func:`prediction_accuracy` of
    :meth:`TaskObjective.evaluate` (up to rounding).

    Args:
        objective: The objective whose fractions and state groups are scored.
        batch: ``B`` layouts.
        model: The human model (planner, observer and posterior costs).
        amplitude: Relative noise amplitude.
        samples: Noisy trajectories per planned path.
        generator: Seeded torch generator.
        chunk: Samples evaluated per call (memory).

    Returns:
        ``(B, F)`` accuracy and mean P(true goal).
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    if amplitude < 0:
        raise ValueError(f"amplitude must be >= 0, got {amplitude}")
    seeds = torch.randint(0, 2**62, (samples,), generator=generator).tolist()
    b = batch.size
    accuracy = p_true = None
    for first in range(0, samples, chunk):
        part = seeds[first:first + chunk]
        c = len(part)
        repeated = batch.repeat(c)

        def observed(paths: PlannedTrajectories, part: list[int] = part) -> PlannedTrajectories:
            # Rows i·B … (i + 1)·B − 1 of the repeated batch are sample i's copy of ``batch``.
            pieces = [
                noisy_paths(PlannedTrajectories(paths.cost[i * b:(i + 1) * b], paths.waypoints[i * b:(i + 1) * b]), amplitude,
                            torch.Generator().manual_seed(seed), batch).waypoints
                for i, seed in enumerate(part)
            ]
            return PlannedTrajectories(paths.cost, torch.cat(pieces))

        with torch.no_grad():
            result = prediction_accuracy(objective.evaluate(repeated, model, observed=observed), objective.task)
        acc = result.accuracy.reshape(c, b, -1).sum(0)
        pt = result.p_true.reshape(c, b, -1).sum(0)
        accuracy = acc if accuracy is None else accuracy + acc
        p_true = pt if p_true is None else p_true + pt
    assert accuracy is not None and p_true is not None
    return PredictionAccuracy(accuracy / samples, p_true / samples)

