"""Goal prediction with learned models: the straight line nested, noisy observations, calibration, β precedence."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from legibml.datasets import Trajectory, TrajectoryDataset
from legibml.evaluation import expected_calibration_error, goal_costs, score_costs
from legibml.human import FEATURES, LearnedModel, ShortestPathModel, resolve_human
from legibml.scene import Scene

ROOT = Path(__file__).resolve().parents[1]


def _reaches(dim: int, seed: int = 0, count: int = 12) -> TrajectoryDataset:
    rng = np.random.default_rng(seed)
    goals = {"a": np.r_[0.3, 0.4, np.zeros(dim - 2)], "b": np.r_[-0.2, 0.45, np.zeros(dim - 2)],
             "c": np.r_[0.0, 0.5, np.zeros(dim - 2)]}
    trajs = []
    for i in range(count):
        g = "abc"[i % 3]
        tau = np.linspace(0, 1, 15)[:, None]
        path = tau * goals[g] + 0.02 * np.sin(np.pi * tau) * rng.normal(size=dim)
        trajs.append(Trajectory(f"t{i}", np.arange(15) * 0.05, path, g, f"g{i}"))
    return TrajectoryDataset("toy", tuple(trajs), goals, "f", "<memory>")


def _length_only(dim: int) -> LearnedModel:
    weights = torch.zeros(len(FEATURES), dtype=torch.float64)
    weights[FEATURES.index("length")] = 1.0
    return LearnedModel(weights, torch.ones(len(FEATURES), dtype=torch.float64), dim=dim, iterations=20)


@pytest.mark.parametrize("dim", [2, 3])
def test_with_only_length_the_learned_model_is_the_shortest_path_model(dim: int) -> None:
    data = _reaches(dim)
    fractions = [0.2, 0.5, 0.8]
    learned = goal_costs(data, _length_only(dim), fractions)
    straight = goal_costs(data, ShortestPathModel(), fractions)
    # Segment lengths are rounded at zero (SEGMENT_ROUNDING, 1e-5 m): each segment is up to that much shorter,
    # nearly the same offset for every goal, so the posteriors agree to about 1e-6 (the bound is β·3·L·ε).
    for beta in (1.0, 10.0):
        torch.testing.assert_close(learned.log_posterior(beta), straight.log_posterior(beta), atol=1e-5, rtol=0)


def test_an_observation_under_the_table_gives_a_sane_posterior() -> None:
    data = _reaches(3)
    sunk = []
    for t in data:
        p = t.positions.copy()
        p[1:4, 2] -= 0.06  # the hand "under" the table by sensor noise
        sunk.append(Trajectory(t.id, t.t, p, t.goal, t.group))
    data = TrajectoryDataset(data.name, tuple(sunk), data.goals, data.frame, data.source)
    weights = torch.zeros(len(FEATURES), dtype=torch.float64)
    weights[FEATURES.index("length")] = 1.0
    weights[FEATURES.index("velocity")] = 0.5
    model = LearnedModel(weights, torch.ones(len(FEATURES), dtype=torch.float64), dim=3, iterations=20)
    costs = goal_costs(data, model, [0.2])
    assert int(costs.moved.sum()) > 0
    result = score_costs(costs, [0.2], 10.0)[0]
    assert result.moved == int(costs.moved.sum())
    assert math.isfinite(result.mean_log_prob) and result.mean_log_prob > -5


def test_expected_calibration_error_against_a_direct_count() -> None:
    rng = np.random.default_rng(0)
    conf = rng.uniform(0.3, 1.0, 500)
    correct = rng.uniform(size=500) < conf ** 2
    expected = 0.0
    for lo in np.arange(10) / 10:
        inside = (conf >= lo) & (conf < lo + 0.1) if lo < 0.9 else (conf >= lo)
        if inside.any():
            expected += inside.sum() / 500 * abs(correct[inside].mean() - conf[inside].mean())
    got = expected_calibration_error(torch.as_tensor(conf), torch.as_tensor(correct))
    assert got == pytest.approx(expected, abs=1e-12)
    assert expected_calibration_error(torch.ones(4, dtype=torch.float64), torch.ones(4, dtype=torch.bool)) == 0.0


def test_beta_and_clearance_precedence(tmp_path: Path) -> None:
    text = (ROOT / "search" / "scenes" / "tabletop.toml").read_text()
    plain = tmp_path / "plain.toml"
    plain.write_text(text.replace("clearance = 0.02", "# no clearance"))
    model = LearnedModel(torch.ones(len(FEATURES)), torch.ones(len(FEATURES)), dim=3, beta=17.5, clearance=0.04)
    setup = resolve_human(Scene.from_file(plain), model)
    assert (setup.beta, setup.origin["beta"]) == (17.5, "model")
    assert (setup.clearance, setup.origin["clearance"]) == (0.04, "model")
    assert (setup.model.clearance, resolve_human(Scene.from_file(plain), "shortest-path").clearance) == (0.04, 0.0)
    explicit = tmp_path / "explicit.toml"
    explicit.write_text(text + "\n[legibility]\nbeta = 3.0\n" if "[legibility]" not in text else
                        text.replace("[legibility]", "[legibility]\nbeta = 3.0", 1))
    setup = resolve_human(Scene.from_file(explicit), model)
    assert (setup.beta, setup.origin["beta"]) == (3.0, "scene")
    setup = resolve_human(Scene.from_file(explicit), model, beta=5.0, clearance=0.1)
    assert (setup.beta, setup.origin["beta"], setup.clearance) == (5.0, "command line", 0.1)
    assert setup.model.clearance == 0.1 and model.clearance == 0.04  # the caller's model is not changed
    shortest = resolve_human(Scene.from_file(plain), "shortest-path")
    assert shortest.origin["beta"] == "scene default" and shortest.beta == 10.0
    with pytest.raises(ValueError, match="beta must be a positive finite number"):
        resolve_human(Scene.from_file(plain), model, beta=float("nan"))
