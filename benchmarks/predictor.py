"""The online goal predictor on held-out recordings: accuracy, commitments, a threshold sweep, latency.

For each domain (walking: THÖR-MAGNI's held-out helmets; reaching: Kinect's
validation reaches, skipped when absent) the shipped model's
:class:`~legibml.predictor.GoalPredictor` streams every held-out trajectory
sample by sample (what ``legibml predict --dataset ... --split test`` runs)
and the figures are compared with ``legibml evaluate``'s. From the stored
beliefs, each trajectory's first commitment is recomputed for a sweep of
commit thresholds (a first commitment is the first time a goal's
probability reaches the threshold). Latency: ``update`` on the shipped
tabletop scene with the reaching model and 3, 6, 10 and 20 goals, 1
thread, median and 99th percentile over ``--updates`` updates each. Writes
``benchmarks/results/predictor.json``.

    python benchmarks/predictor.py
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
from legibml.human import LearnedModel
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


def latency(goals: int, updates: int) -> dict:
    """``update`` latency with ``goals`` goals on the shipped tabletop (the reaching model, every goal valid).

    The goals are the tabletop's cubes, and beyond six, points drawn on the
    table in reach (seeded); the hand starts at the rest and drifts towards
    the far edge.
    """
    model = LearnedModel.load(ROOT / "models" / "reaching.pt")
    scene = Scene.from_file(ROOT / "search" / "scenes" / "tabletop.toml")
    points = [np.asarray(p) for p in scene.item_positions]
    rng = np.random.default_rng(goals)
    (x0, y0), (x1, y1) = scene.bounds
    while len(points) < goals:
        points.append(rng.uniform([x0 + 0.05, y0 + 0.15], [x1 - 0.05, y1 - 0.03]))
    t0 = time.perf_counter()
    predictor = GoalPredictor(model, {f"goal-{i}": p for i, p in enumerate(points[:goals])}, scene.to_batch())
    load = time.perf_counter() - t0
    predictor.reset([0.2, 0.04, 0.0], 0.0)
    times = []
    position = np.array([0.2, 0.04, 0.0])
    for k in range(updates):
        position = position + rng.normal(0, 0.003, 3) + np.array([0.0, 0.002, 0.0])
        position[2] = abs(position[2])
        t1 = time.perf_counter()
        predictor.update(0.05 * (k + 1), position)
        times.append(time.perf_counter() - t1)
    micros = np.array(times) * 1e6
    return {"goals": goals, "load_seconds": load, "median_us": float(np.median(micros)),
            "p99_us": float(np.percentile(micros, 99)), "updates": updates}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=100,
                        help="updates timed per goal count (the issue's 10,000 take hours at today's latency)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    out: dict = {"machine": machine(), "load_average": os.getloadavg()[0], "domains": {}}
    print(f"machine: {out['machine']}; load average {out['load_average']:.2f}")
    for domain, model, data in held_out_domains():
        t0 = time.perf_counter()
        result = replay(GoalPredictor.for_dataset(model, data, detect_end=False), data, FRACTIONS)
        seconds = time.perf_counter() - t0
        exact = evaluate_goal_prediction(data, model, FRACTIONS)
        rows = sweep([probs for _, probs in result.beliefs], data)
        out["domains"][domain] = {"replay": result.to_json(), "evaluate": [r.accuracy for r in exact],
                                  "sweep": rows, "seconds": seconds}
        print(f"\n{domain}: {result.n} held-out trajectories, replay {seconds:.0f} s")
        for r, e in zip(result.results, exact):
            print(f"  f={r['fraction']:.1f}: replay accuracy {r['accuracy']:.3f} (evaluate {e.accuracy:.3f}), "
                  f"mean log P {r['mean_log_prob']:.3f} (evaluate {e.mean_log_prob:.3f})")
        for row in rows:
            print(f"  threshold {row['threshold']:.2f}: {row['correct']} correct, {row['wrong']} wrong, "
                  f"{row['none']} none; median fraction at a correct commitment "
                  f"{row['median_fraction_at_correct_commit']}")
    out["latency"] = [latency(goals, args.updates) for goals in GOAL_COUNTS]
    for lat in out["latency"]:
        print(f"latency (reaching model, tabletop, {lat['goals']} goals, 1 thread, {lat['updates']} updates): "
              f"median {lat['median_us']:.0f} us, p99 {lat['p99_us']:.0f} us; load {lat['load_seconds']:.3f} s")
    results = ROOT / "benchmarks" / "results"
    results.mkdir(exist_ok=True)
    (results / "predictor.json").write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
