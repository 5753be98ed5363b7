"""The public peer's per-layout legibility metric, re-implemented as a speed baseline.

cairo-robotics/tabletop_workspace_opt scores a tabletop layout one at a time
in numpy (its ``legibility_metric.legibility_loss``), and its MAP-Elites
calls that once per candidate. Its algorithm, written out here from its
description (no code copied; its licence is not ours to ship):

- every item is a goal (one label per item, one task over all of them);
- the person's motion to each goal is the straight line from the start,
  sampled every 2 cm (at most 500 steps, the goal appended) and cut to its
  first 100 samples;
- at 25, 50 and 75 % of those samples, the posterior over the goals is
  Dragan's path-efficiency model with β = 5,
  ``P(g | ξ) ∝ exp(−β (L(ξ) + |ξ_end − g|) / |S − g|)`` (``L`` the prefix's
  length, summed segment by segment), normalised over the goals;
- the loss adds the cross-entropy of the true goal at each fraction,
  weighted by the fraction.

It ignores obstacles and the task's precedence, so it is not the objective
``legibml`` optimises; it is what the issue measured the batched objective's
speed against (its ratio, in the same run, by
``benchmarks/objective_throughput.py``). The loops are kept as that metric
runs them (a Python loop over goals, fractions, candidate goals and the
prefix's segments), since their cost is what is being measured.
"""

from __future__ import annotations

import math

import numpy as np

FRACTIONS = (0.25, 0.5, 0.75)


def straight_line(start: np.ndarray, goal: np.ndarray, step: float = 0.02, cap: int = 500) -> np.ndarray:
    """``(K, 2)`` samples of the segment from ``start`` to ``goal``: every ``step`` metres, the goal appended."""
    offset = goal - start
    distance = float(np.linalg.norm(offset))
    if distance == 0.0:
        return start[None].copy()
    steps = min(int(math.ceil(distance / step)), cap)
    samples = [start + i * step * offset / distance for i in range(steps)]
    samples.append(goal)
    return np.array(samples)


def efficiency_score(start: np.ndarray, prefix: np.ndarray, goal: np.ndarray, beta: float) -> float:
    """The unnormalised likelihood ``exp(−β (L + |end − g|) / |S − g|)`` of a prefix ``(K, 2)`` for ``goal``."""
    direct = float(np.linalg.norm(start - goal))
    if direct < 1e-6:
        return 1.0
    if len(prefix) == 0:
        return math.exp(-beta)
    length = 0.0
    for k in range(1, len(prefix)):
        length += float(np.linalg.norm(prefix[k] - prefix[k - 1]))
    remaining = float(np.linalg.norm(prefix[-1] - goal))
    return math.exp(-beta * (length + remaining) / direct)


def peer_loss(start: np.ndarray, items: np.ndarray, beta: float = 5.0) -> float:
    """The peer's legibility loss of one layout (lower is more legible).

    Args:
        start: ``(2,)`` the person's start, metres.
        items: ``(M, 2)`` item positions, metres; each item is a goal.
        beta: Rationality of the path-efficiency model.
    """
    start = np.asarray(start, dtype=np.float64)[:2]
    items = np.asarray(items, dtype=np.float64)[:, :2]
    loss = 0.0
    for true in range(len(items)):
        path = straight_line(start, items[true])[:100]
        for fraction in FRACTIONS:
            prefix = path[: int(fraction * len(path))]
            scores = np.array([efficiency_score(start, prefix, goal, beta) for goal in items])
            total = scores.sum()
            posterior = scores / total if total > 0 else np.full(len(items), 1.0 / len(items))
            loss += -math.log(max(float(posterior[true]), 1e-8)) * fraction
    return loss
