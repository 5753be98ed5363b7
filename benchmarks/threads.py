"""The thread policy of the ``legibml`` command, measured: one batch of tabletop layouts under the learned model.

Times ``LayoutProblem.compute`` (what a search iteration runs) on 32
random tabletop layouts with ``models/reaching.pt`` at 1 and 2 torch threads,
median of 3 runs after a warm-up, and prints the machine's load average
beside each figure. ``legibml`` runs with one thread unless ``--threads`` or
``$LEGIBML_THREADS`` says otherwise.

    python benchmarks/threads.py
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from _common import median_seconds
from legibml.human import resolve_human
from legibml.scene import Scene
from legibml.search import LayoutEncoding, LayoutProblem

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    scene = Scene.from_file(ROOT / "search" / "scenes" / "tabletop.toml")
    setup = resolve_human(scene, ROOT / "models" / "reaching.pt")
    encoding = LayoutEncoding(scene, barriers=2, barrier_size=(0.1, 0.02))
    problem = LayoutProblem(scene, setup.model, encoding, ["min_item_distance", "active_barriers"], beta=setup.beta)
    x = encoding.sample(32, 0)
    feasible = int(encoding.feasible(x).sum())
    rows = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        seconds = median_seconds(lambda: problem.compute(x), repeats=3, warmup=1)
        load = os.getloadavg()[0]
        rows.append({"threads": threads, "seconds": seconds, "feasible_layouts": feasible, "load_1min": load})
        print(f"{threads} torch thread(s): {seconds:.2f} s for 32 layouts ({feasible} feasible), "
              f"{feasible / seconds:.1f} feasible layouts/s; load average {load:.2f} on {os.cpu_count()} cores")
    print(f"ratio 2 threads / 1 thread: {rows[1]['seconds'] / rows[0]['seconds']:.2f}")
    out = ROOT / "benchmarks" / "results"
    out.mkdir(exist_ok=True)
    (out / "threads.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
