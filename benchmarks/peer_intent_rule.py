"""The public peer's intent rule on the held-out recordings, beside the predictor's threshold sweep.

The rule, as the issue describes cairo-robotics/tabletop_workspace_opt's ROS
intent node (reimplemented from that description, not from its code):
straight-line costs, β = 25, each goal's score normalised by its
start-to-goal distance, the start taken 1.2 s back along the observed path
(a sliding window), and motion counted from when the speed first exceeds
0.03 m/s. At each sample,

    e_G = (|ξ_{S→Q}| + |Q − G| − |S − G|) / |S − G|,   P(G | ξ) ∝ exp(−β e_G),

with ``S`` the position 1.2 s before ``Q`` (the reach's first sample if
later) and ``|ξ_{S→Q}|`` the observed path length between them; before
the onset the belief is uniform. The same data and frames as
``benchmarks/predictor.py`` (walking: THÖR-MAGNI's held-out helmets;
reaching: Kinect's validation reaches in the reaching model's table frame),
the same first-commitment rule and thresholds. Writes
``benchmarks/results/peer_intent_rule.json`` and, with
``benchmarks/results/predictor.json`` beside it, a curve of wrong first
commitments against the median fraction observed at a correct one
(``docs/commit-curve.png``).

    python benchmarks/peer_intent_rule.py
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from _common import machine
from predictor import held_out_domains, sweep
from legibml.datasets import Trajectory

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
BETA = 25.0
WINDOW = 1.2  # seconds
ONSET = 0.03  # m/s


def peer_beliefs(traj: Trajectory, goals: np.ndarray) -> np.ndarray:
    """``(samples, goals)``: the rule's belief after every sample of one trajectory."""
    p, t = traj.positions, traj.t
    n = len(p)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    speed = np.concatenate([[0.0], steps / np.maximum(np.diff(t), 1e-9)])
    moving = np.flatnonzero(speed > ONSET)
    onset = int(moving[0]) if len(moving) else n
    beliefs = np.full((n, len(goals)), 1.0 / len(goals))
    for k in range(max(onset, 1), n):
        s = int(np.searchsorted(t, t[k] - WINDOW))
        s = min(s, k - 1)
        start, here = p[s], p[k]
        reach = np.maximum(np.linalg.norm(goals - start, axis=1), 1e-9)
        excess = (arc[k] - arc[s] + np.linalg.norm(goals - here, axis=1) - reach) / reach
        score = -BETA * excess
        score -= score.max()
        w = np.exp(score)
        beliefs[k] = w / w.sum()
    return beliefs


def plot(out: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ours = json.loads((RESULTS / "predictor.json").read_text())["domains"]
    fig, axes = plt.subplots(1, len(out["domains"]), figsize=(5 * len(out["domains"]), 4), squeeze=False)
    for ax, (domain, entry) in zip(axes[0], out["domains"].items()):
        for label, rows, style in (("GoalPredictor (learned)", ours[domain]["sweep"], "o-"),
                                   ("peer's rule (straight lines, β 25)", entry["sweep"], "s--")):
            pts = [(r["median_fraction_at_correct_commit"], 100 * r["wrong_share"], r["threshold"]) for r in rows
                   if r["median_fraction_at_correct_commit"] is not None]
            ax.plot([x for x, _, _ in pts], [y for _, y, _ in pts], style, label=label)
            for x, y, th in pts:
                ax.annotate(f"{th:g}", (x, y), textcoords="offset points", xytext=(3, 3), fontsize=7)
        ax.set_xlabel("median fraction observed at a correct first commitment")
        ax.set_ylabel("wrong first commitments, %")
        ax.set_title(f"{domain} ({entry['trajectories']} held-out trajectories)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    out: dict = {"machine": machine(), "load_average": os.getloadavg()[0], "rule": {
        "beta": BETA, "window_seconds": WINDOW, "onset_speed": ONSET, "normalised_by": "start-to-goal distance"},
        "domains": {}}
    for domain, _, data in held_out_domains():
        goals = np.stack([data.goals[g] for g in data.goal_ids])
        if goals.shape[1] < data.dim:  # planar goals of a 3-D frame lie on the table
            goals = np.concatenate([goals, np.zeros((len(goals), data.dim - goals.shape[1]))], 1)
        beliefs = [peer_beliefs(traj, goals) for traj in data]
        rows = sweep(beliefs, data)
        out["domains"][domain] = {"trajectories": len(data), "sweep": rows}
        print(f"\n{domain}: {len(data)} held-out trajectories")
        for row in rows:
            print(f"  threshold {row['threshold']:.2f}: {row['correct']} correct, {row['wrong']} wrong, "
                  f"{row['none']} none; median fraction at a correct commitment "
                  f"{row['median_fraction_at_correct_commit']}")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "peer_intent_rule.json").write_text(json.dumps(out, indent=2) + "\n")
    if (RESULTS / "predictor.json").exists():
        plot(out, ROOT / "docs" / "commit-curve.png")
        print(f"wrote {ROOT / 'docs' / 'commit-curve.png'}")


if __name__ == "__main__":
    main()
