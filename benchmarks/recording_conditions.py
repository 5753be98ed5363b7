"""Held-out goal prediction when the recordings differ from the training ones: lab frame, lab size, speed, rate.

The issue's check is on recordings this repository does not have (another
THÖR lab, another person at the Kinect table). What such recordings can
differ in, and these data can stand in for, is applied to the held-out
trajectories, which are then written as canonical CSV and scored through
the command a user runs (``legibml evaluate --trajectories ... --goals ...
--in-model-frame --json``), the shipped learned model against the straight
line, each with its card's β:

- walking (THÖR-MAGNI's held-out helmets, 32 walks, lab frame): the lab
  turned by 127° and moved by (20, −7) m; mirrored (y → −y); scaled by
  0.5–2 in space and time together (a smaller or larger lab, the same
  walking speeds); walkers 0.7× and 1.4× as fast (time scaled); resampled
  (linear interpolation) at 1.25, 5, 10 and 100 Hz (recorded at 2.5 Hz);
- reaching (Kinect's validation reaches, 37, table frame; skipped without
  the Kinect file): a person 0.7× and 1.4× as fast; resampled at 10, 30
  and 60 Hz (recorded at about 20 Hz).

The learned costs are built from relative positions, so the frame changes
must leave every figure unchanged (``tests/test_cli.py`` checks that);
the others show how far the figures move. Writes
``benchmarks/results/recording_conditions.json``.

    python benchmarks/recording_conditions.py
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from _common import machine
from legibml.cli import main as legibml
from legibml.datasets import Trajectory, TrajectoryDataset, load_dataset, write_canonical
from legibml.human import LearnedModel

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "recording_conditions.json"
FRACTIONS = (0.1, 0.2, 0.3, 0.4)


@dataclass(frozen=True)
class Condition:
    """How recordings differ: positions (and goals) mapped, times scaled, then resampled.

    Attributes:
        space: Maps positions ``(..., d)`` in metres, the goals' as the samples'.
        time: Factor on the sample times (2: half as fast).
        rate: Hz to resample at (linear interpolation from the first
            sample; the ends alone when the walk is shorter than one
            period), or ``None``.
    """

    space: Callable[[np.ndarray], np.ndarray] = lambda p: p
    time: float = 1.0
    rate: float | None = None

    def apply(self, data: TrajectoryDataset) -> TrajectoryDataset:
        """``data`` as recorded under this condition."""
        trajectories = []
        for tr in data:
            t, p = tr.t * self.time, self.space(tr.positions)
            if self.rate is not None:
                new = np.arange(t[0], t[-1] + 1e-9, 1.0 / self.rate)
                new = new if new.size >= 2 else t[[0, -1]]
                t, p = new, np.stack([np.interp(new, t, p[:, i]) for i in range(p.shape[1])], axis=1)
            trajectories.append(Trajectory(tr.id, t, p, tr.goal, tr.group))
        goals = {g: self.space(p) for g, p in data.goals.items()}
        return TrajectoryDataset(data.name, tuple(trajectories), goals, data.frame, data.source, data.test_groups)


def evaluate(data: TrajectoryDataset, model: Path, betas: tuple[float, float], folder: Path) -> dict:
    """``legibml evaluate`` on ``data`` written as canonical CSV: the straight line, then the learned model."""
    trajectories, goals = folder / "trajectories.csv", folder / "goals.csv"
    write_canonical(data, trajectories, goals)
    argv = ["evaluate", "--trajectories", str(trajectories), "--goals", str(goals), "--in-model-frame",
            "--fractions", ",".join(map(str, FRACTIONS)), "--model", "shortest-path", "--model", str(model),
            "--beta", repr(betas[0]), "--beta", repr(betas[1]), "--resamples", "0", "--json"]
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = legibml(argv)
    if code != 0:
        raise RuntimeError(f"legibml evaluate exited {code}: {stderr.getvalue()}")
    report = json.loads(stdout.getvalue())
    out: dict = {"n": report["n"], "samples": int(np.median([len(tr) for tr in data]))}
    for key, entry in zip(("straight", "learned"), report["models"]):
        out[key] = {"accuracy": [r["accuracy"] for r in entry["results"]],
                    "log_p": [r["mean_log_prob"] for r in entry["results"]],
                    "outside_domain": entry["outside_domain"]}
    return out


def conditions(domain: str) -> dict[str, Condition]:
    """The conditions of a domain, by name."""
    table = {"as recorded": Condition()}
    if domain == "walking":
        angle = np.deg2rad(127.0)
        turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        shift = np.array([20.0, -7.0])
        table["turned 127° and moved (20, −7) m"] = Condition(lambda p: p @ turn.T + shift)
        table["mirrored (y → −y)"] = Condition(lambda p: p * np.array([1.0, -1.0]))
        for s in (0.5, 0.75, 1.5, 2.0):
            table[f"lab ×{s} (space and time)"] = Condition(lambda p, s=s: p * s, time=s)
    for speed in (0.7, 1.4):
        table[f"{speed}× as fast"] = Condition(time=1 / speed)
    for rate in ((1.25, 5, 10, 100) if domain == "walking" else (10, 30, 60)):
        table[f"resampled at {rate} Hz"] = Condition(rate=rate)
    return table


def main() -> None:
    torch.set_num_threads(1)
    print(f"machine: {machine()}")
    out: dict[str, dict] = {}
    for domain, name in (("walking", "thor-magni"), ("reaching", "kinect")):
        try:
            raw = load_dataset(name)
        except FileNotFoundError as exc:
            print(f"{domain}: skipped ({exc})")
            continue
        path = ROOT / "models" / f"{domain}.pt"
        model = LearnedModel.load(path)
        card = json.loads(path.with_suffix(".json").read_text())
        betas = (float(card["evaluation"]["shortest_path_beta"]), float(card["beta"]))
        test = model.frame.map(raw).split("test")
        out[domain] = {}
        with tempfile.TemporaryDirectory() as tmp:
            for label, condition in conditions(domain).items():
                row = evaluate(condition.apply(test), path, betas, Path(tmp))
                out[domain][label] = row
                acc = " ".join(f"{a:.3f}/{b:.3f}" for a, b in zip(row["learned"]["accuracy"],
                                                                  row["straight"]["accuracy"]))
                print(f"{domain:8s} {label:34s} n {row['n']:3d}  accuracy learned/straight {acc}  "
                      f"outside {row['learned']['outside_domain']}", flush=True)
    OUT.write_text(json.dumps(out, indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
