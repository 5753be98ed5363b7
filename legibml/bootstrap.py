"""Paired bootstrap intervals of goal-prediction figures: one model's minus another's, on the same trajectories.

Resampling draws trajectories, or whole blocks of them (people, sessions),
with replacement (:func:`resample_counts`); each resample's accuracy, mean
log-probability and calibration error are taken from the same per-trajectory
outcomes (:func:`prediction_outcomes`) as :func:`legibml.evaluation.score_costs`
counts them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from legibml.evaluation import CALIBRATION_BINS, prediction_outcomes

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

    def to_json(self, fractions: Sequence[float]) -> dict[str, Any]:
        """``{"units", "resamples", "level", "fractions": [{"fraction", "accuracy", "mean_log_prob", "ece"}, ...],
        "pooled_ece"}`` (each interval a ``[lo, hi]`` list; ``fractions`` are those the intervals are of)."""
        return {
            "units": self.units, "resamples": self.resamples, "level": self.level,
            "fractions": [{"fraction": f, "accuracy": list(acc), "mean_log_prob": None if lp is None else list(lp),
                           "ece": list(ece)} for f, acc, lp, ece in zip(fractions, self.accuracy, self.mean_log_prob,
                                                                       self.ece)],
            "pooled_ece": list(self.pooled_ece),
        }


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
