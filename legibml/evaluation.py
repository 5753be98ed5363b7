"""Goal prediction on recorded trajectories: accuracy, log-probability and Brier score.

For every trajectory of ``n`` samples and every fraction ``f``, the observer
sees the first ``k = ⌊f·(n−1) + 0.5⌋ + 1`` samples (at least 2): the
observed part ``ξ_{S→Q}`` runs from the first sample ``S`` to the ``k``-th
sample ``Q``. The human model gives Dragan's posterior over all the
dataset's goals (uniform prior),

    P(G | ξ_{S→Q}) ∝ exp(−β [C(ξ_{S→Q}) + C(ξ*_{Q→G}) − C(ξ*_{S→G})]),

and at each fraction the evaluation reports: accuracy (the true goal is the
strict argmax), the mean log-probability of the true goal, and the Brier
score ``Σ_G (P(G) − 1{G = true})²`` averaged over trajectories.

:func:`trajectory_spread` measures how far recorded trajectories stray from
the model's optima, in the relative amplitude of
:func:`legibml.human.smooth_perturbations`, for the noisy-reach
prediction accuracy (:func:`legibml.legibility.sampled_prediction_accuracy`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch

from legibml.datasets import TrajectoryDataset
from legibml.geometry import resample_polyline
from legibml.human import HumanModel, perturbation_amplitude
from legibml.legibility import goal_log_posterior
from legibml.scene import SceneBatch

#: The fractions observed by default (``legibml evaluate --fractions``).
DEFAULT_FRACTIONS = (0.1, 0.2, 0.3, 0.4, 0.6, 0.8)

#: Radians: the most a recorded heading is turned on by its ``lead`` (:func:`recorded_heading`), 20°.
LEAD_TURN_LIMIT = math.radians(20.0)

#: Equal-width confidence bins of the expected calibration error.
CALIBRATION_BINS = 10


def observed_samples(n: int, fraction: float) -> int:
    """Number of samples observed at ``fraction`` of a trajectory of ``n`` samples.

    ``⌊f·(n−1) + 0.5⌋ + 1``, at least 2 and at most ``n``.
    """
    return int(min(n, max(2, np.floor(fraction * (n - 1) + 0.5) + 1)))


@dataclass(frozen=True)
class FractionResult:
    """Goal-prediction figures at one fraction observed.

    Attributes:
        fraction: The fraction of each trajectory's samples observed.
        accuracy: Share of trajectories whose true goal is the strict argmax.
        mean_log_prob: Mean natural log-probability of the true goal
            (``-inf`` when some trajectory's true goal has probability 0).
        brier: Mean multi-class Brier score (0 is perfect, 2 the worst).
        ece: Expected calibration error of the most likely goal
            (:func:`expected_calibration_error`).
        impossible: Trajectories whose true goal has probability 0.
        moved: Observed points that broke a hard constraint of the model
            and were moved into its admissible region
            (:meth:`~legibml.human.HumanModel.admissible`).
    """

    fraction: float
    accuracy: float
    mean_log_prob: float
    brier: float
    ece: float
    impossible: int
    moved: int


def data_scene(dataset: TrajectoryDataset, margin: float = 1.0) -> SceneBatch:
    """The scene a dataset implies: its goals as items, its extent as bounds, no obstacles.

    The start is the mean start point of the trajectories (the hand rest,
    for reaching data).

    Args:
        dataset: Recorded trajectories with goal positions.
        margin: Metres added around the extent of the data.

    Returns:
        A batch of one layout; items are the goals' ``(x, y)`` in
        ``dataset.goal_ids`` order (on the table, for 3-D reaching data).
    """
    goals = dataset.goal_positions()[:, :2]
    points = np.concatenate([goals] + [t.positions[:, :2] for t in dataset])
    lo, hi = points.min(0) - margin, points.max(0) + margin
    rest = np.mean([t.positions[0, :2] for t in dataset], axis=0)
    return SceneBatch.free(torch.tensor(np.stack([lo, hi]))[None], torch.tensor(rest)[None],
                           torch.tensor(goals)[None])


def recorded_heading(t: np.ndarray, positions: np.ndarray, k: int, window: float, rest_speed: float,
                     lead: float = 0.0) -> np.ndarray:
    """Unit direction of recent motion at sample ``k - 1`` of a recording, or zeros when at rest.

    The heading is the direction from the sample ``window`` seconds back
    (at least one step) to sample ``k - 1``. With a ``lead``, a person who
    is turning is taken to keep turning: the heading is rotated on, in the
    plane of its turn, by the turn rate times ``lead`` (at most
    :data:`LEAD_TURN_LIMIT`). The turn rate is the angle from the heading
    one window earlier to this one, over the time between their ends; it is
    taken only when that earlier heading is itself motion after the first
    sample (the first step leaves rest, and its direction is no heading to
    turn from).

    Args:
        t: ``(n,)`` sample times, seconds.
        positions: ``(n, D)`` metres.
        k: Number of samples observed.
        window: Seconds of motion to average over (at least one step).
        rest_speed: m/s; slower average motion counts as at rest.
        lead: Seconds ahead the heading is extrapolated at its turn rate (0: none).

    Returns:
        ``(D,)``.
    """
    last = k - 1
    heading, first = _motion(t, positions, last, window, rest_speed)
    if lead <= 0 or not heading.any():
        return heading
    # The last sample at most one window before this one (to a nanosecond: samples a window apart count).
    before = min(int(t.searchsorted(t[last] - window + 1e-9, side="right")) - 1, last - 1)
    if before < 1:
        return heading
    earlier, start = _motion(t, positions, before, window, rest_speed)
    if start < 1 or not earlier.any():
        return heading
    along = float(earlier.dot(heading))
    away = heading * along - earlier  # in the plane of the turn, orthogonal to the heading, away from `earlier`
    norm = math.sqrt(away.dot(away))
    if norm < 1e-12:
        return heading
    turn = math.atan2(norm, along) / max(t[last] - t[before], 1e-9)
    angle = min(turn * lead, LEAD_TURN_LIMIT)
    return math.cos(angle) * heading + math.sin(angle) * away / norm


def _motion(t: np.ndarray, positions: np.ndarray, last: int, window: float,
            rest_speed: float) -> tuple[np.ndarray, int]:
    """Unit direction ``(D,)`` of the motion over ``window`` seconds to sample ``last`` (zeros at rest), and its first sample."""
    first = int(t.searchsorted(t[last] - window, side="left"))
    first = min(max(first, 0), last - 1)
    step = positions[last] - positions[first]
    dist = math.sqrt(step.dot(step))  # as np.linalg.norm computes it
    if dist < rest_speed * max(t[last] - t[first], 1e-9):
        return np.zeros_like(step), first
    return step / dist, first


@dataclass(frozen=True)
class GoalCosts:
    """The costs Dragan's posterior needs, for every trajectory, fraction and goal.

    Attributes:
        prefix: ``(N, F)`` cost ``C(ξ_{S→Q})`` of each observed part.
        from_q: ``(N, F, G)`` optimal cost-to-go from each ``Q`` to each goal.
        from_s: ``(N, F, G)`` optimal cost from each start to each goal.
        truth: ``(N,)`` index of each trajectory's true goal.
        moved: ``(N, F)`` whether the observed point ``Q`` broke a hard
            constraint and was moved (:meth:`~legibml.human.HumanModel.admissible`).
    """

    prefix: torch.Tensor
    from_q: torch.Tensor
    from_s: torch.Tensor
    truth: torch.Tensor
    moved: torch.Tensor

    @classmethod
    def concatenate(cls, parts: Sequence[GoalCosts]) -> GoalCosts:
        """The trajectories of several :class:`GoalCosts` (same fractions and goals), in order."""
        if not parts:
            raise ValueError("expected at least one GoalCosts to concatenate")
        return cls(*(torch.cat([getattr(p, name) for p in parts]) for name in
                     ("prefix", "from_q", "from_s", "truth", "moved")))

    def at(self, fractions: Sequence[int]) -> GoalCosts:
        """The costs at some of the fractions (by index), in that order."""
        index = torch.as_tensor(list(fractions), dtype=torch.long)
        return GoalCosts(self.prefix[:, index], self.from_q[:, index], self.from_s[:, index], self.truth,
                         self.moved[:, index])

    def log_posterior(self, beta: float) -> torch.Tensor:
        """``(N, F, G)`` log-posteriors at rationality ``beta``."""
        valid = torch.ones_like(self.from_q, dtype=torch.bool)
        return goal_log_posterior(self.prefix, self.from_q, self.from_s, valid, beta)


def goal_costs(
    dataset: TrajectoryDataset,
    model: HumanModel,
    fractions: Sequence[float],
    scene: SceneBatch | None = None,
) -> GoalCosts:
    """The model's costs for every trajectory, fraction observed and goal.

    The human is taken to be moving along the recent motion at the observed
    point ``Q`` (when the model uses headings; at rest where slower than the
    model's ``rest_speed``), and ``C(ξ*_{S→G})`` is the cost from the start
    at rest, as in the legibility objective.

    Args:
        dataset: Trajectories with known goals (``N`` of them, ``G`` goals).
        model: The human motion model.
        fractions: ``F`` fractions observed, in (0, 1].
        scene: The layout the trajectories move in; by default
            :func:`data_scene` (the goals as items, no obstacles), which for
            the shortest-path model is free space.
    """
    if len(dataset) == 0:
        raise ValueError(f"dataset {dataset.name!r} holds no trajectories")
    if any(not 0 < f <= 1 for f in fractions):
        raise ValueError(f"fractions must lie in (0, 1], got {list(fractions)}")
    scene = data_scene(dataset) if scene is None else scene
    goals = torch.as_tensor(dataset.goal_positions(), dtype=torch.float64)[None]  # (1, G, D)
    n, f, d = len(dataset), len(fractions), dataset.dim
    longest = max(len(t) for t in dataset)
    observed = np.zeros((n, f, longest, d))
    heading = np.zeros((n, f, d))
    for i, traj in enumerate(dataset):
        for j, frac in enumerate(fractions):
            k = observed_samples(len(traj), frac)
            observed[i, j, :k] = traj.positions[:k]
            observed[i, j, k:] = traj.positions[k - 1]  # pad by repeating Q
            if model.heading_window is not None:
                heading[i, j] = recorded_heading(traj.t, traj.positions, k, model.heading_window, model.rest_speed,
                                                 model.heading_lead)
    paths = torch.as_tensor(observed)
    starts = paths[:, 0, 0][None]  # (1, N, D)
    q, moved = model.admissible(paths[:, :, -1].reshape(1, -1, d))  # (1, N·F, D)
    with torch.no_grad():
        prefix = model.trajectory_cost(scene, paths.reshape(1, -1, longest, d)).reshape(n, f)
        from_q = model.cost_to_go(scene, q, goals, heading=torch.as_tensor(heading).reshape(1, -1, d)).reshape(n, f, -1)
        from_s = model.cost_to_go(scene, starts, goals)[0]  # (N, G)
    truth = torch.tensor([dataset.goal_ids.index(t.goal) for t in dataset])
    return GoalCosts(prefix, from_q, from_s[:, None, :].expand_as(from_q), truth, moved.reshape(n, f))


def goal_log_posteriors(
    dataset: TrajectoryDataset,
    model: HumanModel,
    fractions: Sequence[float],
    beta: float | None = None,
    scene: SceneBatch | None = None,
) -> torch.Tensor:
    """Log-posteriors over the dataset's goals for every trajectory and fraction.

    Args:
        dataset: Trajectories with known goals (``N`` of them, ``G`` goals).
        model: The human motion model.
        fractions: ``F`` fractions observed, in (0, 1].
        beta: Rationality, per unit of cost; ``None`` takes the model's.
        scene: The layout (see :func:`goal_costs`).

    Returns:
        ``(N, F, G)`` log-probabilities, goals in ``dataset.goal_ids`` order.
    """
    return goal_costs(dataset, model, fractions, scene).log_posterior(model.beta if beta is None else beta)


def score_costs(costs: GoalCosts, fractions: Sequence[float], beta: float) -> list[FractionResult]:
    """Accuracy, mean log-probability and Brier score of precomputed costs at rationality ``beta``."""
    return score_log_posteriors(costs.log_posterior(beta), costs.truth, fractions, costs.moved)


def score_log_posteriors(logp: torch.Tensor | np.ndarray, truth: torch.Tensor | np.ndarray, fractions: Sequence[float],
                         moved: torch.Tensor | None = None) -> list[FractionResult]:
    """Accuracy, mean log-probability, Brier score and ECE of log posteriors at each fraction.

    Args:
        logp: ``(N, F, G)`` log posteriors over the goals.
        truth: ``(N,)`` index of each trajectory's true goal.
        fractions: The ``F`` fractions observed.
        moved: ``(N, F)`` whether each observed point was moved into the
            model's admissible region (default none was).
    """
    logp = torch.as_tensor(logp, dtype=torch.float64)
    truth = torch.as_tensor(truth)
    outcomes = {k: torch.from_numpy(v) for k, v in
                prediction_outcomes(logp.detach().numpy(), truth.numpy()).items()}   # (N, F) each
    correct, true_logp, confidence = outcomes["correct"], outcomes["log_p"], outcomes["confidence"]
    onehot = torch.nn.functional.one_hot(truth, logp.shape[-1])[:, None, :]
    brier = ((logp.exp() - onehot.to(logp.dtype)) ** 2).sum(-1)
    moved = torch.zeros(logp.shape[:2], dtype=torch.bool) if moved is None else moved
    return [
        FractionResult(
            fraction=float(frac),
            accuracy=float(correct[:, j].double().mean()),
            mean_log_prob=float(true_logp[:, j].mean()),
            brier=float(brier[:, j].mean()),
            ece=expected_calibration_error(confidence[:, j], correct[:, j]),
            impossible=int(torch.isneginf(true_logp[:, j]).sum()),
            moved=int(moved[:, j].sum()),
        )
        for j, frac in enumerate(fractions)
    ]


def expected_calibration_error(confidence: torch.Tensor, correct: torch.Tensor, bins: int = CALIBRATION_BINS) -> float:
    """Expected calibration error of top-1 predictions.

    ``Σ_b (n_b / N) |accuracy_b − mean confidence_b|`` over ``bins``
    equal-width bins of the confidence on ``[0, 1]`` (the last bin closed).

    Args:
        confidence: ``(N,)`` probability of each prediction's most likely goal.
        correct: ``(N,)`` whether that goal is the true one.
        bins: Number of bins.

    Returns:
        The error, in ``[0, 1]``.
    """
    total = 0.0
    for b in reliability(confidence, correct, bins):
        total += b["count"] * abs(b["accuracy"] - b["confidence"])
    return total / max(int(confidence.numel()), 1)


def reliability(confidence: torch.Tensor, correct: torch.Tensor, bins: int = CALIBRATION_BINS) -> list[dict[str, float]]:
    """The reliability diagram's bins: ``{"lo", "hi", "count", "confidence", "accuracy"}`` for each non-empty bin."""
    index = (confidence * bins).long().clamp(0, bins - 1)
    out = []
    for b in range(bins):
        mask = index == b
        if mask.any():
            out.append({"lo": b / bins, "hi": (b + 1) / bins, "count": int(mask.sum()),
                        "confidence": float(confidence[mask].mean()), "accuracy": float(correct[mask].double().mean())})
    return out


def evaluate_goal_prediction(
    dataset: TrajectoryDataset,
    model: HumanModel,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    beta: float | None = None,
    scene: SceneBatch | None = None,
) -> list[FractionResult]:
    """Accuracy, mean log-probability and Brier score at each fraction observed.

    Args:
        dataset: Trajectories with known goals.
        model: The human motion model.
        fractions: Fractions observed.
        beta: Rationality, per unit of cost (irrelevant to accuracy for a
            length cost in free space); ``None`` takes the model's.
        scene: Optional layout with obstacles (see :func:`goal_log_posteriors`).

    Returns:
        One :class:`FractionResult` per fraction, in order.
    """
    costs = goal_costs(dataset, model, fractions, scene)
    return score_costs(costs, fractions, model.beta if beta is None else beta)


def fit_beta(costs: GoalCosts, bounds: tuple[float, float] = (1e-2, 1e4), iterations: int = 50) -> float:
    """The rationality β that maximises the mean log-probability of the true goals.

    Golden-section search over ``log β`` on precomputed costs (the mean
    log-likelihood of a softmax is concave in β for fixed costs, so it has
    one maximum). Fit it on a training split and evaluate on the held-out one.

    Args:
        costs: From :func:`goal_costs` on the training data.
        bounds: Search interval for β.
        iterations: Golden-section steps (each shrinks the interval by 0.618).

    Returns:
        β, per unit of cost.
    """
    index = costs.truth[:, None, None].expand(-1, costs.from_q.shape[1], 1)

    def score(log_beta: float) -> float:
        return float(costs.log_posterior(float(np.exp(log_beta))).gather(-1, index).mean())

    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    ratio = (np.sqrt(5) - 1) / 2
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fa, fb = score(a), score(b)
    for _ in range(iterations):
        if fa > fb:
            hi, b, fb = b, a, fa
            a = hi - ratio * (hi - lo)
            fa = score(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = score(b)
    return float(np.exp((lo + hi) / 2))


def results_to_json(results: Sequence[FractionResult]) -> list[dict[str, float | int | None]]:
    """The results as a list of plain dicts (the ``results`` of ``legibml evaluate --json``).

    A mean log-probability of ``-inf`` (some true goal impossible) becomes
    ``null``, since JSON has no infinities; ``impossible`` counts those trajectories.
    """
    return [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(r).items()}
            for r in results]


#: Bootstrap resamples of :func:`paired_bootstrap` by default (``legibml evaluate --resamples``).
BOOTSTRAP_RESAMPLES = 2000


@dataclass(frozen=True)
class PairedDifference:
    """Paired bootstrap intervals of one model's goal-prediction figures minus another's, on the same trajectories.

    Each interval is ``(lo, hi)``, the central ``level`` of the resampled
    differences (accuracy as a share, not in points).

    Attributes:
        accuracy: ``F`` intervals, one per fraction.
        mean_log_prob: ``F`` intervals; ``None`` where a true goal has
            probability 0 under either model (the difference is not finite).
        ece: ``F`` intervals of the per-fraction ECE.
        pooled_ece: The interval of the ECE pooled over the fractions.
        level: Central coverage of each interval.
        resamples: Bootstrap resamples.
        units: How many units were resampled (trajectories or blocks of them).
    """

    accuracy: list[tuple[float, float]]
    mean_log_prob: list[tuple[float, float] | None]
    ece: list[tuple[float, float]]
    pooled_ece: tuple[float, float]
    level: float
    resamples: int
    units: int


def resample_counts(blocks: np.ndarray, resamples: int, seed: int) -> np.ndarray:
    """How often each trajectory is drawn in each bootstrap resample of whole blocks: ``(R, N)``.

    Blocks are drawn with replacement, as many as there are, and a
    trajectory counts once for every draw of its block; with one block per
    trajectory this is the ordinary bootstrap of trajectories.

    Args:
        blocks: ``(N,)`` each trajectory's block (any labels).
        resamples: Bootstrap resamples ``R``.
        seed: Seed of the draw.
    """
    labels, inverse = np.unique(blocks, return_inverse=True)
    draws = np.random.default_rng(seed).integers(0, len(labels), size=(resamples, len(labels)))
    offset = np.arange(resamples)[:, None] * len(labels)
    counts = np.bincount((offset + draws).reshape(-1), minlength=resamples * len(labels))
    return counts.reshape(resamples, len(labels))[:, inverse]


def resampled_ece(confidence: np.ndarray, correct: np.ndarray, counts: np.ndarray,
                  bins: int = CALIBRATION_BINS) -> np.ndarray:
    """:func:`expected_calibration_error` of each bootstrap resample, pooled over fractions: ``(R,)``.

    Args:
        confidence: ``(N, F)`` probability of the most likely goal.
        correct: ``(N, F)`` whether it is the true one.
        counts: ``(R, N)`` how often each trajectory is drawn in each resample.
        bins: Equal-width confidence bins.
    """
    b = np.clip((confidence * bins).astype(np.int64), 0, bins - 1)                  # (N, F)
    gap = np.zeros((confidence.shape[0], bins))                                       # Σ_f (correct − confidence)
    np.add.at(gap, (np.arange(confidence.shape[0])[:, None].repeat(confidence.shape[1], 1), b),
              correct.astype(float) - confidence)
    return np.abs(counts @ gap).sum(1) / (counts.sum(1) * confidence.shape[1])


def prediction_outcomes(logp: np.ndarray, truth: np.ndarray) -> dict[str, np.ndarray]:
    """Each trajectory's prediction at each fraction, as :func:`score_costs` counts it.

    Args:
        logp: ``(N, F, G)`` log posteriors.
        truth: ``(N,)`` index of each trajectory's true goal.

    Returns:
        ``(N, F)`` arrays: ``correct`` (the true goal is the strict argmax),
        ``log_p`` (of the true goal) and ``confidence`` (probability of the
        most likely goal).
    """
    true = np.take_along_axis(logp, truth[:, None, None].repeat(logp.shape[1], 1), -1)[..., 0]
    rivals = np.where(np.eye(logp.shape[-1], dtype=bool)[truth][:, None, :], -np.inf, logp).max(-1)
    return {"correct": true > rivals, "log_p": true, "confidence": np.exp(logp).max(-1)}


def paired_bootstrap(first: np.ndarray | torch.Tensor, second: np.ndarray | torch.Tensor,
                     truth: np.ndarray | torch.Tensor, blocks: Sequence | np.ndarray | None = None,
                     resamples: int = BOOTSTRAP_RESAMPLES, level: float = 0.95, seed: int = 0) -> PairedDifference:
    """How far ``second``'s goal prediction is from ``first``'s: paired bootstrap intervals of ``second − first``.

    Both models' predictions of the same resampled trajectories are
    compared, so each interval is that of the difference, not of either
    figure. The units resampled are the trajectories, or whole blocks of
    them (people, sessions): trajectories of one person are not
    independent, so intervals over trajectories are if anything too narrow,
    and those over a few blocks only rough.

    Args:
        first: ``(N, F, G)`` log posteriors of the trajectories at ``F``
            fractions over ``G`` goals (:meth:`GoalCosts.log_posterior`).
        second: ``(N, F, G)`` the other model's, of the same trajectories.
        truth: ``(N,)`` index of each trajectory's true goal.
        blocks: ``(N,)`` each trajectory's block; by default each its own.
        resamples: Bootstrap resamples, at least 1.
        level: Central coverage of each interval, in ``(0, 1)``.
        seed: Seed of the resampling.

    Raises:
        ValueError: The predictions, truth or blocks are not of the same
            trajectories, or ``level`` or ``resamples`` is out of range.
    """
    a, b, truth = np.asarray(first, dtype=np.float64), np.asarray(second, dtype=np.float64), np.asarray(truth)
    n = truth.shape[0]
    blocks = np.arange(n) if blocks is None else np.asarray(blocks)
    if a.ndim != 3 or a.shape != b.shape or a.shape[0] != n or truth.ndim != 1 or blocks.shape != (n,):
        raise ValueError(f"predictions of different trajectories: {a.shape} and {b.shape}, truth {truth.shape}, "
                         f"blocks {blocks.shape} (expected (N, F, G) twice, (N,) and (N,))")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    if resamples < 1:
        raise ValueError(f"resamples must be at least 1, got {resamples}")
    counts = resample_counts(blocks, resamples, seed)
    weights = counts / counts.sum(1, keepdims=True)
    pa, pb = prediction_outcomes(a, truth), prediction_outcomes(b, truth)
    q = [(1.0 - level) / 2.0, (1.0 + level) / 2.0]

    def spans(values: np.ndarray) -> list[tuple[float, float]]:
        lo, hi = np.quantile(values, q, axis=0)
        return list(zip(np.atleast_1d(lo).tolist(), np.atleast_1d(hi).tolist()))

    accuracy = spans(weights @ (pb["correct"].astype(float) - pa["correct"].astype(float)))
    finite = np.isfinite(pa["log_p"]).all(0) & np.isfinite(pb["log_p"]).all(0)
    log_gap = np.where(finite, pb["log_p"] - np.where(finite, pa["log_p"], 0.0), 0.0)
    log_p = [span if ok else None for span, ok in zip(spans(weights @ log_gap), finite)]
    per_fraction = [resampled_ece(pb["confidence"][:, [j]], pb["correct"][:, [j]], counts)
                    - resampled_ece(pa["confidence"][:, [j]], pa["correct"][:, [j]], counts)
                    for j in range(a.shape[1])]
    pooled = (resampled_ece(pb["confidence"], pb["correct"], counts)
              - resampled_ece(pa["confidence"], pa["correct"], counts))
    (pooled_span,) = spans(pooled)
    return PairedDifference(accuracy, log_p, spans(np.stack(per_fraction, 1)), pooled_span, level, resamples,
                            len(np.unique(blocks)))


def outside_domain(dataset: TrajectoryDataset, model: HumanModel) -> np.ndarray:
    """``(N,)`` whether each recorded trajectory's start-to-goal pair lies outside the model's domain.

    The shoulder of a reaching model is placed relative to each
    trajectory's own start, as :meth:`~legibml.human.ModelDomain.of` does.
    """
    if model.domain is None or len(dataset) == 0:
        return np.zeros(len(dataset), dtype=bool)
    starts = torch.as_tensor(np.stack([t.positions[0] for t in dataset]))
    goals = torch.as_tensor(np.stack([dataset.goals[t.goal] for t in dataset]))
    offset = getattr(model, "shoulder_offset", None)
    shoulder = None if offset is None or dataset.dim != 3 else starts + torch.tensor(offset, dtype=starts.dtype)
    return model.domain.outside(starts, goals, shoulder).numpy()


@dataclass(frozen=True)
class TrajectorySpread:
    """How far recorded trajectories stray from the model's optima between the same end points.

    Attributes:
        rms: RMS distance between each recorded trajectory and the optimum,
            both resampled to ``points`` points by arc length, relative to
            the trajectory's chord (pooled over points and trajectories).
        amplitude: The relative amplitude of
            :func:`~legibml.human.smooth_perturbations` whose perturbations
            have that ``rms`` (:func:`~legibml.human.perturbation_amplitude`).
        per_trajectory: ``(N,)`` each trajectory's relative RMS distance.
        points: Points per trajectory compared.
    """

    rms: float
    amplitude: float
    per_trajectory: np.ndarray
    points: int


def trajectory_spread(dataset: TrajectoryDataset, model: HumanModel, points: int | None = None,
                      scene: SceneBatch | None = None) -> TrajectorySpread:
    """The RMS deviation of recorded trajectories from the model's optima, and its perturbation amplitude.

    Each recorded trajectory and the model's optimal trajectory between its
    first and last samples (planned from rest, as :func:`goal_costs` plans
    ``ξ*_{S→G}``, in :func:`data_scene` by default) are resampled to
    ``points`` points by arc length; their distances, divided by the
    recording's chord, pool into one RMS, which
    :func:`~legibml.human.perturbation_amplitude` turns into the amplitude of
    :func:`~legibml.human.smooth_perturbations`. The deviation includes
    the model's bias as well as people's variability: both are what an
    observer of the model's reaches would see.

    Args:
        dataset: Recorded trajectories (``N``).
        model: The human motion model.
        points: Points compared per trajectory; by default the model's
            ``waypoints + 1`` (17 for models without waypoints).
        scene: The layout (default :func:`data_scene`).

    Returns:
        The spread.
    """
    if len(dataset) == 0:
        raise ValueError(f"dataset {dataset.name!r} holds no trajectories")
    points = int(getattr(model, "waypoints", 16)) + 1 if points is None else int(points)
    scene = data_scene(dataset) if scene is None else scene
    recorded = torch.stack([resample_polyline(torch.tensor(t.positions, dtype=torch.float64), points)
                            for t in dataset])  # (N, points, D)
    n = recorded.shape[0]
    with torch.no_grad():
        paths = model.plan(scene.repeat(n), recorded[:, :1], recorded[:, -1:])  # one (start, end) per layout
    optimum = resample_polyline(paths.waypoints[:, 0, 0], points)
    chord = (recorded[:, -1] - recorded[:, 0]).norm(dim=-1).clamp(min=1e-3)
    square = ((recorded - optimum) ** 2).sum(-1) / chord[:, None] ** 2  # (N, points)
    rms = float(square.mean().sqrt())
    return TrajectorySpread(rms, perturbation_amplitude(rms, dataset.dim, points),
                            square.mean(-1).sqrt().numpy(), points)
