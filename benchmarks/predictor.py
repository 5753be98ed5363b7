"""The online goal predictor on held-out recordings: accuracy, commitments, a threshold sweep, latency.

For each domain (walking: THÖR-MAGNI's held-out helmets; reaching: Kinect's
validation reaches, skipped when absent) the shipped model's
:class:`~legibml.predictor.GoalPredictor` streams every held-out trajectory
sample by sample (what ``legibml predict --dataset ... --split test`` runs)
and the figures are compared with ``legibml evaluate``'s. From the stored
beliefs, each trajectory's first commitment is recomputed for a sweep of
commit thresholds (a first commitment is the first time a goal's
probability reaches the threshold). Faithfulness: the amortised belief
against the exact one (every update planned from scratch), sample by
sample, for the predictor's default costs (the tabulated costs-to-go where
they apply, the warm-started solves elsewhere) and for the solves alone at
each of ``--warm-iterations`` an update. Latency: ``update`` on the
shipped tabletop scene with the reaching model and 3, 6, 10 and 20 goals,
1 thread, median and 99th percentile over ``--updates`` updates of a stream
of reaches (onsets and ends included), for the default and for the solves
alone at the first of ``--warm-iterations``, in the same run. Writes
``benchmarks/results/predictor.json``. ``--adaptive`` times only the belief
over two models (:class:`~legibml.adaptation.AdaptivePredictor`: the
reaching model and the straight line) at 10 goals, its load included, and
writes ``benchmarks/results/predictor_adaptive.json``.

    python benchmarks/predictor.py
    python benchmarks/predictor.py --adaptive --updates 3000
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

from _common import machine
from legibml.datasets import TrajectoryDataset, load_dataset
from legibml.evaluation import evaluate_goal_prediction
from legibml.observation import data_scene
from legibml.human import LearnedModel
from legibml.human.cost_to_go import tabulable
from legibml.predictor import GoalPredictor, replay
from legibml.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
FRACTIONS = [0.1, 0.2, 0.3, 0.4]
THRESHOLDS = [0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95]
GOAL_COUNTS = (3, 6, 10, 20)


def sweep(beliefs: list[np.ndarray], dataset, thresholds=THRESHOLDS) -> list[dict]:
    """Each trajectory's first commitment per threshold: correct / wrong / none and the median fraction at a correct one.

    Args:
        beliefs: Per trajectory, ``(samples, goals)`` beliefs in ``dataset.goal_ids`` order.
        dataset: The trajectories.
        thresholds: Commit thresholds (a first commitment: the first sample whose best goal reaches it).
    """
    goals = list(dataset.goal_ids)
    rows = []
    for threshold in thresholds:
        right, wrong, none = [], 0, 0
        for probs, traj in zip(beliefs, dataset):
            hits = np.flatnonzero(probs.max(1) >= threshold)
            if not len(hits):
                none += 1
                continue
            k = int(hits[0])
            if goals[int(probs[k].argmax())] == traj.goal:
                right.append(k / (len(traj) - 1))
            else:
                wrong += 1
        rows.append({"threshold": threshold, "correct": len(right), "wrong": wrong, "none": none,
                     "wrong_share": wrong / len(dataset),
                     "median_fraction_at_correct_commit": float(np.median(right)) if right else None})
    return rows


def held_out_domains() -> Iterator[tuple[str, LearnedModel, TrajectoryDataset]]:
    """``(domain, shipped model, held-out data in its frame)`` for walking and reaching (skipped without data)."""
    for domain, name, path in (("walking", "thor-magni", "walking.pt"), ("reaching", "kinect", "reaching.pt")):
        try:
            raw = load_dataset(name, split="test")
        except FileNotFoundError as exc:
            print(f"{domain}: skipped ({exc})")
            continue
        model = LearnedModel.load(ROOT / "models" / path)
        yield domain, model, model.frame.map(raw)


def reach_stream(scene: Scene, goals: list[np.ndarray], updates: int, rng: np.random.Generator) -> Iterator[np.ndarray]:
    """``updates`` hand positions at 20 Hz: reaches from the rest to random goals and back, with pauses.

    Each reach follows a minimum-jerk profile along a path bowed 3 cm above the
    table, with 3 mm of noise, in 1 s (20 samples); the hand pauses 0.3 s at
    each end, so the predictor sees an onset and an end every 26 samples.
    """
    rest = np.append(scene.start, 0.0)
    k = 0
    here = rest
    while True:
        there = np.append(goals[rng.integers(len(goals))], 0.0) if np.allclose(here, rest) else rest
        for j in range(1, 21):
            tau = j / 20
            s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
            point = here + s * (there - here) + np.array([0.0, 0.0, 0.12 * s * (1 - s)])
            yield point + rng.normal(0, 0.003, 3) * np.array([1, 1, 0.3])
            k += 1
            if k == updates:
                return
        for _ in range(6):
            yield there + rng.normal(0, 0.001, 3) * np.array([1, 1, 0.3])
            k += 1
            if k == updates:
                return
        here = there


def _costs(tables: bool, warm_iterations: int) -> str:
    """How an update's costs are found, as the tables name it."""
    return "table" if tables else f"solves, {warm_iterations} iterations"


def tabletop_goals(goals: int) -> tuple[Scene, list[np.ndarray], np.random.Generator]:
    """The shipped tabletop, ``goals`` goal points (its cubes, then seeded points on the table in reach) and the
    generator that drew them (seeded by ``goals``; the stream draws on from it)."""
    scene = Scene.from_file(ROOT / "search" / "scenes" / "tabletop.toml")
    points = [np.asarray(p) for p in scene.item_positions]
    rng = np.random.default_rng(goals)
    (x0, y0), (x1, y1) = scene.bounds
    while len(points) < goals:
        points.append(rng.uniform([x0 + 0.05, y0 + 0.15], [x1 - 0.05, y1 - 0.03]))
    return scene, points[:goals], rng


def adaptive_latency(goals: int, updates: int, alone: bool = False) -> dict:
    """``update`` latency of the belief over the reaching model and the straight line, as :func:`latency` times one.

    Every reach is learned from (as a ``complete`` would) when the predictor
    sees it end, so the belief over models moves during the stream. Each
    update is timed by the wall clock and by this thread's CPU clock (which
    leaves out the time the process waits for a core on a busy machine).
    ``alone``: the reaching model's predictor by itself on the same stream.
    """
    from legibml.adaptation import AdaptivePredictor
    from legibml.human import ShortestPathModel

    model = LearnedModel.load(ROOT / "models" / "reaching.pt")
    scene, points, rng = tabletop_goals(goals)
    named = {f"goal-{i}": p for i, p in enumerate(points)}
    t0 = time.perf_counter()
    straight = ShortestPathModel()
    straight.rest_speed = model.rest_speed
    predictor: GoalPredictor | AdaptivePredictor = GoalPredictor(model, named, scene.to_batch())
    if not alone:
        predictor = AdaptivePredictor([predictor, GoalPredictor(straight, named, scene.to_batch(), dim=3)],
                                      ["reaching", "shortest-path"])
    load = time.perf_counter() - t0
    times, cpu = [], []
    reaching = False
    for k, position in enumerate(reach_stream(scene, points, updates, rng)):
        t1, c1 = time.perf_counter(), time.thread_time()
        belief = predictor.update(0.05 * (k + 1), position)
        times.append(time.perf_counter() - t1)
        cpu.append(time.thread_time() - c1)
        if reaching and not belief.reaching and belief.most_likely is not None:
            predictor.learn(belief.most_likely)
        reaching = belief.reaching
    micros, cpu_micros = np.array(times) * 1e6, np.array(cpu) * 1e6
    first = predictor if isinstance(predictor, GoalPredictor) else predictor.predictors[0]
    return {"goals": goals, "models": ["reaching"] if alone else ["reaching", "shortest-path"],
            "tabulated": first.tabulated,
            "load_seconds": load, "median_us": float(np.median(micros)), "p99_us": float(np.percentile(micros, 99)),
            "max_us": float(micros.max()), "cpu_median_us": float(np.median(cpu_micros)),
            "cpu_p99_us": float(np.percentile(cpu_micros, 99)), "updates": updates,
            "model_belief": getattr(predictor, "model_belief", None)}


def latency(goals: int, updates: int, tables: bool, warm_iterations: int) -> dict:
    """``update`` latency with ``goals`` goals on the shipped tabletop (the reaching model, every goal valid).

    The goals are the tabletop's cubes, and beyond six, points drawn on the
    table in reach (seeded); the stream is :func:`reach_stream`'s, with
    onsets and ends detected by the predictor: every call is timed. The
    load time includes the tables' solves.
    """
    model = LearnedModel.load(ROOT / "models" / "reaching.pt")
    scene, points, rng = tabletop_goals(goals)
    t0 = time.perf_counter()
    predictor = GoalPredictor(model, {f"goal-{i}": p for i, p in enumerate(points)}, scene.to_batch(),
                              warm_iterations=warm_iterations, tables=tables)
    load = time.perf_counter() - t0
    times = []
    reaching = 0
    for k, position in enumerate(reach_stream(scene, points, updates, rng)):
        t1 = time.perf_counter()
        belief = predictor.update(0.05 * (k + 1), position)
        times.append(time.perf_counter() - t1)
        reaching += belief.reaching
    micros = np.array(times) * 1e6
    return {"goals": goals, "costs": _costs(predictor.tabulated, warm_iterations), "load_seconds": load,
            "median_us": float(np.median(micros)), "p99_us": float(np.percentile(micros, 99)),
            "max_us": float(micros.max()), "updates": updates, "reaching_share": reaching / updates}


def faithfulness(model: LearnedModel, data: TrajectoryDataset, exact, tables: bool, warm_iterations: int) -> dict:
    """How far the amortised belief is from the exact replay ``exact`` (every update planned from scratch),
    sample by sample."""
    predictor = GoalPredictor.for_dataset(model, data, warm_iterations=warm_iterations, tables=tables,
                                          detect_end=False)
    amortised = replay(predictor, data, FRACTIONS)
    gaps = np.concatenate([np.abs(a - e).max(1) for (_, a), (_, e) in zip(amortised.beliefs, exact.beliefs)])
    return {"costs": _costs(predictor.tabulated, warm_iterations), "samples": int(len(gaps)), "max_difference": float(gaps.max()),
            "p99_difference": float(np.percentile(gaps, 99)), "share_over_0.01": float(np.mean(gaps > 0.01)),
            "exact_accuracy": [r["accuracy"] for r in exact.results],
            "amortised_accuracy": [r["accuracy"] for r in amortised.results]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=10_000, help="updates timed per goal count")
    parser.add_argument("--warm-iterations", type=int, nargs="+", default=[10, 3],
                        help="iterations of an amortised update's solves (the first is the predictor's default)")
    parser.add_argument("--adaptive", action="store_true", help="time only the belief over two models at 10 goals")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.adaptive:
        runs = [adaptive_latency(10, args.updates, alone) for _ in range(3) for alone in (False, True)]
        out = {"machine": machine(), "load_average": os.getloadavg()[0], "threads": torch.get_num_threads(),
               "runs": runs}
        for r in runs:
            print(f"adaptive latency ({' + '.join(r['models'])}, tabletop, {r['goals']} goals, tabulated "
                  f"{r['tabulated']}, 1 thread, {r['updates']} updates): median {r['median_us']:.0f} us, p99 "
                  f"{r['p99_us']:.0f} us, max {r['max_us']:.0f} us; thread CPU time median {r['cpu_median_us']:.0f} us, "
                  f"p99 {r['cpu_p99_us']:.0f} us; load {r['load_seconds']:.2f} s")
        out["summary"] = {}
        for kind in (["reaching", "shortest-path"], ["reaching"]):
            some = [r for r in runs if r["models"] == kind]
            summary = {key: float(np.median([r[key] for r in some]))
                       for key in ("median_us", "p99_us", "cpu_median_us", "cpu_p99_us")}
            summary |= {"runs": len(some), "load_seconds_min": min(r["load_seconds"] for r in some),
                        "load_seconds_max": max(r["load_seconds"] for r in some)}
            out["summary"][" + ".join(kind)] = summary
            print(f"{' + '.join(kind)}, median of {len(some)} runs: median {summary['median_us']:.0f} us, p99 "
                  f"{summary['p99_us']:.0f} us (CPU time: {summary['cpu_median_us']:.0f} us, p99 "
                  f"{summary['cpu_p99_us']:.0f} us); load average {out['load_average']:.2f}")
        (ROOT / "benchmarks" / "results" / "predictor_adaptive.json").write_text(json.dumps(out, indent=2) + "\n")
        return
    out: dict = {"machine": machine(), "load_average": os.getloadavg()[0], "domains": {}}
    print(f"machine: {out['machine']}; load average {out['load_average']:.2f}")
    for domain, model, data in held_out_domains():
        t0 = time.perf_counter()
        result = replay(GoalPredictor.for_dataset(model, data, detect_end=False), data, FRACTIONS)
        seconds = time.perf_counter() - t0
        exact = evaluate_goal_prediction(data, model, FRACTIONS)
        rows = sweep([probs for _, probs in result.beliefs], data)
        reference = replay(GoalPredictor.for_dataset(model, data, amortised=False, detect_end=False), data, FRACTIONS)
        first = args.warm_iterations[0]
        faithful = [faithfulness(model, data, reference, True, first)] if tabulable(model, data_scene(data)) else []
        faithful += [faithfulness(model, data, reference, False, w) for w in args.warm_iterations]
        out["domains"][domain] = {"replay": result.to_json(), "evaluate": [r.accuracy for r in exact],
                                  "sweep": rows, "seconds": seconds, "faithfulness": faithful}
        print(f"\n{domain}: {result.n} held-out trajectories, replay {seconds:.0f} s")
        for r, e in zip(result.results, exact):
            print(f"  f={r['fraction']:.1f}: replay accuracy {r['accuracy']:.3f} (evaluate {e.accuracy:.3f}), "
                  f"mean log P {r['mean_log_prob']:.3f} (evaluate {e.mean_log_prob:.3f})")
        for row in rows:
            print(f"  threshold {row['threshold']:.2f}: {row['correct']} correct, {row['wrong']} wrong, "
                  f"{row['none']} none; median fraction at a correct commitment "
                  f"{row['median_fraction_at_correct_commit']}")
        for f in faithful:
            print(f"  amortised ({f['costs']}) against exact, {f['samples']} samples: "
                  f"largest probability difference {f['max_difference']:.4f}, 99th percentile "
                  f"{f['p99_difference']:.4f}, {100 * f['share_over_0.01']:.1f} % over 0.01")
    first = args.warm_iterations[0]
    out["latency"] = [latency(goals, args.updates, tables, first) for tables in (True, False) for goals in GOAL_COUNTS]
    for lat in out["latency"]:
        print(f"latency (reaching model, tabletop, {lat['goals']} goals, {lat['costs']}, 1 thread, "
              f"{lat['updates']} updates): median {lat['median_us']:.0f} us, p99 "
              f"{lat['p99_us']:.0f} us, max {lat['max_us']:.0f} us; load {lat['load_seconds']:.3f} s")
    results = ROOT / "benchmarks" / "results"
    results.mkdir(exist_ok=True)
    (results / "predictor.json").write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
