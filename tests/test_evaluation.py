"""Goal-prediction evaluation: a hand-made case, a numpy reference, the CLI, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from legibml.cli import main
from legibml.datasets import Trajectory, TrajectoryDataset, load_dataset, write_canonical
from legibml.evaluation import evaluate_goal_prediction, goal_log_posteriors
from legibml.observation import observed_samples
from legibml.human import ShortestPathModel


def symmetric_walk(n: int = 201) -> TrajectoryDataset:
    """A straight walk from the origin to goal 'a' = (1, 1); goal 'b' = (1, -1) mirrors it.

    The first two samples coincide, so the earliest observation is the start itself.
    """
    s = np.concatenate([[0.0], np.linspace(0.0, 1.0, n - 1)])
    walk = Trajectory(id="w", t=np.arange(n) * 0.1, positions=np.stack([s, s], 1), goal="a", group="g")
    return TrajectoryDataset("toy", (walk,), {"a": np.array([1.0, 1.0]), "b": np.array([1.0, -1.0])}, "toy frame", "<toy>")


def test_observed_samples() -> None:
    assert observed_samples(10, 0.1) == 2
    assert observed_samples(10, 0.5) == 6  # floor(4.5 + 0.5) + 1
    assert observed_samples(10, 1.0) == 10
    assert observed_samples(2, 0.01) == 2


def test_symmetric_goals_half_at_start_certain_at_end() -> None:
    data = symmetric_walk()
    p = np.exp(goal_log_posteriors(data, ShortestPathModel(), [1e-3, 0.5, 1.0], beta=50.0).numpy())[0]
    assert p[0] == pytest.approx([0.5, 0.5], abs=1e-12)
    assert p[1, 0] > 0.99 and p[2, 0] > 1 - 1e-12
    res = evaluate_goal_prediction(data, ShortestPathModel(), [1e-3, 1.0], beta=50.0)
    assert res[0].accuracy == 0.0  # a tie is not a correct prediction
    assert res[0].brier == pytest.approx(0.5)
    assert res[0].mean_log_prob == pytest.approx(np.log(0.5))
    assert res[1].accuracy == 1.0 and res[1].brier < 1e-12


def test_matches_numpy_straight_line_dragan() -> None:
    data = load_dataset("thor-magni", split="test")
    fractions, beta = [0.1, 0.3, 0.6], 1.3
    goals = data.goal_positions()
    correct = np.zeros(len(fractions))
    logp_true = np.zeros(len(fractions))
    for traj in data:
        for j, f in enumerate(fractions):
            k = max(2, int(np.floor(f * (len(traj) - 1) + 0.5)) + 1)
            obs = traj.positions[:k]
            walked = np.linalg.norm(np.diff(obs, axis=0), axis=1).sum()
            logits = -beta * (walked + np.linalg.norm(goals - obs[-1], axis=1) - np.linalg.norm(goals - obs[0], axis=1))
            logp = logits - np.logaddexp.reduce(logits)
            true = data.goal_ids.index(traj.goal)
            correct[j] += logp[true] > np.delete(logp, true).max()
            logp_true[j] += logp[true]
    res = evaluate_goal_prediction(data, ShortestPathModel(), fractions, beta)
    assert [r.accuracy for r in res] == pytest.approx(correct / len(data), abs=1e-12)
    assert [r.mean_log_prob for r in res] == pytest.approx(logp_true / len(data), abs=1e-9)


def test_cli_json_on_canonical_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    traj, goals = tmp_path / "t.csv", tmp_path / "g.csv"
    write_canonical(symmetric_walk(), traj, goals)
    png = tmp_path / "acc.png"
    code = main(["evaluate", "--trajectories", str(traj), "--goals", str(goals), "--fractions", "0.001,1",
                 "--beta", "50", "--json", "--plot", str(png)])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n"] == 1
    assert [r["fraction"] for r in report["results"]] == [0.001, 1.0]
    assert report["results"][1]["accuracy"] == 1.0
    assert set(report["results"][0]) == {"fraction", "accuracy", "mean_log_prob", "brier", "ece", "impossible", "moved"}
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_cli_named_dataset_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--dataset", "thor-magni", "--split", "test", "--fractions", "0.1,0.2,0.3"]) == 0
    out = capsys.readouterr().out
    assert "32 trajectories" in out
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines() if line.strip()[:4] in ("0.10", "0.20", "0.30")}
    # The shortest path's accuracy column at 10 / 20 / 30 % (the reference figures in the README).
    assert [rows[f][0] for f in ("0.10", "0.20", "0.30")] == ["0.688", "0.750", "0.875"]


def test_cli_thor_magni_format_reads_goals_beside_the_file(capsys: pytest.CaptureFixture[str]) -> None:
    from legibml.datasets import shipped_datasets_dir

    path = shipped_datasets_dir() / "thor-magni" / "Scenario_5.csv"
    assert main(["evaluate", "--trajectories", str(path), "--format", "thor-magni", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n"] == 140 and "goals_positions.csv" in report["goals"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--trajectories", "t.csv"], "needs a goals file"),
        (["--dataset", "thor-magni", "--trajectories", "t.csv"], "expected exactly one of them"),
        ([], "expected exactly one of them"),
        (["--dataset", "thor-magni", "--model", "oracle"], "unknown human model 'oracle'"),
    ],
)
def test_cli_bad_arguments(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", *argv]) == 2
    assert message in capsys.readouterr().err


def test_cli_bad_fractions(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["evaluate", "--dataset", "thor-magni", "--fractions", "0,0.5"])
    assert "expected fractions in (0, 1]" in capsys.readouterr().err


def test_fit_beta_maximises_log_likelihood() -> None:
    from legibml.evaluation import fit_beta, goal_costs

    data = load_dataset("thor-magni", split="train")
    model = ShortestPathModel()
    beta = fit_beta(goal_costs(data, model, [0.2, 0.5]))

    def mean_logp(b: float) -> float:
        return float(np.mean([r.mean_log_prob for r in evaluate_goal_prediction(data, model, [0.2, 0.5], b)]))

    assert mean_logp(beta) >= max(mean_logp(beta * 1.3), mean_logp(beta / 1.3))
