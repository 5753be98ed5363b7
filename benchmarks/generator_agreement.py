"""How far the search's learned objective is from the converged optimiser's, and what fewer iterations buy.

Scores random feasible layouts of a shipped job (``--job``: the tabletop,
items moved, or the warehouse; barriers on) with the job's learned model
(``models/reaching.pt``, ``models/walking.pt``) at several L-BFGS iteration caps
and compares each with the reference at ``--reference`` iterations (where
every row has stopped by its own tolerance): the median and largest
relative difference of the objective, the Spearman rank correlation over
the layouts, and layouts per second (one batch, 1 torch thread). Writes
``results/generator_agreement.json`` (the tabletop) or
``results/generator_agreement_<job>.json``.

    python benchmarks/generator_agreement.py [--job tabletop] [--layouts 24] [--iterations 10 20 40] [--reference 300]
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

from _common import machine
from legibml.human import resolve_human
from legibml.legibility import TaskObjective
from legibml.scene import Scene
from legibml.search import LayoutEncoding, load_search_config

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--job", default="tabletop", choices=["tabletop", "warehouse"],
                        help="the shipped search job (search/<job>.toml) and its model")
    parser.add_argument("--layouts", type=int, default=24)
    parser.add_argument("--iterations", type=int, nargs="+", default=[10, 20, 40])
    parser.add_argument("--reference", type=int, default=300)
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = load_search_config(ROOT / "search" / f"{args.job}.toml")
    scene = Scene.from_file(ROOT / "search" / config.scene)
    setup = resolve_human(scene, (ROOT / "search" / config.model).resolve())
    model = setup.model
    enc = LayoutEncoding(scene, barriers=config.layout.barriers, barrier_size=tuple(config.layout.barrier_size),
                         move_items=config.layout.move_items)
    draws = enc.sample(20 * args.layouts, np.random.default_rng(5), p_on=0.75)
    batch = enc.decode(torch.as_tensor(draws[enc.feasible(draws)][: args.layouts]))
    objective = TaskObjective.from_scene(scene, setup.beta)
    print(f"machine: {machine()}; load {os.getloadavg()[0]:.2f}; job {args.job}; {batch.size} layouts; "
          f"the model's own iterations: {model.iterations}")

    def score(iterations: int) -> tuple[np.ndarray, float]:
        model.iterations = iterations
        started = time.perf_counter()
        with torch.no_grad():
            values = objective(batch, model).numpy()
        return values, time.perf_counter() - started

    reference, seconds = score(args.reference)
    reference_speed = batch.size / seconds
    print(f"reference ({args.reference} iterations): {reference_speed:.2f} layouts/s")
    rows = []
    for iterations in args.iterations:
        values, seconds = score(iterations)
        relative = np.abs(values - reference) / np.abs(reference)
        row = {"iterations": iterations, "layouts_per_second": batch.size / seconds,
               "median_relative_difference": float(np.median(relative)),
               "max_relative_difference": float(relative.max()),
               "share_over_1_percent": float(np.mean(relative > 0.01)),
               "spearman": float(spearmanr(values, reference).statistic)}
        rows.append(row)
        print(f"{iterations:4d} iterations: {row['layouts_per_second']:.2f} layouts/s, relative difference median "
              f"{row['median_relative_difference']:.2e}, max {row['max_relative_difference']:.2e} "
              f"({100 * row['share_over_1_percent']:.1f} % of layouts over 1 %), "
              f"Spearman {row['spearman']:.4f}", flush=True)
    name = "generator_agreement" + ("" if args.job == "tabletop" else f"_{args.job}")
    out = Path(__file__).resolve().parent / "results" / f"{name}.json"
    out.write_text(json.dumps({"machine": machine(), "threads": 1, "load_1min": os.getloadavg()[0], "job": args.job,
                               "layouts": batch.size, "reference_iterations": args.reference,
                               "reference_layouts_per_second": reference_speed, "rows": rows}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
