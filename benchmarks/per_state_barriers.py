"""Barriers per task state against the best static set, at an equal budget: objective and noisy-path accuracy.

For each job (`search/warehouse.toml`, `search/tabletop.toml`) and seed it
runs the job twice at the same budget, counted in layouts scored:

* **static**: the job as shipped, one barrier set for the whole task, for
  `--scale` times the config's `[budget] iterations`;
* **per state**: `[layout] barriers_per_state = true` (`--share` of the
  budget for the per-state phase) with `[budget] evaluations` = the layouts
  the static run scored (see `legibml.search.state_search`);

with the shortest-path model by default; `--model job` runs each job's
own model (the learned walking or reaching one) at the job's
``model_iterations``, and `--jobs` picks the jobs. For each best layout it
prints the objective (the schedule's for per state, as `legibml score` computes it)
and the goal-prediction accuracy on noisy paths at 10 / 20 / 30 %
observed, as `benchmarks/four_conditions.py` computes it
(`legibml.legibility.sampled_prediction_accuracy`: each planned path plus
smooth noise that keeps its end points, `--samples` draws per (state,
goal)), over every human step of every valid ordering, each state's paths
and posterior under the barriers it shows. The noise amplitude is the one
measured on the Kinect held-out reaches (`measured_amplitude`)
or `--amplitude`, for both jobs (no walking spread is measured).

Writes `benchmarks/results/per_state_barriers.json` with the torch thread
count (1) and the machine's load.

    python benchmarks/per_state_barriers.py [--seeds 3] [--scale 4] [--share 0.5] [--model shortest-path | job]
        [--jobs warehouse tabletop] [--samples 32] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from _common import machine, model_argument, warm_up
from four_conditions import FRACTIONS

from legibml.configfile import relative_to
from legibml.errors import ConfigError
from legibml.evaluation import trajectory_spread
from legibml.human import HumanModel, load_model, resolve_human
from legibml.legibility import ScheduleObjective, TaskObjective, sampled_prediction_accuracy, true_goal_weights
from legibml.scene import Scene
from legibml.search import SearchConfig, load_search_config, run_search
from legibml.search.config import BudgetSpec
from legibml.training import load_training_config
from legibml.training.job import load_training_data

ROOT = Path(__file__).resolve().parents[1]
JOBS = ["warehouse", "tabletop"]


def noise_amplitude(model_path: Path, given: float | None, parser: argparse.ArgumentParser) -> tuple[float, str]:
    """The noise amplitude measured on the Kinect reaches (:func:`measured_amplitude`), else ``--amplitude``.

    Exits through ``parser.error`` when neither is there.
    """
    measured = measured_amplitude(model_path)
    if measured is not None:
        return measured
    if given is not None:
        return given, "--amplitude (not measured: Kinect data or learned model missing)"
    parser.error("the Kinect data or the learned model are missing: give the noise amplitude with --amplitude")


def measured_amplitude(model_path: Path) -> tuple[float, str] | None:
    """The noise amplitude of the Kinect held-out reaches about the learned model's optima, and what it came from.

    ``None`` when the data or the model are missing.
    """
    config_path = ROOT / "training" / "reaching.toml"
    try:
        model = load_model(model_path)
        dataset, _, _ = load_training_data(load_training_config(config_path), config_path)
    except (ConfigError, FileNotFoundError, OSError, ValueError) as exc:
        print(f"no measured amplitude ({type(exc).__name__}: {exc})")
        return None
    held_out = dataset.split("test")
    spread = trajectory_spread(held_out, model)
    return spread.amplitude, (f"Kinect held-out split, {len(held_out)} reaches about {model_path.name}'s optima: "
                              f"RMS deviation {spread.rms:.3f} of the chord ({spread.points} points by arc length)")


def noisy_accuracy(scene: Scene, model: HumanModel, beta: float, amplitude: float, samples: int,
                   seed: int) -> list[float]:
    """Accuracy on noisy paths at each of :data:`FRACTIONS`, every part of the schedule under its own barriers."""
    leg = scene.spec.legibility
    prediction = TaskObjective(scene.task, scene.goal_indices(), beta, leg.penalty, FRACTIONS,
                               scene.spec.task.start_mode, scene.turns)
    total = 0.0
    correct = torch.zeros(len(FRACTIONS), dtype=torch.float64)
    for done, shown in scene.schedule.classes():
        part = prediction.for_states(done)
        if not part.groups:
            continue
        weight = float(true_goal_weights(scene.task, part.groups).sum())
        result = sampled_prediction_accuracy(part, shown.to_batch(), model, amplitude, samples,
                                             torch.Generator().manual_seed(seed))
        correct += weight * result.accuracy[0]
        total += weight
    return (correct / total).tolist()


def run(path: Path, config: SearchConfig, folder: Path) -> tuple[Scene, dict[str, Any], float]:
    """One search job: its best scene, its report and its wall-clock seconds (the whole job, outputs included)."""
    t0 = time.perf_counter()
    report = run_search(path, output=folder, progress=False, config=config, log=lambda _: None, overwrite=True).report
    return Scene.from_file(folder / "best.toml"), report, time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="shortest-path",
                        help="a model for every job, or 'job': each job's own (its config's model and iterations)")
    parser.add_argument("--jobs", nargs="+", choices=JOBS, default=list(JOBS))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--scale", type=float, default=4.0, help="budget: this many times the config's iterations")
    parser.add_argument("--share", type=float, default=0.5, help="[layout] state_share of the per-state searches")
    parser.add_argument("--samples", type=int, default=32, help="noisy paths per (state, goal)")
    parser.add_argument("--amplitude", type=float, default=None, help="noise amplitude when it cannot be measured")
    parser.add_argument("--noise-seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "per_state_barriers.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    amplitude, source = noise_amplitude(ROOT / "models" / "reaching.pt", args.amplitude, parser)
    load = os.getloadavg()[0]
    print(f"machine: {machine()}; load {load:.2f}")
    print(f"model {args.model}; state_share {args.share}; noise amplitude {amplitude:.4f} ({source}); "
          f"{args.samples} noisy paths per (state, goal)")
    out: dict[str, Any] = {"machine": machine(), "threads": torch.get_num_threads(), "load_1min_start": load,
                           "model": args.model, "scale": args.scale, "state_share": args.share, "amplitude": amplitude,
                           "amplitude_from": source, "samples": args.samples, "fractions": FRACTIONS, "rows": []}
    with tempfile.TemporaryDirectory() as tmp:
        for job in args.jobs:
            path = ROOT / "search" / f"{job}.toml"
            base = load_search_config(path)
            if args.model != "job":
                base = base.model_copy(update={"model": model_argument(args.model)})
            warm_up(path, base, Path(tmp), [base.algorithm.name])
            scene = Scene.from_file(relative_to(path, base.scene))
            setup = resolve_human(scene, relative_to(path, base.model) if base.model.endswith(".pt") else base.model)
            if base.model_iterations is not None and hasattr(setup.model, "iterations"):
                setup.model.iterations = base.model_iterations  # scored as the job scores
            assert base.budget.iterations is not None
            iterations = round(args.scale * base.budget.iterations)
            for seed in range(args.seeds):
                budget = BudgetSpec(iterations=iterations)
                for condition, per_state in (("static", False), ("per state", True)):
                    layout = base.layout.model_copy(update={"barriers_per_state": per_state, "state_share": args.share})
                    config = base.model_copy(update={"seed": seed, "layout": layout, "budget": budget})
                    best, report, seconds = run(path, config, Path(tmp) / f"{job}-{seed}-{per_state}")
                    objective, batches = ScheduleObjective.from_scene(best, setup.beta)
                    with torch.no_grad():
                        value = float(objective(batches, setup.model)[0])
                    accuracy = noisy_accuracy(best, setup.model, setup.beta, amplitude, args.samples, args.noise_seed)
                    row = {"job": job, "model": base.model, "condition": condition, "seed": seed, "objective": value,
                           "accuracy": accuracy, "evaluations": report["evaluations"], "seconds": seconds,
                           "states": len(best.schedule), "load_1min": os.getloadavg()[0]}
                    if per_state:
                        row["static_phase_objective"] = report["static_objective"]
                    else:  # the per-state run scores as many layouts
                        budget = BudgetSpec(iterations=None, evaluations=report["evaluations"])
                    out["rows"].append(row)
                    print(f"  {job} seed {seed} {condition}: objective {value:.1f}, accuracy "
                          f"{' / '.join(f'{a:.3f}' for a in accuracy)}, {report['evaluations']} layouts, "
                          f"{seconds:.0f} s", flush=True)
    out["load_1min_end"] = os.getloadavg()[0]
    header = " / ".join(f"{f:.0%}" for f in FRACTIONS)
    print(f"\n| job | barriers | objective (median) | vs static | noisy-path accuracy {header} (median) "
          f"| layouts scored | job s |")
    print("|---|---|---|---|---|---|---|")
    for job in args.jobs:
        medians = {}
        for condition in ("static", "per state"):
            rows = [r for r in out["rows"] if r["job"] == job and r["condition"] == condition]
            medians[condition] = {
                "objective": statistics.median(r["objective"] for r in rows),
                "accuracy": [statistics.median(r["accuracy"][j] for r in rows) for j in range(len(FRACTIONS))],
                "evaluations": statistics.median(r["evaluations"] for r in rows),
                "seconds": statistics.median(r["seconds"] for r in rows),
            }
        for condition, m in medians.items():
            gain = 100 * (m["objective"] / medians["static"]["objective"] - 1)
            print(f"| {job} | {condition} | {m['objective']:.1f} | {gain:+.1f} % | "
                  f"{' / '.join(f'{a:.3f}' for a in m['accuracy'])} | {m['evaluations']:.0f} | {m['seconds']:.0f} |")
        out.setdefault("medians", {})[job] = medians
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
