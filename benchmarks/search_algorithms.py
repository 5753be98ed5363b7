"""QD score, coverage and best objective of each search algorithm under the same wall-clock budget.

A search job (default `search/tabletop.toml`: six cubes, up to two AR
barriers, archive over min item distance × active barriers; ``--config``
another, e.g. `search/tabletop-tung2023-measures.toml`) with a human model
(default: the learned reaching model), each algorithm given the same
seconds, over several seeds. Prints every seed's QD score, coverage, mean
elite objective and best objective, then medians over seeds with their
range, and ratios to ``tung2023`` (Tung et al. 2023, Algorithms 1 and 2).

    python benchmarks/search_algorithms.py [--config search/tabletop.toml] [--model models/reaching.pt] [--seconds 30]
        [--seeds 3] [--algorithms ...]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from _common import machine, model_argument, timed_config, warm_up
from legibml.search import ALGORITHMS, load_search_config, run_search

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "search" / "tabletop.toml", help="the search job")
    parser.add_argument("--model", default=str(ROOT / "models" / "reaching.pt"))
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS),
                        help="algorithms to run (ratios need 'seed')")
    args = parser.parse_args()
    path = args.config.resolve()
    base = load_search_config(path)
    print(f"machine: {machine()}")
    print(f"job: {path.name}, model {Path(args.model).name}, {args.seconds:g} s per run, {args.seeds} seeds")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        warm_up(path, base, Path(tmp), args.algorithms)
        for name in args.algorithms:
            runs = []
            for seed in range(args.seeds):
                config = timed_config(base, args.seconds, model=model_argument(args.model), seed=seed, algorithm=name)
                result = run_search(path, output=Path(tmp) / f"{name}-{seed}", progress=False, config=config,
                                    log=lambda _: None)
                runs.append(result.report)
            keys = ("qd_score", "coverage", "mean_elite_objective", "best_objective", "evaluations", "search_seconds")
            values = {key: [float(r[key]) if r[key] is not None else float("nan") for r in runs] for key in keys}
            rows[name] = {key: statistics.median(v) for key, v in values.items()}
            rows[name]["spread"] = {key: (min(v), max(v)) for key, v in values.items()}
            rows[name]["baseline"] = runs[0]["baseline_objective"]
            for seed, r in enumerate(runs):
                print(f"  {name} seed {seed}: QD {r['qd_score']:.1f}, coverage {r['coverage']:.3f}, mean elite "
                      f"{r['mean_elite_objective']:.3f}, best {r['best_objective']:.3f} (found at evaluation "
                      f"{r['best_found_at']} of {r['evaluations']})", flush=True)
    ref = rows.get("tung2023")
    print(f"\nbaseline (colour-grouped layout) objective: {next(iter(rows.values()))['baseline']:.3f}")
    print("| algorithm | QD score (range) | × tung2023's | coverage | mean elite objective | best objective (range) "
          "| evaluations | search s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, row in rows.items():
        ratio = row["qd_score"] / ref["qd_score"] if ref and ref["qd_score"] else float("nan")
        qd, best = row["spread"]["qd_score"], row["spread"]["best_objective"]
        print(f"| {name} | {row['qd_score']:.1f} ({qd[0]:.0f}–{qd[1]:.0f}) | {ratio:.2f} | {row['coverage']:.3f} | "
              f"{row['mean_elite_objective']:.3f} | {row['best_objective']:.3f} ({best[0]:.1f}–{best[1]:.1f}) | "
              f"{row['evaluations']:.0f} | {row['search_seconds']:.0f} |")


if __name__ == "__main__":
    main()
