"""Means with bootstrap confidence intervals, alone and paired.

A study's unit of resampling is the simulated person (one episode each):
every measure is first averaged within an episode, then the episodes'
means are resampled with replacement. A paired difference resamples the
same episodes in both conditions (the same person, seeds and draws), so
what they share cancels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Bootstrap resamples of every interval.
RESAMPLES = 2000

#: The intervals' coverage.
LEVEL = 0.95


@dataclass(frozen=True)
class Interval:
    """A mean and its percentile bootstrap interval.

    Attributes:
        mean: The mean over the units.
        median: Their median.
        low: The interval's lower end (the ``(1 − LEVEL) / 2`` quantile of the resampled means).
        high: Its upper end.
        count: The units averaged.
    """

    mean: float
    median: float
    low: float
    high: float
    count: int

    def to_json(self) -> dict[str, float | int]:
        """``{"mean", "median", "low", "high", "count"}``."""
        return {"mean": self.mean, "median": self.median, "low": self.low, "high": self.high, "count": self.count}


def _resampled_means(values: np.ndarray, seed: int, resamples: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    index = rng.integers(0, values.size, size=(resamples, values.size))
    return values[index].mean(axis=1)


def bootstrap_mean(values: np.ndarray | list[float], seed: int = 0, resamples: int = RESAMPLES,
                   level: float = LEVEL) -> Interval:
    """The mean of ``values`` with its percentile bootstrap interval.

    Args:
        values: ``(N,)`` one value per unit (NaN values are left out).
        seed: Seed of the resampling.
        resamples: Bootstrap resamples.
        level: The interval's coverage, in ``(0, 1)``.

    Raises:
        ValueError: No finite value, or ``level`` outside ``(0, 1)``.
    """
    if not 0 < level < 1:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    array = array[~np.isnan(array)]
    if array.size == 0:
        raise ValueError("no values to average")
    means = _resampled_means(array, seed, resamples)
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(means, [tail, 100 - tail])
    return Interval(float(array.mean()), float(np.median(array)), float(low), float(high), int(array.size))


def paired_difference(values: np.ndarray | list[float], baseline: np.ndarray | list[float], seed: int = 0,
                      resamples: int = RESAMPLES, level: float = LEVEL) -> Interval:
    """The mean of ``values − baseline`` over paired units, with its bootstrap interval.

    Args:
        values: ``(N,)`` one value per unit in a condition.
        baseline: ``(N,)`` the same units' values in the baseline.

    Raises:
        ValueError: The two differ in length, or no pair has both values.
    """
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    b = np.asarray(baseline, dtype=np.float64).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"paired values need the same units: got {a.size} and {b.size}")
    return bootstrap_mean(a - b, seed, resamples, level)
