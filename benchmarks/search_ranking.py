"""Does the search's objective rank its layouts as people would? A timed tabletop search, checked independently.

Runs the shipped tabletop job (`search/tabletop.toml`, the learned reaching model, the expected objective on
the scene's seeded draws) through `legibml search` with a wall-clock budget (a copy of the config with
`[budget] seconds`, its paths made absolute), then scores its best elites through `legibml score --draws K
--draw-seed S --json` with another seed than the search's: independent draws of the calibrated distribution,
people the search did not see. Prints and writes (`benchmarks/results/search_ranking.json`): the search's
layouts per second, its best against the ceiling and the baseline, the share of its elites outside the
model's domain, and Spearman's rank correlation between the top elites' objective and their independent
goal-prediction accuracy at each fraction (and their independent objective).

    python benchmarks/search_ranking.py [--seconds 60] [--top 20] [--threads 2] [--draws 256] [--draw-seed 1]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd
import tomli_w
from scipy.stats import spearmanr

from _common import machine
from legibml.cli import main as legibml
from legibml.configfile import read_config_file

ROOT = Path(__file__).resolve().parents[1]
JOB = ROOT / "search" / "tabletop.toml"
OUT = ROOT / "benchmarks" / "results" / "search_ranking.json"


def timed_job(folder: Path, seconds: float, seed: int, algorithm: str | None) -> Path:
    """A copy of the tabletop job with a wall-clock budget, its paths absolute, writing into ``folder``."""
    data = read_config_file(JOB)
    data["scene"] = str((JOB.parent / data["scene"]).resolve())
    data["model"] = str((JOB.parent / data["model"]).resolve())
    data["output"] = str(folder / "out")
    data["seed"] = seed
    data["budget"] = {"seconds": float(seconds), "iterations": 1_000_000}  # the seconds decide
    if algorithm is not None:
        data["algorithm"]["name"] = algorithm
    path = folder / "job.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def score(scene: Path, draws: int, seed: int) -> dict:
    """``legibml score SCENE --draws K --draw-seed S --json``, in this process."""
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        assert legibml(["score", str(scene), "--draws", str(draws), "--draw-seed", str(seed), "--json"]) == 0
    return json.loads(buffer.getvalue())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--top", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--draws", type=int, default=256)
    parser.add_argument("--draw-seed", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0, help="the search's seed")
    parser.add_argument("--algorithm", default=None, help="replaces the job's algorithm")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        job = timed_job(folder, args.seconds, args.seed, args.algorithm)
        run = subprocess.run([sys.executable, "-m", "legibml", "--threads", str(args.threads), "search", str(job)],
                             capture_output=True, text=True, check=False)
        if run.returncode != 0:
            raise SystemExit(f"legibml search failed:\n{run.stderr}")
        out = folder / "out"
        report = json.loads((out / "report.json").read_text())
        archive = pd.read_csv(out / "archive.csv")  # sorted by objective, best first
        top = archive.head(args.top)
        rows = []
        for index, objective in zip(top["index"], top["objective"]):
            checked = score(out / "elites" / f"cell-{int(index)}.toml", args.draws, args.draw_seed)
            rows.append({"cell": int(index), "objective": float(objective),
                         "independent_objective": checked["objective"],
                         "accuracy": {str(r["fraction"]): r["accuracy"] for r in checked["prediction_accuracy"]}})
        fractions = list(rows[0]["accuracy"])
        values = [r["objective"] for r in rows]
        result = {
            "machine": machine(), "threads": args.threads, "load": os.getloadavg()[0], "seconds": args.seconds,
            "algorithm": report["algorithm"], "seed": args.seed, "draws": args.draws, "draw_seed": args.draw_seed,
            "evaluations": report["evaluations"], "search_seconds": report["search_seconds"],
            "layouts_per_second": report["evaluations"] / report["search_seconds"],
            "ceiling": report["ceiling"], "best": report["best_objective"], "baseline": report["baseline_objective"],
            "best_of_ceiling": report["best_objective"] / report["ceiling"], "elites": report["elites"],
            "qd_above_baseline": report["qd_above_baseline"], "out_of_domain": report["out_of_domain"],
            "objective": report["objective"], "top": len(rows),
            "spearman_accuracy": {f: float(spearmanr(values, [r["accuracy"][f] for r in rows]).correlation)
                                  for f in fractions},
            "spearman_independent_objective": float(spearmanr(values, [r["independent_objective"]
                                                                       for r in rows]).correlation),
            "rows": rows,
        }
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=2))
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
