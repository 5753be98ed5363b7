"""The ``legibml`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from legibml import __version__
from legibml.errors import ConfigError
from legibml.human import HumanModel, load_model
from legibml.legibility import Evaluation, TaskObjective, margin
from legibml.scene import Scene, json_schema


def _model_for(scene: Scene, name: str | None, clearance: float | None) -> HumanModel:
    """The human model named on the command line, else the scene's ``[human]`` one."""
    return load_model(name or scene.spec.human.model, scene.clearance if clearance is None else clearance)


def score_report(scene: Scene, model: HumanModel, evaluation: Evaluation, objective: TaskObjective) -> dict[str, Any]:
    """The ``score`` result as a JSON-compatible dict (the ``--json`` output).

    Keys: ``objective`` (the task objective, seed eq. 4), ``orderings``,
    ``reachable``, ``model``, ``settings`` and ``states``: one entry per
    group of task states sharing a start and valid goals, with its weight
    (the number of ordering steps it stands for) and, for each valid true
    goal and fraction, the posterior over the valid goals, the margin and
    EnvLegibility.
    """
    subtasks = scene.task.subtasks
    states = []
    for k, group in enumerate(evaluation.groups):
        valid = list(group.valid)
        goals = []
        for g in valid:
            rows = []
            for j, f in enumerate(objective.fractions):
                post = evaluation.posterior[0, k, g, j]
                vmask = torch.zeros_like(post, dtype=torch.bool)
                vmask[valid] = True
                rows.append({
                    "fraction": f,
                    "posterior": {subtasks[h]: float(post[h]) for h in valid},
                    "margin": float(margin(post, vmask)),
                    "env_legibility": float(evaluation.legibility[0, k, g, j]),
                })
            goals.append({"goal": subtasks[g], "score": float(evaluation.legibility[0, k, g].sum()), "fractions": rows})
        states.append({
            "done": [[subtasks[i] for i in range(len(subtasks)) if (d >> i) & 1] for d in group.done],
            "start": "workspace" if group.start < 0 else subtasks[group.start],
            "valid": [subtasks[g] for g in valid],
            "weight": group.weight,
            "score": float(evaluation.legibility[0, k].sum()),
            "goals": goals,
        })
    leg = scene.spec.legibility
    return {
        "scene": scene.source,
        "objective": float(evaluation.objective[0]),
        "orderings": scene.task.count_orderings(),
        "reachable": bool(evaluation.reachable[0]),
        "model": repr(model),
        "settings": {
            "beta": leg.beta,
            "penalty": leg.penalty,
            "fractions": list(leg.fractions),
            "start_mode": objective.start_mode.value,
        },
        "states": states,
    }


def _print_report(report: dict[str, Any]) -> None:
    s = report["settings"]
    print(f"scene      {report['scene']}")
    print(f"model      {report['model']}")
    print(f"settings   beta {s['beta']:g}, penalty {s['penalty']:g}, fractions {s['fractions']}, start {s['start_mode']}")
    print(f"task       {report['orderings']} valid orderings, {len(report['states'])} distinct (start, valid goals) states")
    print()
    for k, st in enumerate(report["states"]):
        done = st["done"][0]
        more = f" (+{len(st['done']) - 1} more)" if len(st["done"]) > 1 else ""
        print(f"state {k + 1}: done {{{', '.join(done)}}}{more}; start {st['start']}; weight {st['weight']}; "
              f"score {st['score']:+.4f}")
        print(f"  valid goals: {', '.join(st['valid'])}")
        for goal in st["goals"]:
            cells = []
            for row in goal["fractions"]:
                post = " ".join(f"{row['posterior'][h]:.3f}" for h in st["valid"])
                cells.append(f"f={row['fraction']:g}: P=[{post}] L={row['env_legibility']:+.3f}")
            print(f"  true {goal['goal']:<16} " + " | ".join(cells))
    print()
    print(f"objective  {report['objective']:.6f}" + ("" if report["reachable"] else "   (some goals unreachable)"))


def _cmd_score(args: argparse.Namespace) -> int:
    scene = Scene.from_file(args.scene)
    model = _model_for(scene, args.model, args.clearance)
    objective = TaskObjective.from_scene(scene)
    with torch.no_grad():
        evaluation = objective.evaluate(scene.to_batch(), model)
    report = score_report(scene, model, evaluation, objective)
    if args.plot:
        from legibml.plot import plot_scene

        out = plot_scene(scene, args.plot, model, title=f"{scene.spec.workspace.name or scene.source}: "
                         f"objective {report['objective']:.3f} ({model.name})")
        report["plot"] = str(out)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _print_report(report)
        if args.plot:
            print(f"picture    {report['plot']}")
    return 0


def _cmd_schema(args: argparse.Namespace) -> int:
    text = json_schema()
    if args.output:
        Path(args.output).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``legibml`` command."""
    parser = argparse.ArgumentParser(
        prog="legibml",
        description="Legible human-robot workspaces: score layouts, learn human motion, search, predict.",
    )
    parser.add_argument("--version", action="version", version=f"legibml {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    score = sub.add_parser(
        "score",
        help="print a scene's legibility objective and its per-state breakdown",
        description="Score a scene file: the task objective (seed eq. 4) summed over every valid ordering, "
        "with each state's valid goals, posteriors at each fraction and EnvLegibility.",
    )
    score.add_argument("scene", type=Path, help="scene file (.toml or .json)")
    score.add_argument("--model", default=None, help="human model: 'shortest-path' (default: the scene's [human] model)")
    score.add_argument("--clearance", type=float, default=None, help="obstacle inflation in metres (default: the scene's)")
    score.add_argument("--json", action="store_true", help="print one JSON object; its key 'objective' is the objective")
    score.add_argument("--plot", type=Path, default=None, metavar="PATH", help="write a PNG of the scene and its paths")
    score.set_defaults(func=_cmd_score)

    schema = sub.add_parser("schema", help="print the JSON Schema of scene files")
    schema.add_argument("-o", "--output", type=Path, default=None, help="write it to this file")
    schema.set_defaults(func=_cmd_schema)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (2 for bad input)."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, ValueError) as exc:
        print(f"legibml: error: {exc}", file=sys.stderr)
        return 2
