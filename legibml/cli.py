"""The ``legibml`` command line.

Building the parser imports neither torch nor numba: ``legibml --help``, a
command's ``--help`` and ``legibml schema`` start in a fraction of a second.
Each command imports what it runs.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from legibml import __version__
from legibml.atomic import write_bytes_atomically, write_text_atomically
from legibml.errors import ConfigError
from legibml.interrupts import interrupts_held
from legibml.resources import shipped
from legibml.search.config import ALGORITHMS


#: Environment variable giving the default number of torch threads of the ``legibml`` command.
THREADS_ENV = "LEGIBML_THREADS"


def _thread_count(given: int | None) -> int:
    """The torch thread count: ``--threads``, else ``$LEGIBML_THREADS``, else 1."""
    if given is not None:
        return given
    text = os.environ.get(THREADS_ENV, "1")
    try:
        return _positive_int(text)
    except argparse.ArgumentTypeError as exc:
        raise SystemExit(f"legibml: error: ${THREADS_ENV}: {exc}") from None


def _warn(message: str) -> None:
    print(f"legibml: warning: {message}", file=sys.stderr)


def _domain_warning(share: float, what: str) -> None:
    if share > 0:
        _warn(f"{100 * share:.0f} % of {what} lie outside the model's training domain (see its model card)")


def _print_report(report: dict[str, Any]) -> None:
    s = report["settings"]
    print(f"scene      {report['scene']}")
    print(f"model      {report['model']}")
    print(f"settings   beta {s['beta']:g} ({s['beta_from']}), clearance {s['clearance']:g} m ({s['clearance_from']}), "
          f"penalty {s['penalty']:g}, fractions {s['fractions']}, start {s['start_mode']}")
    print(f"task       {report['orderings']} valid orderings, {len(report['states'])} distinct (start, valid goals) states")
    kind = report["objective_kind"]
    drawn = (f", {kind['draws']} draws (seed {kind['draw_seed']}) at spread {s['spread']:.3g} ({s['spread_from']})"
             if kind["kind"] == "expected" else "")
    print(f"objective  {kind['kind']}{drawn}; ceiling {report['ceiling']:g}")
    accuracy = ", ".join(f"{row['accuracy']:.3f} at {row['fraction']:g}" for row in report["prediction_accuracy"])
    print(f"accuracy   {accuracy} (share of ordering steps whose true goal is the posterior's argmax)")
    if report["schedule"]:
        print(f"schedule   barriers per task state: {report['schedule']} entries, the other states show the "
              "top-level barriers")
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
    from legibml.legibility import score_scene
    from legibml.scene import Scene

    scene = Scene.from_file(args.scene)
    scored = score_scene(scene, args.model, beta=args.beta, clearance=args.clearance, spread=args.spread,
                         objective=args.objective, draws=args.draws, draw_seed=args.draw_seed,
                         model_iterations=args.model_iterations)
    _domain_warning(scored.out_of_domain, "the planned reaches")
    for item, metres in scored.out_of_reach.items():
        _warn(f"a seated person's arm does not reach {item} ({100 * metres:.1f} cm short; legibml.human.ArmChain)")
    report = scored.report
    if args.plot:
        from legibml.plot import plot_scene

        model = scored.setup.model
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


def _fractions(text: str) -> list[float]:
    """Parse ``--fractions 0.1,0.2`` into floats in (0, 1]."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or any(not 0 < v <= 1 for v in values):
        raise argparse.ArgumentTypeError(f"expected fractions in (0, 1], got {text!r}")
    return values


def _number(convert: Any, accept: Any, expected: str, kind: str = "a number") -> Any:
    """An argparse type: ``convert`` the text, and refuse values ``accept`` rejects, saying what was ``expected``."""
    def parse(text: str) -> Any:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}") from None
        if not accept(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    return parse


_positive = _number(float, lambda v: 0 < v < math.inf, "a positive finite number")
_non_negative = _number(float, lambda v: 0 <= v < math.inf, "a finite number >= 0")
_probability = _number(float, lambda v: 0 < v <= 1, "a probability in (0, 1]")
_positive_int = _number(int, lambda v: v >= 1, "a whole number >= 1", kind="a whole number")
_non_negative_int = _number(int, lambda v: v >= 0, "a whole number >= 0", kind="a whole number")
_port = _number(int, lambda v: 0 <= v <= 65535, "a port in 0..65535 (0: any free one)", kind="a whole number")


def _recordings(args: argparse.Namespace) -> tuple[Any, str, str]:
    """The recordings ``--dataset`` or ``--trajectories`` name (one split), where from, and a note on goals."""
    from legibml.datasets import load_dataset, load_recordings

    if (args.dataset is None) == (args.trajectories is None):
        raise ConfigError("<command line>", "--dataset/--trajectories", "expected exactly one of them")
    if args.dataset is not None:
        return (load_dataset(args.dataset, split=args.split, root=args.data),
                f"dataset {args.dataset}, split {args.split}", "")
    dataset, goals_note = load_recordings(args.trajectories, args.format, args.goals)
    return dataset.split(args.split), f"{args.trajectories} ({args.format}), split {args.split}", goals_note


def _add_recording_source(source: Any) -> None:
    """``--dataset``/``--data`` or ``--trajectories``/``--goals``/``--format`` (what :func:`_recordings` reads)."""
    source.add_argument("--dataset", choices=["thor-magni", "kinect"], help="a known dataset by name")
    source.add_argument("--data", type=Path, default=None, help="where the named dataset's files are (Kinect: actor_a.csv)")
    source.add_argument("--trajectories", type=Path, help="a recordings file")
    source.add_argument("--goals", type=Path, help="its goals file (canonical: goal,x,y[,z])")
    source.add_argument("--format", choices=["canonical", "thor-magni", "kinect"], default="canonical",
                        help="format of --trajectories (default canonical)")


def _add_recordings(parser: argparse.ArgumentParser, required: bool) -> None:
    """The data options of ``evaluate`` and ``predict``."""
    title = "data (one of --dataset, --trajectories)" if required else "replay recordings (one of --dataset, --trajectories)"
    _add_recording_source(parser.add_argument_group(title))
    parser.add_argument("--split", choices=["all", "train", "test"], default="all",
                        help="which split (default all; held-out figures: test)")
    parser.add_argument("--fractions", type=_fractions, default=None,
                        help="comma-separated fractions observed (default 0.1,0.2,0.3,0.4,0.6,0.8)")


def _default_fractions(args: argparse.Namespace) -> None:
    """``--fractions`` not given: :data:`~legibml.observation.DEFAULT_FRACTIONS` (read here, not by the parser)."""
    from legibml.observation import DEFAULT_FRACTIONS

    if args.fractions is None:
        args.fractions = list(DEFAULT_FRACTIONS)


def _model_keys(names: Sequence[str]) -> list[str]:
    """Each ``--model``'s key in the predictor prior (:func:`~legibml.adaptation.model_key`), all distinct."""
    from legibml.adaptation import model_key

    keys = [model_key(n) for n in names]
    if len(set(keys)) != len(keys):
        raise ConfigError("<command line>", "--model", f"expected distinct models, got {', '.join(names)}")
    return keys


def _cmd_predict(args: argparse.Namespace) -> int:
    from legibml.adaptation import AdaptivePredictor, ModelPrior, load_prior
    from legibml.human import load_model
    from legibml.predictor import GoalPredictor, replay
    from legibml.stream import DEFAULT_LISTEN, check_name, run_lines, serve

    _default_fractions(args)
    if args.serve:
        check_name(args.name)
    keys = _model_keys(args.model)
    models = [load_model(name) for name in args.model]
    prior: ModelPrior | None = load_prior(keys, args.prior) if len(models) > 1 else None
    if args.adapt_by is not None and args.dataset is None and args.trajectories is None:
        raise ConfigError("<command line>", "--adapt-by", "only a replay (--dataset or --trajectories) has groups")
    options = {"commit_threshold": args.threshold, "release_threshold": min(args.release, args.threshold)}
    predictor: GoalPredictor | AdaptivePredictor
    if args.dataset is not None or args.trajectories is not None:
        if args.scene is not None:
            raise ConfigError("<command line>", "--scene", "a replay predicts over the recordings' own goals")
        dataset, origin, _ = _recordings(args)
        frames = {m.frame.description: m.frame for m in models if m.frame is not None}
        if len(frames) > 1:
            raise ConfigError("<command line>", "--model", f"the models are trained in different frames "
                              f"({'; '.join(frames)}): a replay streams one frame's positions")
        for frame in frames.values():
            dataset = frame.map(dataset, "--dataset" if args.dataset is not None else str(args.trajectories))
        if prior is None:
            predictor = GoalPredictor.for_dataset(models[0], dataset, detect_end=False, **options)
            adapt_by = args.adapt_by
        else:
            predictor = AdaptivePredictor.for_dataset(models, keys, dataset, prior, detect_end=False, **options)
            adapt_by = args.adapt_by or "file"
        result = replay(predictor, dataset, args.fractions, adapt_by)
        if args.json:
            json.dump(result.to_json(), sys.stdout, indent=2)
            sys.stdout.write("\n")
            return 0
        print(f"data       {origin}: {result.n} trajectories, streamed sample by sample")
        print("  fraction  accuracy  mean log P(true)")
        for r in result.results:
            print(f"  {r['fraction']:8.2f}  {r['accuracy']:8.3f}  {r['mean_log_prob']:16.3f}")
        c = result.commit
        print(f"commit     threshold {c['threshold']:g}: {c['correct']} correct, {c['wrong']} wrong, {c['none']} none; "
              f"median at a correct commitment: fraction {c['median_fraction_at_correct_commit']}, "
              f"{c['median_seconds_at_correct_commit']} s")
        if result.model_belief is not None:
            for group, belief in result.model_belief.items():
                print(f"models     {group}: " + ", ".join(f"{k} {v:.3f}" for k, v in belief.items()))
        if args.plot:
            from legibml.plot import plot_beliefs

            print(f"picture    {plot_beliefs(result, dataset, args.plot)}")
        return 0
    if args.scene is None:
        raise ConfigError("<command line>", "--scene", "streaming needs the scene the person works in")
    if prior is None:
        predictor = GoalPredictor.load(models[0], args.scene, **options)
    else:
        predictor = AdaptivePredictor.load(args.model, args.scene, prior, **options)
    if not args.serve:
        run_lines(predictor, getattr(sys.stdin, "buffer", sys.stdin), sys.stdout)  # bytes: decoded line by line
        return 0
    stop = threading.Event()
    listen = args.listen or list(DEFAULT_LISTEN)
    print(f"serving legibml/{args.name}/observation -> legibml/{args.name}/belief on {', '.join(listen)}"
          + (f", connected to {', '.join(args.connect)}" if args.connect else "") + "; Ctrl-C stops", file=sys.stderr)
    try:
        serve(predictor, args.name, stop, listen, args.connect or [])
    finally:
        stop.set()
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from legibml.adaptation import load_prior
    from legibml.bootstrap import BOOTSTRAP_RESAMPLES
    from legibml.comparison import compare_models
    from legibml.scene import Scene

    _default_fractions(args)
    models = args.model or ["shortest-path"]
    keys = _model_keys(models) if args.adapt else None
    if args.adapt and len(models) < 2:
        raise ConfigError("<command line>", "--adapt", f"a belief over models needs at least two --model, got {len(models)}")
    if not args.adapt and (args.adapt_by is not None or args.prior is not None):
        raise ConfigError("<command line>", "--adapt-by" if args.adapt_by is not None else "--prior", "needs --adapt")
    if args.beta and len(args.beta) not in (1, len(models)):
        raise ConfigError("<command line>", "--beta", f"expected one value, or one per --model ({len(models)}), "
                          f"got {len(args.beta)}")
    prior = load_prior(keys, args.prior) if keys is not None else None
    dataset, origin, goals_note = _recordings(args)
    scene_batch = None
    if args.scene is not None:
        scene = Scene.from_file(args.scene)
        if dataset.dim != 2:
            raise ConfigError(args.scene, "", f"a scene is planar but the trajectories are {dataset.dim}-D")
        scene_batch = scene.to_batch()
    compared = compare_models(
        dataset, models, args.fractions, betas=args.beta, clearance=args.clearance, scene=scene_batch,
        in_model_frame=args.in_model_frame, source="--dataset" if args.dataset is not None else str(args.trajectories),
        origin=origin, goals_note=goals_note, prior=prior, keys=keys, adapt_by=args.adapt_by,
        resamples=BOOTSTRAP_RESAMPLES if args.resamples is None else args.resamples, resample_by=args.resample_by,
        warn=_warn)
    report, curves = compared.report, compared.curves
    if args.plot:
        from legibml.plot import plot_accuracy

        report["plot"] = str(plot_accuracy(curves, args.plot, title=f"{origin}: {len(dataset)} trajectories"))
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print(f"data       {origin}: {len(dataset)} trajectories, {len(dataset.goal_ids)} goals, {dataset.dim}-D")
    print(f"goals      {report['goals']}")
    beta_text = "each model's own" if args.beta is None else ", ".join(f"{b:g}" for b in args.beta)
    print(f"beta       {beta_text}, per unit of cost")
    for entry, (name, results) in zip(report["models"], curves.items()):
        print(f"\nmodel {name} (beta {entry['beta']:g})")
        print("  fraction  accuracy  mean log P(true)   Brier     ECE")
        for r in results:
            impossible = f"  ({r.impossible} impossible)" if r.impossible else ""
            print(f"  {r.fraction:8.2f}  {r.accuracy:8.3f}  {r.mean_log_prob:16.3f}  {r.brier:6.3f}  {r.ece:6.3f}"
                  f"{impossible}")
        if "difference" in entry:
            _print_difference(entry["difference"])
    if "adaptive" in report:
        _print_adaptive(report["adaptive"])
    if args.plot:
        print(f"\npicture    {report['plot']}")
    return 0


def _print_adaptive(block: dict[str, Any]) -> None:
    """``evaluate --adapt``'s belief over models: its figures overall and after earlier trajectories."""
    weights = ", ".join(f"{k} {v:.3f}" for k, v in block["prior"]["weights"].items())
    print(f"\nadaptive   belief over models by {block['adapt_by']}; prior {weights} ({block['prior']['from']})")
    for label, rows in [("all", block["results"])] + [(f"after {k}", block["after"][k]) for k in block["after"]]:
        count = "" if label == "all" else f" ({block['after_n'][label.split()[1]]} trajectories)"
        print(f"  {label}{count}")
        if rows:
            print("  fraction  accuracy  mean log P(true)   Brier     ECE")
        for r in rows:
            log_p = "—" if r["mean_log_prob"] is None else f"{r['mean_log_prob']:.3f}"
            print(f"  {r['fraction']:8.2f}  {r['accuracy']:8.3f}  {log_p:>16s}  {r['brier']:6.3f}  {r['ece']:6.3f}")
    for d in block.get("difference", []):
        print("  adaptive")
        _print_difference(d)
    for group, belief in block["model_belief"].items():
        print(f"  final belief, {group}: " + ", ".join(f"{k} {v:.3f}" for k, v in belief.items()))


def _print_difference(d: dict[str, Any]) -> None:
    """The paired bootstrap intervals of ``evaluate``: this model minus the first."""
    def span(bounds: list[float], scale: float = 1.0, digits: int = 3) -> str:
        lo, hi = (round(scale * v, digits) + 0.0 for v in bounds)   # + 0.0: no "-0.0"
        return f"{lo:+.{digits}f} to {hi:+.{digits}f}"

    units = "trajectories" if d["by"] == "trajectory" else "groups"
    print(f"  minus {d['against']}: {d['level']:.0%} paired bootstrap intervals, {d['resamples']} resamples of "
          f"{d['units']} {units}")
    print("  fraction  accuracy (points)   mean log P(true)      ECE")
    for r in d["fractions"]:
        log_p = "—" if r["mean_log_prob"] is None else span(r["mean_log_prob"])
        print(f"  {r['fraction']:8.2f}  {span(r['accuracy'], 100.0, 1):>17s}  {log_p:>17s}  {span(r['ece']):>17s}")
    print(f"  ECE pooled over the fractions: {span(d['pooled_ece'])}")


def _cmd_train(args: argparse.Namespace) -> int:
    from legibml.configfile import relative_to
    from legibml.training import load_training_config, train

    config = load_training_config(args.config)
    target = (args.out if args.out is not None else relative_to(args.config, config.output)) / f"{config.model.name}.pt"
    if target.exists() and target.resolve().parent == shipped("models").resolve() and not (args.force or args.resume):
        raise ConfigError("<command line>", "--out", f"{target} is a shipped model: give --force to replace it "
                          "(and its card), or --out another folder")
    result = train(args.config, data=args.data, output=args.out, resume=args.resume, progress=not args.quiet)
    ev = result.card["evaluation"]
    print(f"model      {result.model_path}")
    print(f"card       {result.card_path}")
    print(f"held-out   {ev['trajectories']} trajectories; accuracy (learned / shortest-path):")
    for mine, base in zip(ev["learned"], ev["shortest_path"]):
        print(f"  f={mine['fraction']:.2f}: {mine['accuracy']:.3f} / {base['accuracy']:.3f}   "
              f"mean log P {mine['mean_log_prob']:.3f} / {base['mean_log_prob']:.3f}")
    return 0


def _print_settings(report: dict[str, Any]) -> None:
    """A search report's β and clearance with where they came from, and its domain and reach warnings."""
    print(f"settings   beta {report['beta']:g} ({report['beta_from']}), clearance {report['clearance']:g} m "
          f"({report['clearance_from']})")
    names = {"baseline": "the baseline layout's", "best": "the best layout's", "elites_max": "an elite's"}
    for which, share in report["out_of_domain"].items():
        if share is not None:
            _domain_warning(share, f"{names.get(which, which)} planned reaches")
    for which, share in report["out_of_reach"].items():
        if share:
            _warn(f"a seated person's arm does not reach {100 * share:.0f} % of {names.get(which, which)} goal items "
                  "(legibml.human.ArmChain; [layout] reach)")


def _print_search(report: dict[str, Any], out: Path) -> None:
    print(f"algorithm  {report['algorithm']} with {report['model']}")
    _print_settings(report)
    print(f"archive    {report['elites']} elites, coverage {report['coverage']:.3f}, QD score {report['qd_score']:.1f}, "
          f"{report['qd_above_baseline']:.1f} above the baseline")
    best, kind = report["best_objective"], report["objective"]
    drawn = f" over {kind['draws']} draws, seed {kind['draw_seed']}" if kind["kind"] == "expected" else ""
    print(f"objective  best {best if best is None else format(best, '.3f')}, "
          f"baseline {report['baseline_objective']:.3f}, ceiling {report['ceiling']:g} ({kind['kind']}{drawn})")
    found = report["best_found_at"]
    print(f"evaluated  {report['evaluations']} layouts in {report['wall_seconds']:.1f} s"
          + ("" if found is None else f"; the best at evaluation {found}"))
    print(f"outputs    {out}: best.toml, best.png, heatmap.png, archive.csv, elites/, report.json")


def _print_schedule_search(report: dict[str, Any], out: Path) -> None:
    print(f"algorithm  {report['algorithm']}, then {report['state_algorithm']} per task state, with {report['model']}")
    _print_settings(report)
    best, static = report["best_objective"], report["static_objective"]
    gain = f" ({100 * (best - static) / abs(static):+.1f} % over the static set)" if static else ""
    print(f"objective  schedule {best:.3f}, static best {static:.3f}{gain}, baseline {report['baseline_objective']:.3f}")
    print(f"states     {len(report['states'])} searched per state; the others show the static set")
    print(f"evaluated  {report['evaluations']} layouts ({report['static_evaluations']} static, "
          f"{report['state_evaluations']} per state) in {report['wall_seconds']:.1f} s")
    print(f"outputs    {out}: best.toml (with [[schedule]]), report.json; the static phase's in {report['static']}")


def _search_overrides(args: argparse.Namespace) -> Any:
    """The search config with the command line's ``--seconds``, ``--iterations``, ``--algorithm``, ``--model`` and
    ``--seed`` in place of its own (``None`` without any: the config as it is)."""
    from legibml.search import load_search_config

    if all(getattr(args, name) is None for name in ("seconds", "iterations", "algorithm", "model", "seed")):
        return None
    config = load_search_config(args.config)
    update: dict[str, Any] = {}
    if args.seconds is not None or args.iterations is not None:  # the budget the command line gives, alone
        update["budget"] = config.budget.model_copy(update={"seconds": args.seconds, "iterations": args.iterations,
                                                            "evaluations": None})
    if args.algorithm is not None:
        update["algorithm"] = config.algorithm.model_copy(update={"name": args.algorithm})
    if args.model is not None:  # a path on the command line is relative to where it is typed, not to the config
        update["model"] = args.model if args.model == "shortest-path" else str(Path(args.model).resolve())
    if args.seed is not None:
        update["seed"] = args.seed
    return config.model_copy(update=update)


def _cmd_search(args: argparse.Namespace) -> int:
    from legibml.search import run_search

    config = _search_overrides(args)
    try:
        result = run_search(args.config, output=args.out, progress=not args.quiet, log=print, resume=args.resume,
                            overwrite=args.overwrite, config=config)
    except KeyboardInterrupt as exc:
        print(f"legibml: {exc}", file=sys.stderr)
        return 130
    if "states" in result.report:
        _print_schedule_search(result.report, result.output)
    else:
        _print_search(result.report, result.output)
    return 0


def _cmd_study(args: argparse.Namespace) -> int:
    from legibml.study import run_study
    from legibml.study.report import table

    if args.logs:
        return _study_logs(args)
    if args.config is None:
        raise ConfigError("<command line>", "CONFIG", "expected a study config (or --logs)")
    recorded = None
    if args.dataset is not None or args.trajectories is not None:
        recorded, _, _ = _recordings(args)
    result = run_study(args.config, output=args.out, humans=args.humans, recorded=recorded,
                       episodes=args.episodes, progress=not args.quiet and not args.json,
                       log=(lambda _: None) if args.json else print)
    if args.json:  # one object per kind of people, a line each
        for report in result.reports.values():
            sys.stdout.write(json.dumps(report) + "\n")
        return 0
    for kind, report in result.reports.items():
        print(f"\npeople     {kind}: {report['episodes']} simulated people a row (95 % intervals by bootstrap over them)")
        print(table(report["study"], report))
    print(f"\noutputs    {result.output}: report.json, study.md, commit.png"
          + (", replans.png" if "warehouse" in {r["study"] for r in result.reports.values()} else "")
          + ", conditions/, episodes/")
    return 0


def _study_logs(args: argparse.Namespace) -> int:
    from legibml.predictor import GoalPredictor
    from legibml.study.logs import log_report, reaches_from_bag, reaches_from_lines

    reaches = []
    for path in args.logs:
        if path.suffix in (".mcap", ".db3") or path.is_dir():
            if args.topic is None or args.goal_topic is None or args.model is None or args.scene is None:
                raise ConfigError("<command line>", "--topic/--goal-topic/--model/--scene",
                                  f"a bag ({path}) needs the pose and goal topics, and a model and scene to predict with")
            predictor = GoalPredictor.load(args.model, args.scene)
            reaches += reaches_from_bag(path, predictor, args.topic, args.goal_topic, args.replan_topic, args.frame)
        else:
            try:
                with path.open(encoding="utf-8") as lines:
                    reaches += reaches_from_lines(lines, str(path))
            except OSError as exc:
                raise ConfigError(path, "", f"cannot read the log ({exc.strerror})") from None
    report = log_report(reaches, len(args.logs))
    if args.json:
        sys.stdout.write(json.dumps(report) + "\n")
        return 0
    print(f"logs       {report['sessions']} sessions, {report['reaches']} complete reaches "
          "(95 % intervals by bootstrap over the reaches)")
    for key in ("fraction_at_correct_commit", "time_to_correct_commit", "replans_per_trip"):
        v = report[key]
        print(f"  {key:28s} {v['mean']:.3f} [{v['low']:.3f}, {v['high']:.3f}]")
    print(f"  {'wrong_commit_rate':28s} {report['wrong_commit_rate']:.3f}")
    print(f"  {'no_commit_rate':28s} {report['no_commit_rate']:.3f}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from legibml.search import load_search_config, run_search

    path = shipped("search", "tabletop.toml")
    config = load_search_config(path)
    if args.iterations is not None:
        config = config.model_copy(update={"budget": config.budget.model_copy(update={"iterations": args.iterations})})
    out = args.out or Path("out") / "demo"
    result = run_search(path, output=out, progress=not args.quiet, config=config, log=lambda _: None, overwrite=True)
    _print_search(result.report, result.output)
    print(f"look at    {result.output / 'best.png'} and {result.output / 'heatmap.png'}")
    return 0


def _scene_or_run(path: Path) -> Path:
    """A scene file, or a search output folder's best layout (its ``best.toml``)."""
    if not path.is_dir():
        return path
    best = path / "best.toml"
    if not best.exists():
        raise ConfigError(path, "", "not a scene file, and no best.toml in this folder (a search output)")
    return best


def _cmd_export(args: argparse.Namespace) -> int:
    from legibml.ar import ar_glb, ar_message
    from legibml.scene import Scene

    source = _scene_or_run(Path(args.scene))
    scene = Scene.from_file(source)
    out = args.out or source.with_suffix(f".ar.{args.format}")
    data: bytes
    if args.format == "json":
        data = (json.dumps(ar_message(scene, args.height), indent=2) + "\n").encode()
    else:
        data = ar_glb(scene, args.height)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomically(out, data)
    except OSError as exc:
        raise ConfigError(out, "", f"cannot write the export ({exc.strerror or exc})") from None
    print(f"wrote {out} ({args.format}, {len(data)} bytes)")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from legibml.configfile import read_config_file
    from legibml.scene import Scene
    from legibml.stream import check_name
    from legibml.viewer import DEFAULT_CONNECT, serve, tls_context, view_content

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    if args.predict_from == "zenoh":
        check_name(args.name)
    scene = Scene.from_file(_scene_or_run(args.scene))
    message = None if args.message is None else read_config_file(args.message)
    if (args.cert is None) != (args.key is None):
        raise ConfigError("<command line>", "--cert" if args.cert is None else "--key",
                          "HTTPS needs both --cert and --key")
    tls = None if args.cert is None else tls_context(args.cert, args.key)
    content = view_content(scene, message, args.model, args.height, str(args.message or scene.source), log)
    try:
        if args.predict_from == "stdin" and isinstance(sys.stdin, io.TextIOWrapper):
            sys.stdin.reconfigure(errors="replace")  # a line that is not UTF-8 is then not JSON: the feed says so
        serve(content, args.host, args.port, args.predict_from, sys.stdin, args.name, args.connect or DEFAULT_CONNECT,
              args.listen or [], tls, log)
    except OSError as exc:
        raise ConfigError("<command line>", "--port", f"cannot serve on {args.host}:{args.port} "
                          f"({exc.strerror or exc})") from None
    return 0


def _cmd_compile(args: argparse.Namespace) -> int:
    import time

    from legibml.compilation import WORKLOADS, cache_folders, compile_all, default_processes

    count = default_processes() if args.processes is None else args.processes
    print(f"legibml: compiling the numba loops of {len(WORKLOADS)} paths in {count} processes (about 2 minutes on "
          "2 cores when the cache is empty)", file=sys.stderr, flush=True)
    started = time.perf_counter()
    times = compile_all(count, progress=not args.quiet)
    for row in times:
        print(f"  {row.name:40s} {row.seconds:6.1f} s, {row.compiled:3d} loops compiled")
    print(f"{sum(row.compiled for row in times)} loops compiled in {time.perf_counter() - started:.0f} s; cached in "
          f"{', '.join(str(p) for p in cache_folders())}")
    return 0


def _cmd_schema(args: argparse.Namespace) -> int:
    from legibml.scene.schema import json_schema

    text = json_schema()
    if args.output:
        try:
            write_text_atomically(args.output, text)
        except OSError as exc:  # (a folder that is a file or missing, no permission, a full disk)
            raise ConfigError("<command line>", "-o", f"cannot write {args.output} ({exc.strerror or exc})") from None
    else:
        sys.stdout.write(text)
    return 0


def _add_adaptation(parser: argparse.ArgumentParser) -> None:
    """``--adapt-by`` and ``--prior`` of ``evaluate`` and ``predict``."""
    parser.add_argument("--adapt-by", choices=["group", "file"], default=None,
                        help="who is one person: each group (THÖR-MAGNI's helmets, Kinect segments, a canonical "
                        "CSV's group column), or the whole file (default file; predict: a replay of one model "
                        "learns per person only with this option)")
    parser.add_argument("--prior", type=Path, default=None, metavar="JSON",
                        help="the prior over models and their beta (default the shipped models/predictor-prior.json; "
                        "a set of models it does not list gets a uniform prior and each model's own beta)")


def _score_parser(sub: Any) -> None:
    """``legibml score``'s arguments."""
    score = sub.add_parser(
        "score",
        help="print a scene's legibility objective and its per-state breakdown",
        description="Score a scene file: the task objective (Tung et al. 2023, eq. 4) summed over every valid ordering, "
        "with each state's valid goals, posteriors at each fraction and EnvLegibility.",
    )
    score.add_argument("scene", type=Path, help="scene file (.toml or .json)")
    score.add_argument("--model", default=None, help="human model: 'shortest-path' (default: the scene's [human] model)")
    score.add_argument("--clearance", type=_non_negative, default=None,
                       help="obstacle inflation in metres (default: the scene's if it sets one, else the model's)")
    score.add_argument("--beta", type=_positive, default=None,
                       help="rationality per unit of cost (default: the scene's if it sets one, else the model's)")
    score.add_argument("--model-iterations", type=_positive_int, default=None, metavar="N",
                       help="a learned model's L-BFGS iterations (default: the model's own; a search job's "
                       "model_iterations reproduce its archive's values)")
    score.add_argument("--spread", type=_non_negative, default=None, metavar="KAPPA",
                       help="scale of the model's drawn trajectories (default: the scene's if it sets one, else the "
                       "model's calibrated one; 0 for the shortest path)")
    score.add_argument("--objective", choices=["exact", "expected"], default=None,
                       help="score the model's optima (exact) or the expectation over its drawn trajectories "
                       "(default: the scene's [legibility] objective; --draws or --draw-seed imply expected)")
    score.add_argument("--draws", type=_positive_int, default=None, metavar="K",
                       help="trajectories drawn per planned path (default: the scene's [legibility] draws)")
    score.add_argument("--draw-seed", type=_non_negative_int, default=None, metavar="S",
                       help="seed of the draws (default: the scene's [legibility] draw_seed; another seed than a "
                       "search's gives an independent check of its layouts)")
    score.add_argument("--json", action="store_true", help="print one JSON object; its key 'objective' is the objective")
    score.add_argument("--plot", type=Path, default=None, metavar="PATH", help="write a PNG of the scene and its paths")
    score.set_defaults(func=_cmd_score)


def _evaluate_parser(sub: Any) -> None:
    """``legibml evaluate``'s arguments."""
    evaluate = sub.add_parser(
        "evaluate",
        help="goal prediction on recorded trajectories: accuracy, log-probability, Brier score",
        description="Observe the first part of each recorded trajectory (a fraction f observes the first "
        "floor(f*(n-1)+0.5)+1 of its n samples, at least 2) and predict its goal with Dragan's posterior under "
        "a human model. Prints accuracy (true goal is the strict argmax), mean log-probability of the true goal "
        "and the Brier score at each fraction.",
    )
    _add_recordings(evaluate, required=True)
    evaluate.add_argument("--model", action="append", help="human model, repeatable (default shortest-path)")
    evaluate.add_argument("--in-model-frame", action="store_true",
                          help="the data are already in each model's frame (else a trained model maps them from "
                          "the frame it was trained on, or refuses)")
    evaluate.add_argument("--beta", type=_positive, action="append", default=None,
                          help="rationality per unit of cost: once for every model, or once per --model in order "
                          "(default: the model's: a trained model's own, 10 per metre for shortest-path as a scene's "
                          "[legibility] beta)")
    evaluate.add_argument("--scene", type=Path, default=None, help="a scene whose obstacles paths avoid (planar data)")
    evaluate.add_argument("--clearance", type=_non_negative, default=None,
                          help="obstacle inflation in metres with --scene (default: the model's own)")
    evaluate.add_argument("--json", action="store_true",
                          help='print {"n": N, "results": [{"fraction", "accuracy", "mean_log_prob", "brier", "ece", '
                          '"impossible", "moved"}, ...], "models": [{"model", "beta", "outside_domain", "results", '
                          '"difference" (from the second model on: its intervals against the first)}, ...]}')
    evaluate.add_argument("--plot", type=Path, default=None, metavar="PATH",
                          help="write a PNG of accuracy against fraction observed, one line per model")
    evaluate.add_argument("--resamples", type=_non_negative_int, default=None, metavar="N",
                          help="with two or more models: each model after the first gets 95%% paired bootstrap "
                          "intervals of its figures minus the first's, from N resamples (default 2000; 0: none)")
    evaluate.add_argument("--resample-by", choices=["trajectory", "group"], default="trajectory",
                          help="the bootstrap's units: trajectories, or the data's groups (people, sessions: "
                          "helmets of THÖR-MAGNI, segments of the Kinect file) drawn whole (default trajectory)")
    evaluate.add_argument("--adapt", action="store_true",
                          help="also predict with a belief over the --model set (two or more) that adapts to each "
                          "person: trajectories in recorded order, each predicted from its group's earlier ones "
                          "only, then learned from; JSON key 'adaptive' ('results', 'after' 3 and 10 earlier "
                          "trajectories, 'models_after' each model's on the same ones, 'model_belief' per group, 'difference' "
                          "against each model)")
    _add_adaptation(evaluate)
    evaluate.set_defaults(func=_cmd_evaluate)


def _predict_parser(sub: Any) -> None:
    """``legibml predict``'s arguments."""
    predict = sub.add_parser(
        "predict",
        help="online goal prediction: a JSON-lines stream, or a replay of recordings",
        description="Stream: read one JSON object per line on stdin ({\"t\": s, \"position\": [...]}, "
        "{\"complete\": id}, {\"reset\": true[, \"start\": [...]]}, {\"person\": \"new\"}) and write one belief per line "
        "(t, probabilities, most_likely, confidence, committed; see legibml/schemas/predictor.schema.json). "
        "Replay: with --dataset or --trajectories, stream every recorded trajectory sample by sample and print "
        "accuracy and mean log P at each fraction (as evaluate counts samples) and each trajectory's first "
        "commitment.",
    )
    predict.add_argument("--model", required=True, action="append",
                         help="human model: a trained model's .pt or 'shortest-path'; repeatable: two or more hold a "
                         "belief over the models that adapts to the person (each belief carries 'models')")
    predict.add_argument("--scene", type=Path, default=None, help="the scene file (goals, task, workspace)")
    predict.add_argument("--serve", action="store_true",
                         help="serve over Zenoh: legibml/NAME/observation in, legibml/NAME/belief out")
    predict.add_argument("--name", default="predictor", help="the NAME in the Zenoh key expressions")
    predict.add_argument("--listen", action="append", metavar="ENDPOINT",
                         help="Zenoh endpoint to listen on, repeatable (default tcp/127.0.0.1:7447: this machine)")
    predict.add_argument("--connect", action="append", metavar="ENDPOINT", help="Zenoh endpoint to connect to")
    predict.add_argument("--threshold", type=_probability, default=0.85, help="commit threshold (default 0.85)")
    predict.add_argument("--release", type=_probability, default=0.6,
                         help="a commitment may switch once its probability falls below this (default 0.6)")
    _add_recordings(predict, required=False)
    predict.add_argument("--json", action="store_true",
                         help='replay: print {"n", "results": [{"fraction", "accuracy", "mean_log_prob"}], "commit"'
                         '[, "model_belief"]}')
    _add_adaptation(predict)
    predict.add_argument("--plot", type=Path, default=None, metavar="PATH",
                         help="replay: a PNG of the belief in the true goal over time for a few trajectories")
    predict.set_defaults(func=_cmd_predict)


def _train_parser(sub: Any) -> None:
    """``legibml train``'s arguments."""
    train = sub.add_parser(
        "train",
        help="learn a human cost function from recorded trajectories (inverse optimal control)",
        description="Fit a learned human motion model by sample-based maximum-entropy IOC on the training split "
        "of the data a config names; calibrate beta; report held-out goal prediction against the shortest-path "
        "baseline; write MODEL.pt and its model card MODEL.json. Checkpoints after every IOC round.",
    )
    train.add_argument("config", type=Path, help="training config (e.g. training/walking.toml)")
    train.add_argument("--data", type=Path, default=None, help="the data's path (overrides data.path)")
    train.add_argument("--out", type=Path, default=None, help="output folder (overrides output)")
    train.add_argument("--resume", action="store_true", help="continue from the checkpoint of an interrupted run")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.add_argument("--force", action="store_true", help="replace a shipped model (models/NAME.pt) and its card")
    train.set_defaults(func=_cmd_train)


def _search_parser(sub: Any) -> None:
    """``legibml search``'s arguments."""
    search = sub.add_parser(
        "search",
        help="search layouts and AR barriers for legibility (MAP-Elites family, pyribs)",
        description="Run a quality-diversity search over a scene's layouts (movable items, barriers) "
        "with the algorithm a config names; write the archive, the best scene and each cell's elite as scene "
        "files, a heatmap, a picture of the best layout and report.json.",
    )
    search.add_argument("config", type=Path, help="search config (e.g. search/tabletop.toml)")
    search.add_argument("--out", type=Path, default=None, help="output folder (overrides output)")
    search.add_argument("--overwrite", action="store_true",
                        help="start afresh even though OUT holds an earlier run's checkpoint")
    search.add_argument("--resume", action="store_true",
                        help="continue from OUT/checkpoint.pt (written every checkpoint_every iterations and on SIGINT)")
    search.add_argument("--quiet", action="store_true", help="no progress bar")
    override = search.add_argument_group("in place of the config's (a copy of the config need not be made)")
    override.add_argument("--seconds", type=_positive, default=None, help="wall-clock budget of the search loop; "
                          "with --iterations, whichever comes first (either replaces the config's whole budget)")
    override.add_argument("--iterations", type=_positive_int, default=None, help="iterations of the search")
    override.add_argument("--algorithm", choices=list(ALGORITHMS), default=None, help="the QD algorithm")
    override.add_argument("--model", default=None, help="human model: 'shortest-path' or a trained model's .pt "
                          "(relative to the working folder)")
    override.add_argument("--seed", type=_non_negative_int, default=None, help="the search's random seed")
    search.set_defaults(func=_cmd_search)


def _study_parser(sub: Any) -> None:
    """``legibml study``'s arguments."""
    study = sub.add_parser(
        "study",
        help="simulate the paper's study (H1 tabletop, H3 warehouse) in closed loop, with a robot on the predictor",
        description="Run a study config (studies/tabletop.toml, studies/warehouse.toml): every condition searched "
        "with each model (cached in OUT/conditions), simulated people of each kind (model, cross, recorded) with a "
        "robot acting on the goal predictor, and every measure with 95 % bootstrap intervals and paired differences "
        "against the Baseline; resumable (OUT/episodes).",
    )
    study.add_argument("config", type=Path, nargs="?", help="study config (e.g. studies/tabletop.toml)")
    study.add_argument("--humans", nargs="+", choices=["model", "cross", "recorded"], default=None,
                       help="kinds of simulated people (default: the config's)")
    study.add_argument("--episodes", type=_positive_int, default=None, help="simulated people a row and kind")
    study.add_argument("--out", type=Path, default=None, help="output folder (overrides output)")
    study.add_argument("--json", action="store_true", help="print one JSON object a kind of people, a line each")
    study.add_argument("--quiet", action="store_true", help="no progress bar")
    recorded = study.add_argument_group("recorded people (default: the config's held-out split)")
    _add_recording_source(recorded)
    recorded.add_argument("--split", choices=["all", "train", "test"], default="test",
                          help="which split of them (default test)")
    logs = study.add_argument_group("a lab's sessions instead of a simulation (legibml.study.logs)")
    logs.add_argument("--logs", type=Path, nargs="+", default=None, metavar="FILE",
                      help="JSON lines of legibml predict's requests and replies, or ROS 2 bags (.mcap, .db3)")
    logs.add_argument("--topic", help="a bag's pose topic (PoseStamped, PointStamped, or /tf)")
    logs.add_argument("--frame", help="with /tf: the person's child frame id")
    logs.add_argument("--goal-topic", help="a bag's topic of completed goals (std_msgs/String: the goal id)")
    logs.add_argument("--replan-topic", help="a bag's topic of the robot's replans (each message counts)")
    logs.add_argument("--model", help="a bag's predictor: a trained model's .pt or 'shortest-path'")
    logs.add_argument("--scene", type=Path, help="a bag's predictor: the scene (its goals and task)")
    study.set_defaults(func=_cmd_study)


def _demo_parser(sub: Any) -> None:
    """``legibml demo``'s arguments."""
    demo = sub.add_parser("demo", help="a short tabletop search on the shipped defaults; prints where its pictures are")
    demo.add_argument("--iterations", type=_positive_int, default=None,
                      help="search iterations (default: search/tabletop.toml's budget)")
    demo.add_argument("--out", type=Path, default=None, help="output folder (default out/demo)")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(func=_cmd_demo)


def _export_parser(sub: Any) -> None:
    """``legibml export``'s arguments."""
    export = sub.add_parser(
        "export",
        help="barriers for an AR display: a versioned JSON message or a glTF binary",
        description="Export a scene (or a search output folder's best.toml): the workspace frame and how to anchor "
        "it, the items, and the barriers merged as the objective sees them, as JSON "
        "(legibml/schemas/ar.schema.json) or as glTF binary meshes (cyan barriers with red rims, y up).",
    )
    export.add_argument("scene", type=Path, help="scene file, or a search output folder")
    export.add_argument("--format", choices=["json", "glb"], default="json", help="json (default) or glb")
    export.add_argument("--out", type=Path, default=None, help="output file (default: beside the scene)")
    export.add_argument("--height", type=_positive, default=0.15, help="barrier height in metres (default 0.15)")
    export.set_defaults(func=_cmd_export)


def _view_parser(sub: Any) -> None:
    """``legibml view``'s arguments."""
    view = sub.add_parser(
        "view",
        help="serve a 3-D view of a scene in a browser, or an AR session on a headset (WebXR)",
        description="Serve a local web page that draws the workspace in 3-D: the items, the barriers as "
        "cyan barriers with red outlines, the human model's optimal paths to the valid goals in each task state "
        "(planned once at start), and with --predict-from the predictor's live belief. Browsers that support "
        "WebXR immersive-ar offer an AR session. Binds to 127.0.0.1 unless --host says otherwise.",
    )
    view.add_argument("scene", type=Path, metavar="SCENE_OR_RUN", help="scene file, or a search output folder")
    view.add_argument("--message", type=Path, default=None, metavar="FILE",
                      help="an AR message of this scene to draw (legibml export --format json; with \"states\": "
                      "barriers per task state) instead of the scene's own")
    view.add_argument("--model", default=None, help="human model of the paths (default: the scene's [human] model)")
    view.add_argument("--height", type=_positive, default=0.15,
                      help="barrier height in metres without --message (default 0.15)")
    view.add_argument("--host", default="127.0.0.1",
                      help="address to serve on (default 127.0.0.1: this machine only; 0.0.0.0: the network too)")
    view.add_argument("--port", type=_port, default=8000, help="port (default 8000; 0: any free one)")
    view.add_argument("--cert", type=Path, default=None, metavar="PEM",
                      help="serve HTTPS with this certificate (with --key): a headset's browser offers WebXR only "
                      "over HTTPS or on localhost")
    view.add_argument("--key", type=Path, default=None, metavar="PEM", help="the certificate's private key")
    view.add_argument("--predict-from", choices=["stdin", "zenoh"], default=None,
                      help="show the live belief: the replies of legibml predict on stdin, or on Zenoh "
                      "(legibml/NAME/belief)")
    view.add_argument("--name", default="predictor", help="with zenoh: the predictor's NAME")
    view.add_argument("--connect", action="append", metavar="ENDPOINT",
                      help="with zenoh: endpoint to connect to, repeatable (default tcp/127.0.0.1:7447, where "
                      "legibml predict --serve listens)")
    view.add_argument("--listen", action="append", metavar="ENDPOINT", help="with zenoh: endpoint to listen on")
    view.set_defaults(func=_cmd_view)


def _compile_parser(sub: Any) -> None:
    """``legibml compile``'s arguments."""
    comp = sub.add_parser(
        "compile", help="compile the numba loops of the shipped jobs and predictors now (minutes, once)",
        description="Run the shipped search jobs (both models, with and without gradients), predictors, score "
        "and evaluate on one layout, a few observations or the shipped walks each, in parallel processes, "
        "writing nothing: each numba loop they use compiles into numba's cache, so that a first search, "
        "legibml predict or test run starts at once.",
    )
    comp.add_argument("--processes", type=_positive_int, default=None, metavar="N",
                      help="worker processes (default: one per core)")
    comp.add_argument("--quiet", action="store_true", help="no progress bar")
    comp.set_defaults(func=_cmd_compile)


def _schema_parser(sub: Any) -> None:
    """``legibml schema``'s arguments."""
    schema = sub.add_parser("schema", help="print the JSON Schema of scene files")
    schema.add_argument("-o", "--output", type=Path, default=None, help="write it to this file")
    schema.set_defaults(func=_cmd_schema)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``legibml`` command."""
    parser = argparse.ArgumentParser(
        prog="legibml",
        description="Legible human-robot workspaces: score layouts, learn human motion, search, predict.",
    )
    parser.add_argument("--version", action="version", version=f"legibml {__version__}")
    parser.add_argument("--threads", type=_positive_int, default=None, metavar="N",
                        help=f"torch threads of this process, and of the shortest-path model's compiled loops "
                        f"(default ${THREADS_ENV} or 1: the batched tensor work is small, and more threads than "
                        "free cores slow it down many times)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _score_parser(sub)
    _evaluate_parser(sub)
    _predict_parser(sub)
    _train_parser(sub)
    _search_parser(sub)
    _study_parser(sub)
    _demo_parser(sub)
    _export_parser(sub)
    _view_parser(sub)
    _compile_parser(sub)
    _schema_parser(sub)
    return parser


class _PipeTolerant:
    """A text stream that stops writing, silently, once its reader has gone (``legibml train | head -1``).

    A job keeps running and writes its outputs; only what it would still
    print is dropped.
    """

    def __init__(self, stream: Any) -> None:
        self.stream = stream
        self.gone = False

    def write(self, text: str) -> int:
        if not self.gone:
            try:
                self.stream.write(text)
            except BrokenPipeError:
                self.gone = True
        return len(text)

    def flush(self) -> None:
        if not self.gone:
            try:
                self.stream.flush()
            except BrokenPipeError:
                self.gone = True

    def __getattr__(self, name: str) -> Any:
        return getattr(self.stream, name)


def _import_torch() -> Any:
    """torch, imported with Ctrl-C held until the import ends (:func:`~legibml.interrupts.interrupts_held`).

    Raises:
        KeyboardInterrupt: Ctrl-C came during the import.
    """
    with interrupts_held():
        import torch
    return torch


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (2 for bad input, 130 after Ctrl-C)."""
    args = build_parser().parse_args(argv)
    threads = _thread_count(args.threads)
    stdout = sys.stdout
    sys.stdout = _PipeTolerant(stdout)
    try:
        if args.func not in (_cmd_schema, _cmd_compile):  # every other command runs tensors here
            _import_torch().set_num_threads(threads)
        return args.func(args)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"legibml: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        resumable = args.func in (_cmd_train, _cmd_search)
        again = " (run it again: the episodes done are kept)" if args.func is _cmd_study else ""
        print("legibml: interrupted" + (" (resume from the last checkpoint with --resume)" if resumable else again),
              file=sys.stderr)
        return 130
    finally:
        if sys.stdout.gone:  # the reader went: nothing more to flush at exit
            os.dup2(os.open(os.devnull, os.O_WRONLY), stdout.fileno())
        sys.stdout = stdout
