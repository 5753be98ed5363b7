"""Reference figures: the shortest-path (straight-line Dragan) goal predictor on each held-out split.

β is fitted on the training split by maximum likelihood (it does not change
accuracy for a length cost in free space, only the log-probability and the
Brier score). Prints one table per dataset; the Kinect data are read from the
shared folder (skipped when absent).

    python benchmarks/goal_prediction_baseline.py
"""

from __future__ import annotations

from _common import machine
from legibml.datasets import load_dataset
from legibml.evaluation import evaluate_goal_prediction, fit_beta, goal_costs
from legibml.observation import DEFAULT_FRACTIONS
from legibml.human import ShortestPathModel

FRACTIONS = DEFAULT_FRACTIONS


def main() -> None:
    print(f"machine: {machine()}")
    model = ShortestPathModel()
    for name in ("thor-magni", "kinect"):
        try:
            train = load_dataset(name, split="train")
            test = load_dataset(name, split="test")
        except FileNotFoundError as exc:
            print(f"{name}: skipped ({exc})")
            continue
        beta = fit_beta(goal_costs(train, model, FRACTIONS))
        results = evaluate_goal_prediction(test, model, FRACTIONS, beta)
        print(f"\n{name}: held-out split {len(test)} trajectories (train {len(train)}); beta fitted on train {beta:.3f}")
        print("| fraction | accuracy | mean log P(true) | Brier |")
        print("|---|---|---|---|")
        for r in results:
            print(f"| {r.fraction:.1f} | {r.accuracy:.3f} | {r.mean_log_prob:.3f} | {r.brier:.3f} |")


if __name__ == "__main__":
    main()
