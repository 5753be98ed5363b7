"""Calibration of held-out goal predictions: expected calibration error and reliability diagrams.

For each domain (walking: THÖR-MAGNI's held-out helmets; reaching: Kinect's
validation reaches, mapped into the model's table frame by the transform its
checkpoint records; skipped when the Kinect data are absent), the shipped
learned model with its own β and the straight line (the shortest-path model,
β fitted on the same training split) are scored at 10–40 % observed. It
prints the ECE of the most likely goal at each fraction (10 equal-width
bins, as ``legibml evaluate`` prints it), writes
``benchmarks/results/calibration.json`` and the reliability diagrams
``docs/reliability-<domain>.png`` (pooled over the fractions).

    python benchmarks/calibration.py
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from _common import machine  # noqa: E402
from legibml.datasets import load_dataset  # noqa: E402
from legibml.evaluation import fit_beta, goal_costs, reliability, score_costs  # noqa: E402
from legibml.human import LearnedModel, ShortestPathModel  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FRACTIONS = [0.1, 0.2, 0.3, 0.4]


def main() -> None:
    torch.set_num_threads(1)
    print(f"machine: {machine()}")
    out: dict[str, dict] = {}
    for domain, name, path in (("walking", "thor-magni", "walking.pt"), ("reaching", "kinect", "reaching.pt")):
        try:
            raw = load_dataset(name)
        except FileNotFoundError as exc:
            print(f"{domain}: skipped ({exc})")
            continue
        model = LearnedModel.load(ROOT / "models" / path)
        data = model.frame.map(raw)
        train, test = data.split("train"), data.split("test")
        line = ShortestPathModel()
        line.beta = fit_beta(goal_costs(train, line, FRACTIONS))
        fig, ax = plt.subplots(figsize=(4.8, 4.4))
        ax.plot([0, 1], [0, 1], "k:", lw=1)
        out[domain] = {"trajectories": len(test)}
        for label, m, style in (("learned", model, "o-"), ("straight line", line, "s--")):
            costs = goal_costs(test, m, FRACTIONS)
            results = score_costs(costs, FRACTIONS, m.beta)
            probs = costs.log_posterior(m.beta).exp()
            confidence = probs.max(-1).values.reshape(-1)
            correct = (probs.argmax(-1) == costs.truth[:, None]).reshape(-1)
            bins = reliability(confidence, correct)
            out[domain][label] = {"beta": m.beta, "ece": [r.ece for r in results],
                                  "accuracy": [r.accuracy for r in results], "bins": bins}
            ax.plot([b["confidence"] for b in bins], [b["accuracy"] for b in bins], style, label=label)
            print(f"{domain:8s} {label:13s} beta {m.beta:7.3f}  ECE at {FRACTIONS}: "
                  + " ".join(f"{r.ece:.3f}" for r in results))
        ax.set_xlabel("confidence (probability of the most likely goal)")
        ax.set_ylabel("accuracy")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_title(f"{domain}: held-out reliability, 10–40 % observed", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(ROOT / "docs" / f"reliability-{domain}.png", dpi=120)
        plt.close(fig)
    results = ROOT / "benchmarks" / "results"
    results.mkdir(exist_ok=True)
    (results / "calibration.json").write_text(json.dumps({"machine": machine(), "fractions": FRACTIONS,
                                                          "domains": out}, indent=2) + "\n")


if __name__ == "__main__":
    main()
