"""The expected objective's estimator against Monte Carlo through the optimiser, and its speed.

Random valid tabletop layouts with barriers (`search/scenes/tabletop-barriers.toml`, items and barriers moved
at random), each model with its calibrated spread (the reaching card's for the learned model and the
shortest path; `[human] shortest_path_spread` of the scene). For every layout:

* the **reference**: the expected objective at 512 draws, every draw's cost-to-go solved by the model (the
  learned optimiser at the search job's `model_iterations`, the shortest path's router);
* the **estimator** (`method="expansion"`, what the search stores) at the same 512 draws (the error of the
  expansion alone) and at the shipped jobs' draw count and at others (the error the search sees, Monte Carlo
  error included).

Figures: the mean absolute relative error against the reference over the layouts (and, as the reference's
values cross zero on a few layouts, the mean absolute error in units of the ceiling), Spearman's rank
correlation, and the throughput of the estimator: the learned model at batch 16 (a search's batch), the
shortest path at batch 512. Writes `benchmarks/results/expected_objective.json`.

    python benchmarks/expected_objective.py [--layouts 200] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from _common import machine, median_seconds, random_layouts
from legibml.human import load_model, resolve_human
from legibml.legibility import TaskObjective
from legibml.scene import Scene, stack_scenes

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "search" / "scenes" / "tabletop-barriers.toml"
OUT = ROOT / "benchmarks" / "results" / "expected_objective.json"
REFERENCE_DRAWS = 512


def _model(kind: str, scene: Scene, iterations: int):
    if kind == "learned":
        setup = resolve_human(scene, load_model(ROOT / "models" / "reaching.pt"))
        setup.model.iterations = iterations
    else:
        setup = resolve_human(scene, "shortest-path")
    return setup


def _figures(estimate: np.ndarray, reference: np.ndarray, ceiling: float) -> dict[str, float]:
    return {
        "mare": float(np.mean(np.abs(estimate - reference) / np.abs(reference))),
        "mae_of_ceiling": float(np.mean(np.abs(estimate - reference)) / ceiling),
        "max_of_ceiling": float(np.max(np.abs(estimate - reference)) / ceiling),
        "spearman": float(spearmanr(estimate, reference).correlation),
    }


def _speed(objective: TaskObjective, batch, model, draws: list[int]) -> dict[str, float]:
    """Layouts per second of the exact objective and of the estimator at each draw count (median of 3)."""
    out = {"batch": batch.size, "exact_layouts_per_s": batch.size / median_seconds(
        lambda: objective.with_draws(None)(batch, model), repeats=3)}
    for k in draws:
        small = objective.with_draws(k, 0)
        out[f"expected_{k}_layouts_per_s"] = batch.size / median_seconds(lambda o=small: o(batch, model), repeats=3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", type=int, default=200)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--draws", type=int, nargs="+", default=[16, 32, 64],
                        help="draw counts of the estimator besides the reference's 512")
    parser.add_argument("--iterations", type=int, default=80, help="the learned optimiser's (the search job's)")
    parser.add_argument("--models", nargs="+", default=["shortest-path", "learned"])
    parser.add_argument("--reuse-reference", action="store_true",
                        help="take the reference values from the last run's JSON (same layouts and settings)")
    args = parser.parse_args()
    earlier = json.loads(OUT.read_text()) if args.reuse_reference and OUT.exists() else None
    torch.set_num_threads(args.threads)
    scene = Scene.from_file(SCENE)
    layouts = random_layouts(scene, args.layouts, np.random.default_rng(0))
    out: dict = {"machine": machine(), "threads": torch.get_num_threads(), "layouts": args.layouts,
                 "reference_draws": REFERENCE_DRAWS, "scene": SCENE.name, "models": {}}
    for kind in args.models:
        setup = _model(kind, scene, args.iterations)
        model = setup.model
        objective = TaskObjective.from_scene(scene, setup.beta).with_draws(REFERENCE_DRAWS, 0)
        ceiling = objective.ceiling
        started = time.perf_counter()
        reference, estimate = [], []
        chunk = 2 if kind == "learned" else 64
        known = None
        if earlier is not None and kind in earlier["models"] and earlier["layouts"] == args.layouts \
                and earlier["models"][kind]["spread"] == setup.spread:
            known = np.asarray(earlier["models"][kind]["reference"])
        for first in range(0, len(layouts), chunk):
            batch = stack_scenes(layouts[first:first + chunk])
            with torch.no_grad():
                if known is None:
                    reference.append(objective.evaluate(batch, model, method="optimiser").objective.numpy())
                estimate.append(objective.evaluate(batch, model).objective.numpy())
            print(f"{kind}: {first + len(batch.items)} of {len(layouts)} layouts, "
                  f"{time.perf_counter() - started:.0f} s", flush=True)
        ref = known if known is not None else np.concatenate(reference)
        est = np.concatenate(estimate)
        entry: dict = {"spread": setup.spread, "beta": setup.beta, "ceiling": ceiling,
                       "reference_seconds": (earlier["models"][kind]["reference_seconds"] if known is not None
                                             else time.perf_counter() - started),
                       "expansion_at_512": _figures(est, ref, ceiling), "draws": {},
                       "reference": ref.tolist(), "estimate": est.tolist()}
        for k in args.draws:
            small = objective.with_draws(k, 0)
            values = np.concatenate([small(stack_scenes(layouts[i:i + 64]), model).numpy()
                                     for i in range(0, len(layouts), 64)])
            entry["draws"][str(k)] = _figures(values, ref, ceiling)
        batch_size = 16 if kind == "learned" else 512
        entry["speed"] = _speed(objective, stack_scenes((layouts * (batch_size // len(layouts) + 1))[:batch_size]),
                                model, args.draws)
        out["models"][kind] = entry
        print(json.dumps({kind: {k: v for k, v in entry.items() if k not in ("reference", "estimate")}}, indent=2),
              flush=True)
        OUT.write_text(json.dumps(out, indent=2) + "\n")  # each model's figures as soon as they are measured
    out["load"] = os.getloadavg()[0]
    OUT.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
