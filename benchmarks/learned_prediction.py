"""Held-out goal prediction of the shipped learned models against the shortest-path baseline, with figures.

For each domain (walking: THÖR-MAGNI's held-out helmets; reaching: Kinect's
validation reaches in the table frame, skipped when the data are absent):
accuracy, mean log-probability and Brier score at each fraction observed,
the learned model with its own β (fitted on its training split), the
baseline with β fitted on the same training split. Writes
`docs/prediction-<domain>.png` (accuracy against fraction observed) and
`docs/trajectories-<domain>.png` (recorded held-out trajectories, the first
30 % observed, and the learned model's optimal continuation from there,
moving along the observed heading, next to the straight line).

    python benchmarks/learned_prediction.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from _common import machine  # noqa: E402
from legibml.datasets import TrajectoryDataset, load_dataset, to_table_frame  # noqa: E402
from legibml.evaluation import fit_beta, goal_costs, score_costs  # noqa: E402
from legibml.observation import DEFAULT_FRACTIONS, data_scene, observed_samples, recorded_heading  # noqa: E402
from legibml.human import LearnedModel, ShortestPathModel  # noqa: E402
from legibml.plot import plot_accuracy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
FRACTIONS = list(DEFAULT_FRACTIONS)


def domains() -> list[tuple[str, TrajectoryDataset, Path]]:
    out = [("walking", load_dataset("thor-magni"), ROOT / "models" / "walking.pt")]
    try:
        out.append(("reaching", to_table_frame(load_dataset("kinect")), ROOT / "models" / "reaching.pt"))
    except FileNotFoundError as exc:
        print(f"reaching: skipped ({exc})")
    return out


def trajectories_figure(name: str, data: TrajectoryDataset, model: LearnedModel, path: Path, count: int = 8,
                        fraction: float = 0.3) -> None:
    """Recorded held-out trajectories, observed up to ``fraction``, and the learned continuation from there."""
    test = data.split("test")
    picks = np.linspace(0, len(test) - 1, count).round().astype(int)
    chosen = [test.trajectories[i] for i in picks]
    ks = [observed_samples(len(t), fraction) for t in chosen]
    q = torch.as_tensor(np.stack([t.positions[k - 1] for t, k in zip(chosen, ks)]))[:, None]
    head = torch.as_tensor(np.stack([recorded_heading(t.t, t.positions, k, model.heading_window, model.rest_speed)
                                     for t, k in zip(chosen, ks)]))[:, None]
    goals = torch.as_tensor(np.stack([data.goals[t.goal] for t in chosen]))[:, None]
    one = data_scene(data)
    scenes = one.replace(**{k: getattr(one, k).expand(count, *getattr(one, k).shape[1:])
                            for k in ("bounds", "start", "items", "obstacles", "barrier_centers", "barrier_sizes",
                                      "barrier_angles")})
    with torch.no_grad():
        plans = model.plan(scenes, q, goals, head).waypoints[:, 0, 0].numpy()
    panels = 2 if data.dim == 3 else 1
    fig, axes = plt.subplots(1, panels, figsize=(6.5 * panels, 5), squeeze=False)
    ax = axes[0, 0]
    gp = data.goal_positions()
    ax.plot(gp[:, 0], gp[:, 1], "k*", ms=10, label="goals")
    for i, (traj, plan, k) in enumerate(zip(chosen, plans, ks)):
        c = plt.cm.tab10(i % 10)
        ax.plot(traj.positions[:k, 0], traj.positions[:k, 1], c=c, lw=3.0, label="observed" if i == 0 else None)
        ax.plot(traj.positions[k - 1:, 0], traj.positions[k - 1:, 1], c=c, lw=2.2, alpha=0.3,
                label="recorded, rest" if i == 0 else None)
        ax.plot(plan[:, 0], plan[:, 1], c=c, lw=1.2, label="learned continuation" if i == 0 else None)
        ax.plot([plan[0, 0], plan[-1, 0]], [plan[0, 1], plan[-1, 1]], c=c, lw=0.8, ls=":",
                label="straight line" if i == 0 else None)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=8)
    ax.set_title(f"{name}: held-out trajectories, first {fraction:.0%} observed (top view)", fontsize=9)
    if data.dim == 3:
        ax = axes[0, 1]
        for i, (traj, plan, k) in enumerate(zip(chosen, plans, ks)):
            c = plt.cm.tab10(i % 10)
            tt = (traj.t - traj.t[0]) / (traj.t[-1] - traj.t[0])
            ax.plot(tt, traj.positions[:, 2], c=c, lw=2.2, alpha=0.4)
            ax.plot(tt[k - 1] + (1 - tt[k - 1]) * np.linspace(0, 1, len(plan)), plan[:, 2], c=c, lw=1.2)
        ax.set_xlabel("normalised time")
        ax.set_ylabel("hand height above the table (m)")
        ax.set_title("height: recorded (thick) and learned continuation (thin)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    print(f"machine: {machine()}")
    DOCS.mkdir(exist_ok=True)
    for name, data, model_path in domains():
        model = LearnedModel.load(model_path)
        train, test = data.split("train"), data.split("test")
        baseline = ShortestPathModel()
        baseline.beta = fit_beta(goal_costs(train, baseline, FRACTIONS))
        curves = {
            f"learned ({model_path.name})": score_costs(goal_costs(test, model, FRACTIONS), FRACTIONS, model.beta),
            "shortest-path": score_costs(goal_costs(test, baseline, FRACTIONS), FRACTIONS, baseline.beta),
        }
        print(f"\n{name}: {len(test)} held-out trajectories; beta learned {model.beta:.3g}, shortest-path "
              f"{baseline.beta:.3g}")
        print("| fraction | learned accuracy | shortest-path accuracy | learned mean log P | shortest-path mean log P "
              "| learned Brier | shortest-path Brier |")
        print("|---|---|---|---|---|---|---|")
        mine, base = curves.values()
        for a, b in zip(mine, base):
            print(f"| {a.fraction:.1f} | {a.accuracy:.3f} | {b.accuracy:.3f} | {a.mean_log_prob:.3f} | "
                  f"{b.mean_log_prob:.3f} | {a.brier:.3f} | {b.brier:.3f} |")
        plot_accuracy(curves, DOCS / f"prediction-{name}.png", title=f"{name}: held-out split, {len(test)} trajectories")
        trajectories_figure(name, data, model, DOCS / f"trajectories-{name}.png")
        print(f"figures: docs/prediction-{name}.png, docs/trajectories-{name}.png")


if __name__ == "__main__":
    main()
