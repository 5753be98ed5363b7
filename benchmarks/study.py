"""A shipped study through the command line a user runs, with its wall time, threads and load.

``reused_episode_files`` says how many (row, kind) results the run found
done in OUT (its seconds then leave their work out).

Runs ``legibml --threads N study CONFIG --json --out OUT`` (a rerun into the
same OUT reuses its searched layouts and episodes), and writes the reports
with the run's machine, threads, load and seconds to
``benchmarks/results/study_<study>.json``, from which ``benchmarks/tables.py``
renders the tables of ``benchmarks/RESULTS.md``.

    python benchmarks/study.py [--config studies/tabletop.toml] [--out out/study-tabletop] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch
from _common import machine

from legibml.configfile import relative_to
from legibml.study import load_study_config

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "studies" / "tabletop.toml")
    parser.add_argument("--out", type=Path, default=None, help="the study's output folder (default the config's)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--episodes", type=int, default=None)
    args = parser.parse_args()
    command = [sys.executable, "-m", "legibml", "--threads", str(args.threads), "study", str(args.config), "--json",
               "--quiet"]
    if args.out is not None:
        command += ["--out", str(args.out)]
    if args.episodes is not None:
        command += ["--episodes", str(args.episodes)]
    torch.set_num_threads(args.threads)
    folder = args.out if args.out is not None else relative_to(args.config, load_study_config(args.config).output)
    reused = len(list((folder / "episodes").glob("*.json"))) if (folder / "episodes").is_dir() else 0
    load = os.getloadavg()[0]
    started = time.perf_counter()
    done = subprocess.run(command, check=True, capture_output=True, text=True, cwd=ROOT)
    seconds = time.perf_counter() - started
    reports = [json.loads(line) for line in done.stdout.splitlines() if line.strip()]
    study = reports[0]["study"]
    out = {"command": " ".join(["legibml", *command[3:]]), "config": str(Path(args.config).resolve().relative_to(ROOT)),
           "machine": machine(), "threads": args.threads, "load": load, "seconds": seconds,
           "reused_episode_files": reused, "reports": reports}
    path = ROOT / "benchmarks" / "results" / f"study_{study}.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path} ({seconds:.0f} s)")


if __name__ == "__main__":
    main()
