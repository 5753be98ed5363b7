"""A newcomer's first run, measured: ``legibml --help``, and loading the predictor on a cold and a warm cache.

Each figure is a fresh process, as a person's first commands are. With a
new, empty ``$NUMBA_CACHE_DIR`` in a temporary folder (so the checkout's
own caches are not used), it times

* ``legibml --help`` (``python -m legibml --help``), median of 5;
* ``GoalPredictor.load("models/reaching.pt", scene="search/scenes/tabletop.toml")``
  on the empty cache, once: what the first ``legibml predict`` after an
  install waits for, its compile included (the process's imports apart);
* the same on the now warm cache, median of 3;
* with ``--demo``, ``legibml demo --quiet`` on another empty cache, once, and
  on its warm cache, once;
* ``legibml compile --quiet`` on a third empty cache, once, then on the
  cache it filled ``GoalPredictor.load`` (and with ``--demo`` the demo),
  once: what a newcomer waits for who runs the README's commands;

at ``--threads`` torch threads (default 1, as the ``legibml`` command
runs), and prints each figure with the machine's load average; the
results go to ``benchmarks/results/first_run.json``. The issue's targets:
``--help`` within 1 s, the first load within 5 s, the first demo within 90 s.

    python benchmarks/first_run.py [--demo] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from legibml.compiled import MESSAGE

ROOT = Path(__file__).resolve().parents[1]

#: What one process runs to load the predictor: it prints its imports' and the load's seconds as JSON.
LOAD = """
import json, sys, time
start = time.perf_counter()
import torch
torch.set_num_threads(int(sys.argv[1]))
from legibml import GoalPredictor
imported = time.perf_counter()
GoalPredictor.load("models/reaching.pt", scene="search/scenes/tabletop.toml")
print(json.dumps({"import_seconds": imported - start, "load_seconds": time.perf_counter() - imported,
                  "threads": torch.get_num_threads()}))
"""


def _run(command: list[str], cache: Path, threads: int) -> dict[str, Any]:
    """Run ``command`` in a fresh process on the numba cache ``cache``: its wall seconds, whether it said it
    compiled (``legibml compile``: whether it counted a loop compiled), the load average after it, and what it
    printed as JSON (if it did)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "LEGIBML_THREADS": str(threads)}
    start = time.perf_counter()
    job = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - start
    if job.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed:\n{job.stderr[-2000:]}")
    row: dict[str, Any] = {"wall_seconds": wall, "compiled": MESSAGE in job.stderr, "load_1min": os.getloadavg()[0]}
    last = job.stdout.strip().splitlines()[-1] if job.stdout.strip() else ""
    if last.startswith("{"):
        row.update(json.loads(last))
    elif " loops compiled in " in last:  # legibml compile's last line: "N loops compiled in S s; cached in ..."
        row["compiled"] = int(last.split()[0]) > 0
    return row


def _median(rows: list[dict[str, Any]], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads of each process (default 1)")
    parser.add_argument("--demo", action="store_true", help="also time legibml demo on a cold and a warm cache")
    args = parser.parse_args()
    legibml = [sys.executable, "-m", "legibml"]
    load = [sys.executable, "-c", LOAD, str(args.threads)]
    report: dict[str, Any] = {"cores": os.cpu_count(), "threads": args.threads, "python": sys.version.split()[0]}
    with tempfile.TemporaryDirectory(prefix="legibml-first-run-") as tmp:
        cache = Path(tmp) / "numba"
        cache.mkdir()
        helps = [_run([*legibml, "--help"], cache, args.threads) for _ in range(5)]
        report["help"] = {"median_seconds": _median(helps, "wall_seconds"), "runs": helps}
        print(f"legibml --help           {report['help']['median_seconds']:6.2f} s (median of 5; "
              f"load {helps[-1]['load_1min']:.2f})")
        cold = _run(load, cache, args.threads)
        report["load_cold"] = cold
        print(f"GoalPredictor.load cold  {cold['load_seconds']:6.2f} s, imports {cold['import_seconds']:.2f} s, "
              f"process {cold['wall_seconds']:.2f} s; said it compiled: {cold['compiled']} (load {cold['load_1min']:.2f})")
        warm = [_run(load, cache, args.threads) for _ in range(3)]
        report["load_warm"] = {"median_load_seconds": _median(warm, "load_seconds"),
                               "median_import_seconds": _median(warm, "import_seconds"),
                               "median_wall_seconds": _median(warm, "wall_seconds"), "runs": warm}
        print(f"GoalPredictor.load warm  {report['load_warm']['median_load_seconds']:6.2f} s, imports "
              f"{report['load_warm']['median_import_seconds']:.2f} s, process "
              f"{report['load_warm']['median_wall_seconds']:.2f} s (median of 3); said it compiled: "
              f"{any(r['compiled'] for r in warm)} (load {warm[-1]['load_1min']:.2f})")
        if args.demo:
            demo_cache = Path(tmp) / "numba-demo"
            demo_cache.mkdir()
            demo = [*legibml, "demo", "--quiet", "--out", str(Path(tmp) / "demo")]
            report["demo_cold"] = _run(demo, demo_cache, args.threads)
            report["demo_warm"] = _run(demo, demo_cache, args.threads)
            for kind in ("cold", "warm"):
                row = report[f"demo_{kind}"]
                print(f"legibml demo {kind:<4}        {row['wall_seconds']:6.2f} s; said it compiled: {row['compiled']} "
                      f"(load {row['load_1min']:.2f})")
        compile_cache = Path(tmp) / "numba-compile"
        compile_cache.mkdir()
        after: dict[str, Any] = {"compile": _run([*legibml, "compile", "--quiet"], compile_cache, args.threads)}
        after["load"] = _run(load, compile_cache, args.threads)
        if args.demo:
            after["demo"] = _run([*legibml, "demo", "--quiet", "--out", str(Path(tmp) / "demo-compiled")],
                                 compile_cache, args.threads)
        report["after_compile"] = after
        print(f"legibml compile          {after['compile']['wall_seconds']:6.2f} s (load {after['compile']['load_1min']:.2f})")
        for key in ("load", "demo"):
            if key in after:
                seconds = after[key]["load_seconds" if key == "load" else "wall_seconds"]
                print(f"  then {key:<18s} {seconds:6.2f} s; said it compiled: {after[key]['compiled']}")
    print(f"{report['cores']} cores, {args.threads} torch thread(s), Python {report['python']}")
    out = ROOT / "benchmarks" / "results"
    out.mkdir(exist_ok=True)
    (out / "first_run.json").write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
