"""Which fractions of the way should the expected objective score? The set that best ranks layouts by accuracy.

A search is only as good as its objective's ranking of the layouts it finds. Layouts like the ones a search job
visits (the baseline with its movable items moved a little and its barrier slots switched on at random, every
one feasible and inside the learned model's domain) are scored by the expected objective with each
candidate set of fractions (the search's draws, seed 0), and by goal-prediction accuracy at 10 %, 20 % and 30 % of
the way on independent draws (another seed, more draws): what a robot watching those people would get. The
figure is Spearman's rank correlation between the two over the layouts. Writes
`benchmarks/results/fraction_choice.json` (one entry per job).

    python benchmarks/fraction_choice.py [--job search/tabletop.toml] [--layouts 80]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from _common import machine
from legibml.configfile import relative_to
from legibml.human import load_model, resolve_human
from legibml.legibility import TaskObjective, prediction_accuracy
from legibml.scene import Scene, SceneBatch
from legibml.search import LayoutEncoding, LayoutProblem, load_search_config
from legibml.search.config import LayoutSpec

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "fraction_choice.json"
CANDIDATES = [[0.2, 0.4, 0.6], [0.1, 0.2, 0.3], [0.05, 0.1, 0.2], [0.1, 0.2, 0.4], [0.1, 0.3, 0.5], [0.1, 0.2],
              [0.1]]
CHECK = [0.1, 0.2, 0.3]


def layouts(scene: Scene, model, layout: LayoutSpec, count: int, seed: int) -> SceneBatch:
    """``count`` feasible layouts inside the model's domain near the baseline, barriers switched at random."""
    encoding = LayoutEncoding(scene, barriers=layout.barriers, barrier_size=layout.barrier_size,
                              move_items=layout.move_items)
    problem = LayoutProblem(scene, model, encoding, ["active_barriers"])
    x0 = encoding.encode(scene)
    rng = np.random.default_rng(seed)
    kept: list[np.ndarray] = []
    while len(kept) < count:
        x = x0 + rng.normal(0.0, 0.6, size=x0.shape) * (np.arange(len(x0)) < encoding.switch_slice.start)
        x[encoding.switch_slice] = rng.choice([-1.0, 1.0], size=encoding.barriers)
        if problem.values(x[None])[2][0]:
            kept.append(x)
    with torch.no_grad():
        return encoding.decode(torch.as_tensor(np.stack(kept)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--job", type=Path, default=ROOT / "search" / "tabletop.toml")
    parser.add_argument("--layouts", type=int, default=80)
    parser.add_argument("--draws", type=int, default=32, help="the objective's draws (seed 0)")
    parser.add_argument("--check-draws", type=int, default=256, help="draws of the accuracy (seed 1)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = load_search_config(args.job)
    scene = Scene.from_file(relative_to(args.job, config.scene))
    setup = resolve_human(scene, load_model(relative_to(args.job, config.model)))
    model = setup.model
    if config.model_iterations is not None:
        model.iterations = config.model_iterations
    batch = layouts(scene, model, config.layout, args.layouts, 0)
    base = TaskObjective.from_scene(scene, setup.beta)
    with torch.no_grad():
        check = TaskObjective(base.task, base.goal_items, base.beta, base.penalty, CHECK, base.start_mode,
                              base.turns, None, args.check_draws, 1)
        accuracy = prediction_accuracy(check.evaluate(batch, model), check.task).accuracy.numpy()  # (B, 3)
        rows = []
        for fractions in CANDIDATES:
            objective = TaskObjective(base.task, base.goal_items, base.beta, base.penalty, fractions,
                                      base.start_mode, base.turns, None, args.draws, 0)
            value = objective(batch, model).numpy()
            exact = objective.with_draws(None)(batch, model).numpy()
            rows.append({
                "fractions": fractions,
                "spearman_expected": [float(spearmanr(value, accuracy[:, j]).correlation) for j in range(len(CHECK))],
                "spearman_exact": [float(spearmanr(exact, accuracy[:, j]).correlation) for j in range(len(CHECK))],
                "ceiling_share": float(value.max() / objective.ceiling),
            })
            print(json.dumps(rows[-1]), flush=True)
    results = json.loads(OUT.read_text()) if OUT.exists() else {}
    results = {k: v for k, v in results.items() if isinstance(v, dict) and "candidates" in v}
    results[args.job.stem] = {
        "machine": machine(), "threads": torch.get_num_threads(), "layouts": batch.size, "model": config.model,
        "spread": setup.spread, "draws": args.draws, "check_draws": args.check_draws, "check_fractions": CHECK,
        "accuracy_range": [float(accuracy.min()), float(accuracy.max())], "candidates": rows}
    OUT.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
