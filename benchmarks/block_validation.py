"""Goal prediction of a training config under block hold-outs, against the straight line.

Block schemes (never samples of one trajectory in both parts):

- ``kinect-valid``: Kinect reaching, the file's valid segments held out.
- ``kinect-logo``: Kinect reaching (all reaches), leave one goal out: train
  on the reaches to the other goals, test on the held-out goal's reaches
  with the posterior over all goals; pooled over folds.
- ``thor-helmets``: THÖR-MAGNI walking, the shipped held-out helmets.
- ``thor-logo``: THÖR-MAGNI walking (all tracklets), leave one goal out.
- ``thor-person``: THÖR-MAGNI walking (all tracklets), leave one person
  (helmet) out: each of the recording's 6 helmets in turn, trained on the
  other 5; pooled over folds.

For every fold, the config is trained with :func:`legibml.training.train`
on the training part (its β as the job chooses it) and the straight line
(:class:`ShortestPathModel`) gets β fitted on the same training part. Per
scheme it prints accuracy and mean log P of the true goal at fractions
0.1–0.4, and the expected calibration error (10 bins) of the
max-probability prediction, pooled over those fractions; then 95 % paired
bootstrap intervals of each difference, learned − straight line, with the
test walks (trajectories) as the resampled units, and on the two schemes
whose test walks span all six THÖR-MAGNI helmets also with the people.

    python benchmarks/block_validation.py --reaching training/reaching.toml --walking training/walking.toml
    python benchmarks/block_validation.py --shipped   # the models in models/ on the two fixed splits only
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from pathlib import Path

import numpy as np
import torch

from legibml.datasets import TrajectoryDataset, load_dataset, to_table_frame
from legibml.bootstrap import paired_bootstrap
from legibml.evaluation import expected_calibration_error, fit_beta, goal_costs, prediction_outcomes
from legibml.observation import DEFAULT_FRACTIONS
from legibml.human import LearnedModel, ShortestPathModel
from legibml.training import train

ROOT = Path(__file__).resolve().parents[1]
FRACTIONS = [0.1, 0.2, 0.3, 0.4]
PEOPLE_BLOCKED = ("thor-logo", "thor-person")   # test walks of all 6 helmets: people as bootstrap units too


def regroup(dataset: TrajectoryDataset, test: set[str]) -> TrajectoryDataset:
    """All trajectories, the test split being those whose goal is in ``test``.

    Only the test trajectories' groups are renamed (by goal), so the
    training part keeps its own groups: the blocks a training job holds out
    for β are its people or recordings, as on the shipped split.
    """
    trajs = tuple(dataclasses.replace(t, group=f"{t.goal}|{t.group}") if t.goal in test else t for t in dataset)
    groups = frozenset(t.group for t in trajs if t.goal in test)
    return TrajectoryDataset(dataset.name, trajs, dataset.goals, dataset.frame, dataset.source, groups)


def folds(scheme: str) -> list[TrajectoryDataset]:
    if scheme.startswith("kinect"):
        data = to_table_frame(load_dataset("kinect"))
    else:
        data = load_dataset("thor-magni")
    if scheme.endswith("logo"):
        return [regroup(data, {g}) for g in data.goal_ids]
    if scheme == "thor-person":
        people = sorted({t.group for t in data})
        return [TrajectoryDataset(data.name, data.trajectories, data.goals, data.frame, data.source, frozenset({p}))
                for p in people]
    return [data]


def summary(logp: np.ndarray, truth: np.ndarray) -> dict[str, list[float] | float]:
    """Accuracy and mean log P per fraction, ECE pooled over fractions; ``logp (N, F, G)``.

    The same figures as :func:`legibml.evaluation.score_costs` (strict argmax,
    :func:`~legibml.evaluation.expected_calibration_error`), pooled over folds.
    """
    walks = prediction_outcomes(logp, truth)
    return {
        "accuracy": walks["correct"].mean(0).tolist(),
        "log_p": walks["log_p"].mean(0).tolist(),
        "ece": expected_calibration_error(torch.as_tensor(walks["confidence"]).reshape(-1),
                                          torch.as_tensor(walks["correct"]).reshape(-1)),
        "n": int(logp.shape[0]),
    }


def differences(learned: np.ndarray, straight: np.ndarray, truth: np.ndarray,
                blocks: np.ndarray | None = None) -> dict[str, list]:
    """95 % paired bootstrap intervals of learned − straight line (:func:`legibml.bootstrap.paired_bootstrap`).

    Returns:
        ``{"accuracy": [[lo, hi]] * F, "log_p": [[lo, hi]] * F, "ece": [lo, hi]}``, the ECE pooled over fractions.
    """
    d = paired_bootstrap(straight, learned, truth, blocks=blocks)
    return {"accuracy": [list(v) for v in d.accuracy], "log_p": [list(v) for v in d.mean_log_prob],
            "ece": list(d.pooled_ece)}


def run_scheme(scheme: str, config: Path | None, shipped: Path | None) -> dict[str, dict]:
    learned, base, truth, people = [], [], [], []
    for fold in folds(scheme):
        train_set, test_set = fold.split("train"), fold.split("test")
        baseline = ShortestPathModel()
        baseline.beta = fit_beta(goal_costs(train_set, baseline, list(DEFAULT_FRACTIONS)))
        base.append(goal_costs(test_set, baseline, FRACTIONS).log_posterior(baseline.beta).numpy())
        truth.append(np.array([test_set.goal_ids.index(t.goal) for t in test_set]))
        people.append(np.array([t.group.split("|")[-1] for t in test_set]))   # leave-a-goal-out renames "goal|group"
        if shipped is not None:
            model = LearnedModel.load(shipped)
            test_set = model.frame.map(test_set)
        else:
            with tempfile.TemporaryDirectory() as tmp:
                model = train(config, output=tmp, dataset=fold, progress=False, log=lambda s: None).model
        learned.append(goal_costs(test_set, model, FRACTIONS).log_posterior(model.beta).numpy())
        print(f"  {scheme} fold: test {len(test_set)}, beta learned {model.beta:.3g}, straight {baseline.beta:.3g}; "
              f"{model!r}", flush=True)
    t, a, b = np.concatenate(truth), np.concatenate(learned), np.concatenate(base)
    out = {"straight": summary(b, t), "learned": summary(a, t), "difference": differences(a, b, t)}
    if scheme in PEOPLE_BLOCKED:
        out["difference_by_person"] = differences(a, b, t, blocks=np.concatenate(people))
    return out


def print_table(results: dict[str, dict]) -> None:
    head = " | ".join(f"acc {f:.1f}" for f in FRACTIONS) + " | " + " | ".join(f"logP {f:.1f}" for f in FRACTIONS)
    print(f"| scheme | model | n | {head} | ECE |")
    print("|---" * (4 + 2 * len(FRACTIONS)) + "|")
    for scheme, res in results.items():
        for name in ("straight", "learned"):
            r = res[name]
            cells = " | ".join(f"{a:.3f}" for a in r["accuracy"]) + " | " + " | ".join(f"{v:.3f}" for v in r["log_p"])
            print(f"| {scheme} | {name} | {r['n']} | {cells} | {r['ece']:.3f} |")
    print("\nlearned - straight line, 95 % paired bootstrap intervals (walks, or people, as units):")
    print(f"| scheme | {' | '.join(f'acc {f:.1f} (points)' for f in FRACTIONS)} | "
          f"{' | '.join(f'logP {f:.1f}' for f in FRACTIONS)} | ECE |")
    print("|---" * (2 + 2 * len(FRACTIONS)) + "|")
    for scheme, res in results.items():
        for key, units in (("difference", "walks"), ("difference_by_person", "people")):
            if key not in res:
                continue
            d = res[key]
            acc = " | ".join(f"{round(100 * lo, 1) + 0.0:+.1f} to {round(100 * hi, 1) + 0.0:+.1f}"
                             for lo, hi in d["accuracy"])
            logp = " | ".join(f"{lo:+.3f} to {hi:+.3f}" for lo, hi in d["log_p"])
            print(f"| {scheme} ({units}) | {acc} | {logp} | {d['ece'][0]:+.3f} to {d['ece'][1]:+.3f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reaching", type=Path, default=ROOT / "training" / "reaching.toml")
    parser.add_argument("--walking", type=Path, default=ROOT / "training" / "walking.toml")
    parser.add_argument("--schemes", default="kinect-valid,kinect-logo,thor-helmets,thor-logo,thor-person")
    parser.add_argument("--shipped", action="store_true", help="evaluate models/*.pt on the fixed splits instead")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {}
    for scheme in args.schemes.split(","):
        config = args.reaching if scheme.startswith("kinect") else args.walking
        shipped = None
        if args.shipped:
            if scheme.endswith("logo") or scheme == "thor-person":
                continue
            shipped = ROOT / "models" / ("reaching.pt" if scheme.startswith("kinect") else "walking.pt")
        results[scheme] = run_scheme(scheme, config, shipped)
    print_table(results)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
