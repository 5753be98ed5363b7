"""One scene, a task of 12 subtasks in 3 chains of 4 (34,650 valid orderings).

Times the DP objective on one layout (both start modes) and, for scale, the
literal reference on its first orderings, extrapolated to all of them.
Writes ``benchmarks/results/large_task.json``.

    python benchmarks/large_task.py [--repeats 5] [--reference-orderings 20]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from _common import machine, median_seconds
from legibml.errors import ConfigError
from legibml.human import ShortestPathModel
from legibml.legibility import TaskObjective
from legibml.scene import Scene
from legibml.task import mask_indices

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test suite's slow reference
from tests.reference import step_legibility  # noqa: E402


def twelve_item_scene(rng: np.random.Generator, start_mode: str) -> Scene:
    """A 1.2 m x 0.8 m table with 12 cubes at random places, 2 barriers, 3 chains of 4."""
    names = [f"cube-{i:02d}" for i in range(12)]
    while True:
        data = {
            "workspace": {"bounds": [[0.0, 0.0], [1.2, 0.8]], "start": [0.6, 0.05]},
            "items": [{"id": n, "position": rng.uniform([0.05, 0.25], [1.15, 0.75]).tolist(), "size": [0.05, 0.05]}
                      for n in names],
            "barriers": [{"center": rng.uniform([0.2, 0.15], [1.0, 0.4]).tolist(), "size": [0.2, 0.02],
                                   "angle": float(rng.uniform(-90, 90))} for _ in range(2)],
            "task": {"subtasks": names, "precedence": [names[0:4], names[4:8], names[8:12]], "start_mode": start_mode},
            "human": {"clearance": 0.02},
        }
        try:
            return Scene.from_dict(data, source="<12 subtasks, 3 chains of 4>")
        except ConfigError:
            continue


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--reference-orderings", type=int, default=20)
    args = parser.parse_args()
    print(f"machine: {machine()}")
    rows = []
    for mode in ("fixed", "previous-goal"):
        scene = twelve_item_scene(np.random.default_rng(1), mode)
        model = ShortestPathModel(scene.clearance)
        t0 = time.perf_counter()
        objective = TaskObjective.from_scene(scene)
        setup = time.perf_counter() - t0
        batch = scene.to_batch()

        def run(objective: TaskObjective = objective, batch=batch, model=model) -> None:
            with torch.no_grad():
                objective(batch, model)

        seconds = median_seconds(run, repeats=args.repeats)
        with torch.no_grad():
            value = float(objective(batch, model)[0])
        n = scene.task.count_orderings()
        # The literal reference on the first orderings, extrapolated.
        t0 = time.perf_counter()
        positions = scene.item_positions[scene.goal_indices()]
        for ordering in itertools.islice(scene.task.orderings(), args.reference_orderings):
            done, start = 0, scene.start
            for subtask in ordering:
                step_legibility(scene, model, start, mask_indices(scene.task.valid_goals(done)))
                done |= 1 << subtask
                if mode == "previous-goal":
                    start = positions[subtask]
        per_ordering = (time.perf_counter() - t0) / args.reference_orderings
        print(f"start mode {mode}: {n} valid orderings, {len(objective.groups)} state groups; "
              f"objective {value:.4f}")
        print(f"  DP objective: {seconds:.3f} s (median of {args.repeats}), task DP setup {setup:.3f} s; "
              f"literal reference ~{per_ordering * n:.0f} s (extrapolated from {args.reference_orderings} "
              f"orderings), {per_ordering * n / seconds:.0f}x")
        rows.append({"start_mode": mode, "orderings": n, "state_groups": len(objective.groups), "objective": value,
                     "dp_seconds": seconds, "setup_seconds": setup, "literal_seconds_extrapolated": per_ordering * n,
                     "reference_orderings": args.reference_orderings})
    out = {"machine": machine(), "load_1min": os.getloadavg()[0], "repeats": args.repeats, "modes": rows}
    path = Path(__file__).resolve().parent / "results" / "large_task.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
