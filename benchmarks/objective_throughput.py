"""Scenes per second of the batched objective against the literal reference.

The tabletop scene (6 cubes, 2 barriers, 36 valid orderings) with
random valid layouts, the shortest-path human model. The batched objective
(DP over task states, one tensor call per batch) is timed at batch 1, 64 and
512; the reference (`enumerated_objective`: a Python loop over scenes, every
valid ordering enumerated, the model called once per step) is timed the same
way on a few layouts in the same run: after a warm-up call, the median of
several runs. The public peer's per-layout numpy metric
(``peer_metric.py``, cairo-robotics/tabletop_workspace_opt's algorithm
re-implemented) is timed on the same layouts in the same run, for the
batched objective's ratio to it. A cProfile of batch 512 then gives the time of each stage
(planning, observing, the cost-to-go from the observed points, the
posterior with EnvLegibility; inside them the compiled loops of the graph
and the routes, and the barrier merging). Prints the figures and their ratios, and writes them to
``benchmarks/results/objective_throughput.json`` (``RESULTS.md``'s table is
generated from it: ``python benchmarks/tables.py``).

    python benchmarks/objective_throughput.py [--reference-scenes 8] [--peer-scenes 64] [--repeats 5] [--threads 2]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import sys
from pathlib import Path

import numpy as np
import torch

from _common import machine, median_seconds, random_layouts
from peer_metric import peer_loss
from legibml.human import ShortestPathModel
from legibml.legibility import TaskObjective
from legibml.scene import Scene, stack_scenes

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test suite's slow reference
from tests.reference import enumerated_objective  # noqa: E402

SCENE = Path(__file__).resolve().parents[1] / "search" / "scenes" / "tabletop-barriers.toml"

#: The stages profiled: (label, source file ending, function name).
STAGES = [
    ("plan (ξ* from the starts)", "shortest_path.py", "plan"),
    ("observe (Q at the fractions)", "shortest_path.py", "observe"),
    ("cost-to-go from Q", "shortest_path.py", "cost_to_go"),
    ("goal posterior and EnvLegibility", "posterior.py", "exact_env_legibility"),
    ("inside plan: the visibility graph (compiled)", "shortest_path.py", "_connect"),
    ("inside plan and cost-to-go: the routes (compiled)", "shortest_path.py", "_route"),
    ("inside plan: barrier merging", "batch.py", "_merge_index"),
]


def stage_profile(objective: TaskObjective, batch, model, calls: int = 5) -> tuple[float, list[dict]]:
    """Seconds per call of the whole objective and of each stage, under cProfile."""
    profiler = cProfile.Profile()
    with torch.no_grad():
        profiler.enable()
        for _ in range(calls):
            objective(batch, model)
        profiler.disable()
    stats = pstats.Stats(profiler).stats  # {(file, line, name): (calls, primitive, tottime, cumtime, callers)}
    cumulative = {(Path(f).name, name): row[3] for (f, _, name), row in stats.items()}
    total = sum(t for (f, name), t in cumulative.items() if f == "objective.py" and name == "evaluate")
    return total / calls, [{"stage": label, "seconds": cumulative.get((f, name), 0.0) / calls}
                           for label, f, name in STAGES]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference-scenes", type=int, default=8)
    parser.add_argument("--peer-scenes", type=int, default=64, help="layouts the peer's metric is timed on")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the machine's 2 cores)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "objective_throughput.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    scene = Scene.from_file(SCENE)
    model = ShortestPathModel(scene.clearance)
    objective = TaskObjective.from_scene(scene)
    rng = np.random.default_rng(0)
    layouts = random_layouts(scene, 512, rng)
    print(f"machine: {machine()}")
    print(f"scene: {SCENE.name}: {len(scene.item_ids)} items, {len(scene.spec.barriers)} barriers, "
          f"{scene.task.count_orderings()} valid orderings, {len(objective.groups)} state groups")

    ref_scenes = layouts[: args.reference_scenes]
    reference: list[float] = []

    def run_reference() -> None:
        reference[:] = enumerated_objective(ref_scenes, model)

    ref_seconds = median_seconds(run_reference, repeats=max(1, args.repeats // 2))
    ref_rate = len(ref_scenes) / ref_seconds
    print(f"reference (enumerate orderings, loop over scenes): {ref_rate:8.2f} scenes/s  ({len(ref_scenes)} scenes)")

    with torch.no_grad():
        check = objective(stack_scenes(ref_scenes), model).numpy()
    agreement = float(np.abs(check - np.array(reference)).max())
    print(f"max |batched - reference| on those scenes: {agreement:.2e}")

    peer_scenes = [(np.asarray(s.start), np.asarray(s.item_positions)) for s in layouts[: args.peer_scenes]]

    def run_peer() -> None:
        for start, items in peer_scenes:
            peer_loss(start, items)

    peer_rate = len(peer_scenes) / median_seconds(run_peer, repeats=max(1, args.repeats // 2))
    print(f"peer's per-layout metric (numpy, straight lines): {peer_rate:8.1f} scenes/s  ({len(peer_scenes)} scenes)")

    rows = [{"what": f"reference ({len(ref_scenes)} layouts)", "batch": len(ref_scenes), "scenes_per_second": ref_rate,
             "ratio": 1.0, "peer_ratio": ref_rate / peer_rate},
            {"what": f"peer's per-layout metric ({len(peer_scenes)} layouts)", "batch": 1,
             "scenes_per_second": peer_rate, "ratio": peer_rate / ref_rate, "peer_ratio": 1.0}]
    for size in (1, 64, 512):
        batch = stack_scenes(layouts[:size])

        def run(batch=batch) -> None:
            with torch.no_grad():
                objective(batch, model)

        seconds = median_seconds(run, repeats=args.repeats)
        rate = size / seconds
        print(f"batched, batch {size:4d}: {rate:10.1f} scenes/s  (median {seconds * 1e3:8.2f} ms)  "
              f"{rate / ref_rate:8.1f}x reference  {rate / peer_rate:6.1f}x the peer's metric")
        rows.append({"what": f"batched, batch {size}", "batch": size, "scenes_per_second": rate,
                     "ratio": rate / ref_rate, "peer_ratio": rate / peer_rate})
    total, stages = stage_profile(objective, stack_scenes(layouts), model)
    print(f"profile of batch 512 (cProfile, {total * 1e3:.1f} ms a call under it):")
    for row in stages:
        print(f"  {row['stage']:45s} {row['seconds'] * 1e3:7.1f} ms  {row['seconds'] / total:5.0%}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": machine(), "load_1min": os.getloadavg()[0], "scene": SCENE.name,
                                    "max_difference": agreement, "rows": rows,
                                    "profile": {"seconds": total, "stages": stages}}, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
