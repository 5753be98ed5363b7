"""Goal-prediction accuracy of layouts: how often the posterior's argmax is the subtask being done.

The objective (seed, eq. 4) scores every valid goal of every step. A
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
:func:`legibml.training.smooth_perturbations`), at an amplitude measured on
recorded trajectories (:func:`legibml.evaluation.trajectory_spread`), and
averages the accuracy over the samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from legibml.geometry import (
    points_at_arc_length,
    polygon_edges,
    safe_norm,
    segments_intersect,
)
from legibml.human import HumanModel, Paths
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
    start = torch.tensor([group.start + 1 for group in groups])  # 0: the workspace start
    true = torch.arange(m).view(1, 1, m, 1).expand(b, k, m, f)
    p_true, p_rival = _others_max(post, true, valid[None, :, None, None, :].expand_as(post))
    reachable = evaluation.paths_cost[:, start].isfinite()[..., None]  # (B, K, m, 1)
    p_true = torch.where(reachable, p_true, torch.zeros_like(p_true))
    correct = (reachable & (p_true > p_rival)).to(post.dtype)
    w = weights[None, :, :, None]
    total = weights.sum()
    return PredictionAccuracy((correct * w).sum((1, 2)) / total, (p_true * w).sum((1, 2)) / total)


def densify(waypoints: Tensor, extra: int) -> tuple[Tensor, Tensor]:
    """Polylines with ``extra`` points added at equal arc lengths, every original vertex kept.

    The curve is unchanged (corners included), so the points of a shortest
    path's few corners become a dense polyline that a smooth bump can bend.

    Args:
        waypoints: ``(..., L, D)`` (trailing repeats allowed).
        extra: Number of points to add (``>= 2``).

    Returns:
        ``(points, tau)``: ``(..., L + extra, D)`` points in order along the
        curve and ``(..., L + extra)`` their fractions of its arc length
        (0 for a polyline of zero length).
    """
    seg = safe_norm(waypoints[..., 1:, :] - waypoints[..., :-1, :])
    cum = torch.cat([torch.zeros_like(seg[..., :1]), torch.cumsum(seg, -1)], -1)  # (..., L)
    uniform, arc = points_at_arc_length(waypoints, torch.linspace(0.0, 1.0, extra, dtype=waypoints.dtype))
    points = torch.cat([waypoints, uniform], -2)
    where = torch.cat([cum, arc], -1)
    order = torch.argsort(where, dim=-1, stable=True)
    points = torch.gather(points, -2, order[..., None].expand_as(points))
    total = cum[..., -1:]
    tau = torch.where(total > 0, torch.gather(where, -1, order) / total.clamp(min=1e-300), torch.zeros_like(where))
    return points, tau.clamp(0.0, 1.0)


def leaves_free_space(batch: SceneBatch, waypoints: Tensor) -> Tensor:
    """Whether planar trajectories cross an obstacle's edge or leave the workspace.

    Obstacles are the batch's static and (merged) virtual obstacles, not
    inflated (shrunk by 1 µm, so that paths along an edge do not count);
    only the first two coordinates count (a reach's height is ignored).

    Args:
        batch: ``B`` layouts.
        waypoints: ``(B, P, T, L, D)`` trajectories.

    Returns:
        ``(B, P, T)`` booleans.
    """
    xy = waypoints[..., :2]
    lo, hi = batch.bounds[:, 0], batch.bounds[:, 1]
    outside = ((xy < lo[:, None, None, None]) | (xy > hi[:, None, None, None])).any(-1).any(-1)
    polygons = batch.polygons().offset(-1e-6)
    if not polygons.mask.any():
        return outside
    a, b = polygon_edges(polygons.vertices, polygons.mask)  # (B, O, V, 2)
    shape = (a.shape[0], 1, 1, 1, a.shape[1] * a.shape[2], 2)
    a, b = a.reshape(shape), b.reshape(shape)
    mask = polygons.mask.reshape(shape[0], 1, 1, 1, -1)
    p, q = xy[..., :-1, None, :], xy[..., 1:, None, :]  # (B, P, T, L - 1, 1, 2)
    crosses = (segments_intersect(p, q, a, b) & mask).any(-1).any(-1)
    return outside | crosses


def noisy_paths(
    paths: Paths,
    amplitude: float,
    generator: torch.Generator,
    batch: SceneBatch | None = None,
    extra: int = 32,
    retries: int = 8,
) -> Paths:
    """Planned trajectories with smooth random noise that keeps their end points.

    Each path is densified (:func:`densify`) and bent by
    :func:`~legibml.training.smooth_perturbations` at the fixed relative
    ``amplitude``, its bump evaluated at each point's fraction of arc length.
    With a ``batch``, a noisy path that crosses an obstacle or leaves the
    workspace (:func:`leaves_free_space`) is redrawn up to ``retries``
    times and then left as planned (the noise near barriers is thereby a
    little smaller than ``amplitude``). Unreachable paths stay as they are.

    Args:
        paths: From :meth:`HumanModel.plan`, ``(B, P, T, L, D)`` waypoints.
        amplitude: Relative amplitude (units of :func:`smooth_perturbations`).
        generator: Seeded torch generator; the draws consume it.
        batch: The layouts, for the free-space check; ``None`` skips it.
        extra: Points added to each path before bending it.
        retries: Redraws of a path that leaves free space.

    Returns:
        Paths with the same costs and ``(B, P, T, L + extra, D)`` waypoints.
    """
    # Imported here: legibml.training imports legibml.evaluation, which imports this package.
    from legibml.training.ioc import smooth_perturbations

    dense, tau = densify(paths.waypoints, extra)
    shape = dense.shape
    flat, flat_tau = dense.reshape(-1, *shape[-2:]), tau.reshape(-1, shape[-2])

    def draw() -> Tensor:
        return smooth_perturbations(flat, 1, (amplitude, amplitude), generator, tau=flat_tau)[:, 0].reshape(shape)

    out = draw()
    if batch is not None and amplitude > 0:
        bad = leaves_free_space(batch, out)
        for _ in range(retries):
            if not bad.any():
                break
            out = torch.where(bad[..., None, None], draw(), out)
            bad = bad & leaves_free_space(batch, out)
        out = torch.where(bad[..., None, None], dense, out)
    out = torch.where(paths.reachable[..., None, None], out, dense)
    return Paths(paths.cost, out)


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

        def observed(paths: Paths, part: list[int] = part) -> Paths:
            # Rows i·B … (i + 1)·B − 1 of the repeated batch are sample i's copy of ``batch``.
            pieces = [
                noisy_paths(Paths(paths.cost[i * b:(i + 1) * b], paths.waypoints[i * b:(i + 1) * b]), amplitude,
                            torch.Generator().manual_seed(seed), batch).waypoints
                for i, seed in enumerate(part)
            ]
            return Paths(paths.cost, torch.cat(pieces))

        with torch.no_grad():
            result = prediction_accuracy(objective.evaluate(repeated, model, observed=observed), objective.task)
        acc = result.accuracy.reshape(c, b, -1).sum(0)
        pt = result.p_true.reshape(c, b, -1).sum(0)
        accuracy = acc if accuracy is None else accuracy + acc
        p_true = pt if p_true is None else p_true + pt
    assert accuracy is not None and p_true is not None
    return PredictionAccuracy(accuracy / samples, p_true / samples)

