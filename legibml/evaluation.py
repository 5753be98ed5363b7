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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch

from legibml.datasets import TrajectoryDataset
from legibml.human import HumanModel
from legibml.legibility import goal_log_posterior
from legibml.scene import SceneBatch

#: The fractions observed by default (``legibml evaluate --fractions``).
DEFAULT_FRACTIONS = (0.1, 0.2, 0.3, 0.4, 0.6, 0.8)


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
        mean_log_prob: Mean natural log-probability of the true goal.
        brier: Mean multi-class Brier score (0 is perfect, 2 the worst).
    """

    fraction: float
    accuracy: float
    mean_log_prob: float
    brier: float


def goal_log_posteriors(
    dataset: TrajectoryDataset,
    model: HumanModel,
    fractions: Sequence[float],
    beta: float,
    scene: SceneBatch | None = None,
) -> torch.Tensor:
    """Log-posteriors over the dataset's goals for every trajectory and fraction.

    Args:
        dataset: Trajectories with known goals (``N`` of them, ``G`` goals).
        model: The human motion model.
        fractions: ``F`` fractions observed, in (0, 1].
        beta: Rationality, per unit of cost.
        scene: A layout of one scene (planar data only) whose obstacles the
            model's paths avoid; ``None`` for free space.

    Returns:
        ``(N, F, G)`` log-probabilities, goals in ``dataset.goal_ids`` order.
    """
    if len(dataset) == 0:
        raise ValueError(f"dataset {dataset.name!r} holds no trajectories")
    if any(not 0 < f <= 1 for f in fractions):
        raise ValueError(f"fractions must lie in (0, 1], got {list(fractions)}")
    goals = torch.as_tensor(dataset.goal_positions(), dtype=torch.float64)[None]  # (1, G, D)
    f = len(fractions)
    longest = max(len(t) for t in dataset)
    observed = np.zeros((len(dataset), f, longest, dataset.dim))
    for i, traj in enumerate(dataset):
        for j, frac in enumerate(fractions):
            k = observed_samples(len(traj), frac)
            observed[i, j, :k] = traj.positions[:k]
            observed[i, j, k:] = traj.positions[k - 1]  # pad by repeating Q
    paths = torch.as_tensor(observed)
    starts = paths[:, 0, 0][None]  # (1, N, D)
    q = paths[:, :, -1].reshape(1, -1, dataset.dim)  # (1, N·F, D)
    with torch.no_grad():
        prefix = model.trajectory_cost(scene, paths.reshape(1, -1, longest, dataset.dim)).reshape(-1, f)
        from_q = model.cost_to_go(scene, q, goals).reshape(len(dataset), f, -1)
        from_s = model.cost_to_go(scene, starts, goals)[0]  # (N, G)
    valid = torch.ones_like(from_q, dtype=torch.bool)
    return goal_log_posterior(prefix, from_q, from_s[:, None, :].expand_as(from_q), valid, beta)


def evaluate_goal_prediction(
    dataset: TrajectoryDataset,
    model: HumanModel,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    beta: float = 1.0,
    scene: SceneBatch | None = None,
) -> list[FractionResult]:
    """Accuracy, mean log-probability and Brier score at each fraction observed.

    Args:
        dataset: Trajectories with known goals.
        model: The human motion model.
        fractions: Fractions observed.
        beta: Rationality, per unit of cost (irrelevant to accuracy for a
            length cost in free space).
        scene: Optional layout with obstacles (see :func:`goal_log_posteriors`).

    Returns:
        One :class:`FractionResult` per fraction, in order.
    """
    logp = goal_log_posteriors(dataset, model, fractions, beta, scene)  # (N, F, G)
    truth = torch.tensor([dataset.goal_ids.index(t.goal) for t in dataset])
    onehot = torch.nn.functional.one_hot(truth, logp.shape[-1]).to(logp.dtype)[:, None, :]
    true_logp = (logp.clamp(min=-1e300) * onehot).sum(-1)  # (N, F)
    rivals = logp.masked_fill(onehot.bool(), float("-inf")).max(-1).values
    correct = true_logp > rivals
    brier = ((logp.exp() - onehot) ** 2).sum(-1)
    return [
        FractionResult(
            fraction=float(frac),
            accuracy=float(correct[:, j].double().mean()),
            mean_log_prob=float(true_logp[:, j].mean()),
            brier=float(brier[:, j].mean()),
        )
        for j, frac in enumerate(fractions)
    ]


def fit_beta(
    dataset: TrajectoryDataset,
    model: HumanModel,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    scene: SceneBatch | None = None,
    bounds: tuple[float, float] = (1e-2, 1e3),
    iterations: int = 40,
) -> float:
    """The rationality β that maximises the mean log-probability of the true goals.

    Golden-section search over ``log β`` (the mean log-likelihood of a
    softmax in β is concave in β for fixed costs, so it has one maximum).
    Fit it on a training split and evaluate on the held-out one.

    Args:
        dataset: Trajectories to fit on.
        model: The human motion model.
        fractions: Fractions observed, weighted equally.
        scene: Optional layout with obstacles.
        bounds: Search interval for β.
        iterations: Golden-section steps (each shrinks the interval by 0.618).

    Returns:
        β, per unit of cost.
    """
    truth = torch.tensor([dataset.goal_ids.index(t.goal) for t in dataset])

    def score(log_beta: float) -> float:
        logp = goal_log_posteriors(dataset, model, fractions, float(np.exp(log_beta)), scene)
        return float(logp.gather(-1, truth[:, None, None].expand(-1, logp.shape[1], 1)).mean())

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


def results_to_json(results: Sequence[FractionResult]) -> list[dict[str, float]]:
    """The results as a list of plain dicts (the ``results`` of ``legibml evaluate --json``)."""
    return [asdict(r) for r in results]
