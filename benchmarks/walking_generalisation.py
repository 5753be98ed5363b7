"""Does the walking model generalise to a layout it has not seen? Leave one goal out.

For each of THÖR-MAGNI's 7 goals, the walking model is retrained (the
config `training/walking.toml`, or ``--config``'s) on the training
helmets' trajectories that do NOT end at that goal, then predicts the
goals of the held-out helmets' trajectories that DO end at it, with all
7 goals as candidates. So every prediction is made by a model that never
saw a walk toward that place: the goal is a new part of the layout. The
shortest-path baseline (β fitted on the same training trajectories, at
the fractions the job fits the learned model's β at) predicts the same
trajectories. Prints accuracy and mean log-probability pooled over the 7
folds.

    python benchmarks/walking_generalisation.py [--config training/walking.toml]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from _common import machine
from legibml.datasets import TrajectoryDataset, load_dataset
from legibml.evaluation import fit_beta, goal_costs, score_costs
from legibml.observation import DEFAULT_FRACTIONS
from legibml.human import ShortestPathModel
from legibml.training import train

ROOT = Path(__file__).resolve().parents[1]
FRACTIONS = [0.1, 0.2, 0.3, 0.4]


def subset(data: TrajectoryDataset, keep) -> TrajectoryDataset:
    return TrajectoryDataset(data.name, tuple(t for t in data if keep(t)), data.goals, data.frame, data.source,
                             data.test_groups)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "training" / "walking.toml",
                        help="the walking training config retrained per fold")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"machine: {machine()}")
    print(f"config: {args.config}")
    data = load_dataset("thor-magni")
    train_all, test_all = data.split("train"), data.split("test")
    pooled = {"learned": [], "shortest-path": []}
    counts = []
    with tempfile.TemporaryDirectory() as tmp:
        for goal in data.goal_ids:
            held = subset(test_all, lambda t, goal=goal: t.goal == goal)
            if len(held) == 0:
                continue
            seen = subset(data, lambda t, goal=goal: t.goal != goal or t.group in data.test_groups)
            # Train on the training helmets' walks to the other goals; the job's own held-out split
            # (the test helmets, all goals) only feeds its card.
            result = train(args.config, output=tmp, progress=False, log=lambda _: None,
                           dataset=seen)
            baseline = ShortestPathModel()
            # β at the fractions the training job fits the learned model's at, as block_validation.py does.
            seen_train = subset(train_all, lambda t, goal=goal: t.goal != goal)
            baseline.beta = fit_beta(goal_costs(seen_train, baseline, list(DEFAULT_FRACTIONS)))
            for name, model in (("learned", result.model), ("shortest-path", baseline)):
                pooled[name].append((len(held), score_costs(goal_costs(held, model, FRACTIONS), FRACTIONS, model.beta)))
            counts.append(len(held))
            print(f"goal {goal}: {len(held)} held-out walks toward it")
    total = sum(counts)
    print(f"\npooled over {len(counts)} folds, {total} held-out trajectories toward a goal unseen in training")
    print("| fraction | learned accuracy | shortest-path accuracy | learned mean log P | shortest-path mean log P |")
    print("|---|---|---|---|---|")
    for j, f in enumerate(FRACTIONS):
        row = []
        for key in ("accuracy", "mean_log_prob"):
            for name in ("learned", "shortest-path"):
                row.append(sum(n * getattr(res[j], key) for n, res in pooled[name]) / total)
        print(f"| {f:.1f} | {row[0]:.3f} | {row[1]:.3f} | {row[2]:.3f} | {row[3]:.3f} |")


if __name__ == "__main__":
    main()
