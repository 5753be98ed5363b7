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
from legibml.observation import DEFAULT_FRACTIONS, data_scene, observed_samples, recorded_heading
from legibml.scene import SceneBatch

#: Equal-width confidence bins of the expected calibration error.
CALIBRATION_BINS = 10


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
