"""Seconds for the learned walking model to compute ξ* for 512 (layout, start, goal) triples.

Two cases, each one batched tensor computation: free space (as in
THÖR-MAGNI), and 512 random layouts of the warehouse scene (shelving,
packing table, two AR barriers placed at random), one start and one goal per
layout. The shortest-path model on the same triples is timed for
comparison. Medians of several runs, at each of ``--threads``; writes
``benchmarks/results/generator_speed.json``.

    python benchmarks/generator_speed.py [--model models/walking.pt] [--repeats 3] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import torch

from _common import machine, median_seconds
from legibml.errors import ConfigError
from legibml.human import LearnedModel, ShortestPathModel
from legibml.scene import Scene, stack_scenes

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=ROOT / "models" / "walking.pt")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to time at")
    args = parser.parse_args()
    model = LearnedModel.load(args.model)
    load = os.getloadavg()[0]
    print(f"machine: {machine()}; load {load:.2f}")
    print(f"model: {args.model.name}: {model.waypoints} segments, {model.iterations} L-BFGS iterations at most")
    rng = np.random.default_rng(0)
    starts = torch.as_tensor(rng.uniform(-4, 4, (512, 1, 2)))
    goals = torch.as_tensor(rng.uniform(-4, 4, (512, 1, 2)))
    angle = torch.as_tensor(rng.uniform(0, 2 * np.pi, (512, 1)))
    heading = torch.stack([torch.cos(angle), torch.sin(angle)], -1)  # people already walking

    def free() -> None:
        with torch.no_grad():
            model.plan(None, starts, goals, heading)

    base = Scene.from_file(ROOT / "search" / "scenes" / "warehouse.toml")
    data = base.to_dict()
    data["barriers"] = [{"center": [3.0, 2.5], "size": [1.5, 0.1]}, {"center": [9.0, 2.5], "size": [1.5, 0.1]}]
    scene = Scene.from_dict(data, source="warehouse with two barriers")
    layouts = []
    while len(layouts) < 512:  # the bins stay; the barriers move anywhere with any angle
        try:
            layouts.append(scene.with_layout(barrier_centers=rng.uniform([0.5, 0.5], [11.5, 7.5], (2, 2)),
                                             barrier_angles=rng.uniform(-90, 90, 2)))
        except ConfigError:
            continue
    batch = stack_scenes(layouts)
    goal_index = torch.as_tensor(rng.integers(0, len(scene.item_ids), 512))
    targets = batch.items[torch.arange(512), goal_index][:, None]
    sources = batch.start[:, None]

    def warehouse() -> None:
        with torch.no_grad():
            model.plan(batch, sources, targets)

    def shortest() -> None:
        with torch.no_grad():
            ShortestPathModel(model.clearance).plan(batch, sources, targets)

    runs = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        run = {"threads": threads, "free_seconds": median_seconds(free, repeats=args.repeats),
               "warehouse_seconds": median_seconds(warehouse, repeats=args.repeats),
               "shortest_path_seconds": median_seconds(shortest, repeats=args.repeats)}
        run["ratio"] = run["warehouse_seconds"] / run["shortest_path_seconds"]
        runs.append(run)
        print(f"{threads} thread(s): free space, 512 (start, heading, goal) triples: learned "
              f"{run['free_seconds']:.3f} s; warehouse, 512 layouts x 1 start x 1 goal: learned "
              f"{run['warehouse_seconds']:.3f} s, shortest-path {run['shortest_path_seconds']:.3f} s "
              f"({run['ratio']:.1f}x)")
    out = {"machine": machine(), "load_1min_start": load, "load_1min_end": os.getloadavg()[0],
           "repeats": args.repeats, "model": args.model.name, "segments": model.waypoints,
           "iterations": model.iterations, "runs": runs}
    path = ROOT / "benchmarks" / "results" / "generator_speed.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
