"""QD score above the baseline, coverage and the best and mean elite of each search algorithm, same wall clock.

A search job (default `search/tabletop.toml`: six cubes, up to two AR
barriers, archive over min item distance × active barriers; ``--config``
another, e.g. `search/warehouse.toml`) with a human model (default: the
job's own), each algorithm given the same seconds, over several seeds, with
the job's objective (the shipped jobs': the expected objective). Prints
every seed's figures, then medians over seeds with their range and the
ratio of each algorithm's QD score above the baseline (`report.json`'s
``qd_above_baseline``: each elite's objective minus the baseline layout's,
at least 0) to MAP-Elites', and whether it beats MAP-Elites' mean elite and
best on every seed. Writes `benchmarks/results/search_algorithms_<job>.json`.

    python benchmarks/search_algorithms.py [--config search/tabletop.toml] [--model M] [--seconds 60]
        [--seeds 3] [--algorithms ...] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
from pathlib import Path

import torch

from _common import machine, model_argument, timed_config, warm_up
from legibml.configfile import relative_to
from legibml.search import ALGORITHMS, load_search_config, run_search

ROOT = Path(__file__).resolve().parents[1]


KEYS = ("qd_above_baseline", "qd_score", "coverage", "mean_elite_objective", "best_objective", "evaluations",
        "search_seconds")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "search" / "tabletop.toml", help="the search job")
    parser.add_argument("--model", default=None, help="the human model (default: the job's)")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS),
                        help="algorithms to run (ratios need 'map-elites')")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    path = args.config.resolve()
    base = load_search_config(path)
    model = model_argument(args.model) if args.model else str(relative_to(path, base.model)) \
        if base.model.endswith(".pt") else base.model
    print(f"machine: {machine()}")
    print(f"job: {path.name}, model {Path(model).name}, {args.seconds:g} s per run, {args.seeds} seeds")
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        warm_up(path, base, Path(tmp), args.algorithms)
        for name in args.algorithms:
            runs = []
            for seed in range(args.seeds):
                config = timed_config(base, args.seconds, model=model, seed=seed, algorithm=name)
                result = run_search(path, output=Path(tmp) / f"{name}-{seed}", progress=False, config=config,
                                    log=lambda _: None)
                runs.append(result.report)
                r = result.report
                print(f"  {name} seed {seed}: QD above baseline {r['qd_above_baseline']:.1f}, coverage "
                      f"{r['coverage']:.3f}, mean elite {r['mean_elite_objective']:.3f}, best {r['best_objective']:.3f} "
                      f"(found at evaluation {r['best_found_at']} of {r['evaluations']})", flush=True)
            seeds = {key: [float(r[key]) if r[key] is not None else float("nan") for r in runs] for key in KEYS}
            rows[name] = {"seeds": seeds, "median": {key: statistics.median(v) for key, v in seeds.items()},
                          "baseline": runs[0]["baseline_objective"], "ceiling": runs[0]["ceiling"],
                          "objective": runs[0]["objective"]}
    ref = rows.get("map-elites")
    for row in rows.values():
        if ref is not None:
            row["qd_above_baseline_to_map_elites"] = row["median"]["qd_above_baseline"] / max(
                ref["median"]["qd_above_baseline"], 1e-12)
            row["beats_map_elites_every_seed"] = {
                key: all(a > b for a, b in zip(row["seeds"][key], ref["seeds"][key]))
                for key in ("mean_elite_objective", "best_objective")}
    first = next(iter(rows.values()))
    print(f"\nbaseline objective {first['baseline']:.3f} of a ceiling of {first['ceiling']:g}")
    print("| algorithm | QD above baseline (range) | × MAP-Elites' | coverage | mean elite (range) | best (range) "
          "| evaluations | search s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, row in rows.items():
        med = row["median"]

        def span(key: str, digits: int = 1, seeds: dict = row["seeds"]) -> str:
            return f"{min(seeds[key]):.{digits}f}–{max(seeds[key]):.{digits}f}"

        print(f"| {name} | {med['qd_above_baseline']:.0f} ({span('qd_above_baseline', 0)}) | "
              f"{row.get('qd_above_baseline_to_map_elites', float('nan')):.2f} | {med['coverage']:.3f} | "
              f"{med['mean_elite_objective']:.1f} ({span('mean_elite_objective')}) | {med['best_objective']:.1f} "
              f"({span('best_objective')}) | {med['evaluations']:.0f} | {med['search_seconds']:.0f} |")
    out = ROOT / "benchmarks" / "results" / f"search_algorithms_{path.stem}.json"
    out.write_text(json.dumps({"machine": machine(), "threads": torch.get_num_threads(), "load": os.getloadavg()[0],
                               "job": path.name, "model": model, "seconds": args.seconds, "algorithms": rows},
                              indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
