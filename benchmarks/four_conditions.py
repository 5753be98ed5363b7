"""The four conditions of Tung et al.'s follow-up study: objective and goal-prediction accuracy of the best layouts.

The tabletop job (`search/tabletop.toml`, scene `search/scenes/tabletop.toml`)
searched with the config's algorithm under a wall-clock budget in three
conditions, by overriding its `[layout]`:

* Placement Optimized: the cubes move, no barriers;
* Virtual Obstacle Optimized: the cubes stay, up to two AR barriers;
* Both Optimized: the cubes move and up to two AR barriers;

and the Baseline: the shipped colour-grouped layout, unsearched. Every layout
is scored by the human model with its own β and spread (a trained model's,
from its card; `legibml.human.resolve_human`): the scene's objective (the
expected objective of the shipped scene, on the search's draws), the exact
objective on the model's optima (Tung et al.'s, saturated), and the
goal-prediction accuracy and mean P(true goal) at 10 / 20 / 30 % observed over
every step of every valid ordering, on `--draws` trajectories drawn from the
model's calibrated distribution with another seed than the search's
(`--draw-seed`): people the search did not see. Medians over seeds; the four
layouts (the best seed's) are drawn with the model's paths.

`--seconds` is the job's budget for its search loop (the job's setup,
loading the model and scoring the baseline, no longer counts against it);
it is checked between iterations, so a search may overrun it by up to one
iteration. The "search s" column is the job's `search_seconds`.

Writes ``benchmarks/results/four_conditions.json`` (RESULTS' table is generated from it).

    python benchmarks/four_conditions.py [--model models/reaching.pt] [--seconds 60] [--seeds 1]
        [--draws 256] [--draw-seed 1]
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
from matplotlib.figure import Figure

from legibml.configfile import relative_to
from legibml.human import HumanModel, load_model, resolve_human
from legibml.legibility import TaskObjective, prediction_accuracy
from legibml.plot import draw_scene
from legibml.scene import Scene
from legibml.search import load_search_config, run_search

ROOT = Path(__file__).resolve().parents[1]

#: Fractions of the trajectory observed, as in the follow-up study.
FRACTIONS = [0.1, 0.2, 0.3]

#: The searched conditions: their `[layout]` overrides.
CONDITIONS = {
    "Placement Optimized": {"move_items": True, "barriers": 0},
    "Virtual Obstacle Optimized": {"move_items": False, "barriers": 2},
    "Both Optimized": {"move_items": True, "barriers": 2},
}


def layout_figures(scene: Scene, model: HumanModel, draws: int, seed: int) -> dict[str, float]:
    """The objective, the exact objective, accuracy and mean P(true) on independent draws, and active barriers."""
    setup = resolve_human(scene, model)  # the model's own beta and spread (the scene's for the shortest path)
    model = setup.model
    objective = TaskObjective.from_scene(scene, setup.beta)
    check = TaskObjective(scene.task, scene.goal_indices(), setup.beta, objective.penalty, FRACTIONS,
                          objective.start_mode, scene.turns, None, draws, seed)  # the human's steps only
    batch = scene.to_batch()
    with torch.no_grad():
        value = float(objective(batch, model)[0])
        exact = float(objective.with_draws(None)(batch, model)[0])
        figures = prediction_accuracy(check.evaluate(batch, model), scene.task)
    out = {"objective": value, "exact": exact, "barriers": float(len(scene.spec.barriers))}
    for j, f in enumerate(FRACTIONS):
        out[f"accuracy@{f:g}"] = float(figures.accuracy[0, j])
        out[f"p_true@{f:g}"] = float(figures.p_true[0, j])
    return out


def draw(layouts: dict[str, tuple[Scene, dict[str, float]]], model: HumanModel, path: Path) -> None:
    """Write the four layouts side by side, with the model's paths and their figures."""
    fig = Figure(figsize=(12, 8.5))
    axes = fig.subplots(2, 2)
    for ax, (name, (scene, row)) in zip(axes.flat, layouts.items()):
        accuracy = " / ".join(f"{row[f'accuracy@{f:g}']:.2f}" for f in FRACTIONS)
        draw_scene(ax, scene, model, title=f"{name}: objective {row['objective']:.1f}\n"
                                           f"accuracy on drawn reaches at 10 / 20 / 30 %: {accuracy}")
    fig.suptitle(f"tabletop, four conditions ({model.name} model)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(ROOT / "models" / "reaching.pt"))
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--figure", type=Path, default=ROOT / "docs" / "four_conditions.png")
    parser.add_argument("--draws", type=int, default=256, help="drawn reaches per (state, goal) for the accuracy")
    parser.add_argument("--draw-seed", type=int, default=1, help="their seed (the search's is the scene's, 0)")
    args = parser.parse_args()
    path = ROOT / "search" / "tabletop.toml"
    base = load_search_config(path)
    model_name = model_argument(args.model)
    baseline = Scene.from_file(relative_to(path, base.scene))
    model = load_model(model_name, baseline.clearance)
    print(f"machine: {machine()}")
    print(f"job: {path.name}, algorithm {base.algorithm.name}, model {Path(args.model).name}, "
          f"{args.seconds:g} s per search, {args.seeds} seeds; accuracy on {args.draws} draws per (state, goal), "
          f"seed {args.draw_seed}")

    def figures(scene: Scene) -> dict[str, float]:
        return layout_figures(scene, model, args.draws, args.draw_seed)

    rows = {"Baseline": figures(baseline)}
    layouts = {"Baseline": (baseline, rows["Baseline"])}
    with tempfile.TemporaryDirectory() as tmp:
        warm_up(path, base, Path(tmp), [base.algorithm.name])
        for name, layout in CONDITIONS.items():
            runs = []
            for seed in range(args.seeds):
                config = timed_config(base, args.seconds, model=model_name, seed=seed, layout=layout)
                out = Path(tmp) / f"{name.split()[0].lower()}-{seed}"
                report = run_search(path, output=out, progress=False, config=config, log=lambda _: None).report
                if report["best_objective"] is None:
                    raise RuntimeError(f"{name}, seed {seed}: no valid layout after {report['iterations']} iterations "
                                       f"in {report['search_seconds']:.0f} s of search")
                scene = Scene.from_file(out / "best.toml")
                row = figures(scene)
                row |= {"evaluations": float(report["evaluations"]), "seconds": float(report["search_seconds"])}
                runs.append((scene, row))
            rows[name] = {key: statistics.median(r[key] for _, r in runs) for key in runs[0][1]}
            layouts[name] = max(runs, key=lambda run: run[1]["objective"])
            print(f"  {name}: done", flush=True)
    draw(layouts, model, args.figure)
    print(f"wrote {args.figure}")
    header = " / ".join(f"{f:.0%}" for f in FRACTIONS)
    print(f"\n| condition | objective | exact objective | accuracy {header} | mean P(true) {header} "
          f"| active barriers | evaluations | search s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, row in rows.items():
        accuracy = " / ".join(f"{row[f'accuracy@{f:g}']:.3f}" for f in FRACTIONS)
        p_true = " / ".join(f"{row[f'p_true@{f:g}']:.3f}" for f in FRACTIONS)
        spent = f"{row['evaluations']:.0f} | {row['seconds']:.0f}" if "seconds" in row else "— | —"
        print(f"| {name} | {row['objective']:.1f} | {row['exact']:.1f} | {accuracy} | {p_true} | {row['barriers']:g} "
              f"| {spent} |")
    out = ROOT / "benchmarks" / "results" / "four_conditions.json"
    out.write_text(json.dumps({"machine": machine(), "threads": torch.get_num_threads(), "load": os.getloadavg()[0],
                               "job": path.name, "algorithm": base.algorithm.name, "model": Path(args.model).name,
                               "seconds": args.seconds, "seeds": args.seeds, "draws": args.draws,
                               "draw_seed": args.draw_seed, "fractions": FRACTIONS, "rows": rows}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
