"""One reach that never ends: the stream's cost per line must not grow with the reach's length.

The shipped tabletop scene and reaching model (the predictor's defaults:
the tabulated costs-to-go, every goal valid); one ``{"reset": true,
"start": ...}`` line, then ``--lines`` observation lines at 100 Hz of a hand
circling 5 cm above the table at 0.31 m/s, always above the onset speed, so
that the reach never ends. Each line goes through
:func:`legibml.stream.handle` (JSON in, the belief's JSON out) and is timed;
the script prints the median µs per line over the 1,000 lines up to each
power of ten (1e3, 1e4, 1e5 lines; 1e6 with ``--lines 1000000``), the
median of ``--repeats`` runs, with
torch's thread count and the machine's load, and writes them to
``benchmarks/results/endless_reach.json``. Run it against another
checkout's ``legibml`` (``PYTHONPATH=<checkout>``) to compare.

    python benchmarks/endless_reach.py [--lines 100000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from pathlib import Path

import torch

from _common import machine
from legibml.human import LearnedModel
from legibml.predictor import GoalPredictor
from legibml.stream import handle

ROOT = Path(__file__).resolve().parents[1]
RATE = 100.0  # Hz
RADIUS = 0.05  # m, around the middle of the hand rest and the cubes
PERIOD = 1.0  # s a turn: 0.31 m/s
WINDOW = 1000  # lines timed before each checkpoint


def run(lines: int) -> list[tuple[int, float]]:
    """One endless reach of ``lines`` observation lines: (line count, median µs per line of the last
    :data:`WINDOW`) at each power of ten."""
    predictor = GoalPredictor.load(LearnedModel.load(ROOT / "models" / "reaching.pt"),
                                   ROOT / "search" / "scenes" / "tabletop.toml")
    centre = (0.2, 0.15)
    start = [centre[0] + RADIUS, centre[1], 0.05]
    handle(predictor, json.dumps({"reset": True, "start": start, "t": 0.0}), 1)
    checkpoints = [n for n in (10**3, 10**4, 10**5, 10**6) if n <= lines]
    times: list[float] = []
    rows = []
    for k in range(1, lines + 1):
        t = k / RATE
        angle = 2 * math.pi * t / PERIOD
        line = json.dumps({"t": t, "position": [centre[0] + RADIUS * math.cos(angle),
                                                centre[1] + RADIUS * math.sin(angle), 0.05]})
        t0 = time.perf_counter()
        reply = handle(predictor, line, k + 1)
        times.append(time.perf_counter() - t0)
        if k in checkpoints:
            assert reply.get("reaching") is True, reply  # one reach throughout
            rows.append((k, 1e6 * statistics.median(times[-WINDOW:])))
        if len(times) > WINDOW:
            del times[:-WINDOW]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lines", type=int, default=100_000, help="observation lines (default 1e5)")
    parser.add_argument("--repeats", type=int, default=3, help="runs; each figure is their median (default 3)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    load = os.getloadavg()[0]
    runs = [run(args.lines) for _ in range(args.repeats)]
    rows = [(k, statistics.median(r[i][1] for r in runs)) for i, (k, _) in enumerate(runs[0])]
    goals = len(GoalPredictor.load(LearnedModel.load(ROOT / "models" / "reaching.pt"),
                                   ROOT / "search" / "scenes" / "tabletop.toml").goals)
    print(f"one endless reach, tabletop, reaching model, {goals} goals; {machine()}; median of {args.repeats} runs; "
          f"load average {load:.2f} at the start, {os.getloadavg()[0]:.2f} at the end")
    print("| lines | median µs per line (last 1,000) | each run |")
    print("| --- | --- | --- |")
    for i, (k, micro) in enumerate(rows):
        print(f"| {k:,} | {micro:.0f} | {' / '.join(f'{r[i][1]:.0f}' for r in runs)} |")
    out = {"machine": machine(), "goals": goals, "load_1min_start": load, "load_1min_end": os.getloadavg()[0],
           "window": WINDOW, "repeats": args.repeats,
           "rows": [{"lines": k, "median_us": micro, "runs_us": [r[i][1] for r in runs]}
                    for i, (k, micro) in enumerate(rows)]}
    path = ROOT / "benchmarks" / "results" / "endless_reach.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
