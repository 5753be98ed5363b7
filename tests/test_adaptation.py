"""The belief over human models: the mixture, learning per person, the stream's person message, evaluate --adapt."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from legibml.adaptation import (
    AdaptivePredictor,
    ModelPrior,
    adaptive_log_posteriors,
    fit_model_prior,
    load_prior,
)
from legibml.cli import main
from legibml.datasets import Trajectory, TrajectoryDataset, write_canonical
from legibml.errors import ConfigError
from legibml.evaluation import GoalCosts, goal_costs
from legibml.human import ShortestPathModel
from legibml.predictor import BETA_FACTORS, GoalPredictor, _joint_belief, joint_posterior, replay
from legibml.scene import SceneBatch
from legibml.stream import run_lines

ROOT = Path(__file__).resolve().parents[1]
GOALS = {"left": [-0.3, 0.5], "right": [0.3, 0.5]}


def _straight(beta: float = 8.0) -> ShortestPathModel:
    model = ShortestPathModel()
    model.beta = beta
    model.rest_speed = 0.05
    return model


def _scene() -> SceneBatch:
    return SceneBatch.free(torch.tensor([[[-1.0, -1.0], [1.0, 1.0]]], dtype=torch.float64),
                           torch.tensor([[0.0, 0.0]], dtype=torch.float64),
                           torch.tensor([list(GOALS.values())], dtype=torch.float64))


def _pair(prior: list[float] | None = None) -> AdaptivePredictor:
    """A belief over two straight-line models: one sees the goals where they are, one with them swapped."""
    right = GoalPredictor(_straight(), GOALS, _scene(), detect_end=False)
    swapped = GoalPredictor(_straight(), {"left": GOALS["right"], "right": GOALS["left"]}, _scene(), detect_end=False)
    return AdaptivePredictor([right, swapped], ["true", "swapped"], prior)


def _reach(predictor, goal: str, t0: float, steps: int = 10, bend: float = 0.0) -> list:
    """A reach from the origin to a goal (bowed sideways by ``bend`` metres at its middle), one sample each 0.05 s."""
    end = np.asarray(GOALS[goal])
    predictor.reset([0.0, 0.0], t0)
    out = []
    for k in range(1, steps + 1):
        s = k / steps
        point = end * s + bend * math.sin(math.pi * s) * np.array([1.0, 0.0])
        out.append(predictor.update(t0 + 0.05 * k, point))
    return out


def _brute_force(excess: np.ndarray, betas: np.ndarray, dim: int, prior: np.ndarray) -> np.ndarray:
    """The joint belief's goal marginal, summed term by term."""
    low = min(min(e for e in excess if math.isfinite(e)), 0.0)
    joint = np.zeros((len(betas), len(excess)))
    for b, beta in enumerate(betas):
        for v, e in enumerate(excess):
            if math.isfinite(e):
                joint[b, v] = prior[b] * beta ** (dim / 2) * math.exp(-beta * (e - low))
    return joint.sum(0) / joint.sum()


def test_the_joint_belief_equals_a_brute_force_reference_compiled_and_vectorised() -> None:
    rng = np.random.default_rng(0)
    for dim in (2, 3):
        excess = rng.uniform(-0.2, 2.0, 5)
        excess[3] = math.inf
        betas = 4.0 * np.asarray(BETA_FACTORS)
        prior = rng.dirichlet(np.ones(len(betas)))
        reference = _brute_force(excess, betas, dim, prior)
        compiled, _ = _joint_belief(0.4, excess + 1.0, np.full(5, 1.4), betas, dim, np.log(prior))
        vectorised, by_beta = joint_posterior(excess[None], betas, dim, np.log(prior))
        assert np.allclose(compiled, reference, atol=1e-12) and np.allclose(vectorised[0], reference, atol=1e-12)
        assert reference[3] == 0 and abs(reference.sum() - 1) < 1e-12
        assert np.allclose(np.exp(by_beta[0]).sum(-1), 1.0)


def test_the_mixture_is_the_models_beliefs_weighed_and_sums_to_one() -> None:
    adaptive = _pair([0.3, 0.7])
    alone = [GoalPredictor(_straight(), GOALS, _scene(), detect_end=False),
             GoalPredictor(_straight(), {"left": GOALS["right"], "right": GOALS["left"]}, _scene(), detect_end=False)]
    mixed = _reach(adaptive, "left", 0.0, bend=0.1)
    each = [_reach(p, "left", 0.0, bend=0.1) for p in alone]
    for belief, a, b in zip(mixed, *each):
        assert abs(sum(belief.probabilities.values()) - 1) < 1e-12
        for g in GOALS:
            assert belief.probabilities[g] == pytest.approx(0.3 * a.probabilities[g] + 0.7 * b.probabilities[g], abs=1e-12)
        assert belief.models == {"true": 0.3, "swapped": 0.7}


def test_a_reach_that_ends_by_itself_ends_the_mixtures_commitment_as_one_models() -> None:
    models = [GoalPredictor(_straight(), GOALS, _scene()), GoalPredictor(_straight(4.0), GOALS, _scene())]
    adaptive, alone = AdaptivePredictor(models, ["a", "b"]), GoalPredictor(_straight(), GOALS, _scene())
    streams = []
    for predictor in (adaptive, alone):
        reach = _reach(predictor, "left", 0.0, steps=12)
        assert reach[-1].reaching and reach[-1].committed == "left"
        rest = [predictor.update(0.6 + 0.05 * k, GOALS["left"]) for k in range(1, 6)]
        assert not rest[-1].reaching and rest[-1].committed is None  # ended by the speed: nothing committed
        streams.append([b.reaching for b in reach + rest])
    assert streams[0] == streams[1]  # the mixture's reach ends where one model's does


def test_the_belief_moves_to_the_model_that_generated_the_reaches_and_new_person_forgets() -> None:
    adaptive = _pair()
    t = 0.0
    for goal in ("left", "right", "left", "left", "right"):
        _reach(adaptive, goal, t)
        scores = adaptive.learn(goal)
        assert scores is not None and scores["true"] > scores["swapped"]
        assert adaptive.learn(goal) is None  # a reach is learned from once
        t += 1.0
    assert adaptive.model_belief["true"] > 0.9
    last = _reach(adaptive, "right", t)[2]
    assert last.most_likely == "right" and last.models is not None and last.models["true"] > 0.9
    adaptive.reset([0.0, 0.0], t + 1.0)   # a new reach keeps what was learned
    assert adaptive.model_belief["true"] > 0.9
    adaptive.new_person()
    assert adaptive.model_belief == {"true": 0.5, "swapped": 0.5}
    assert all(np.allclose(p.beta_log_prior, -math.log(len(BETA_FACTORS))) for p in adaptive.predictors)


def test_a_person_unlike_the_model_moves_the_beta_belief_down() -> None:
    predictor = GoalPredictor(_straight(60.0), GOALS, _scene(), detect_end=False)
    for k in range(4):   # reaches that bow far toward the other goal before turning to their own
        _reach(predictor, "left", 2.0 * k, bend=0.45)
        predictor.learn("left")
    prior = np.exp(predictor.beta_log_prior)
    assert abs(prior.sum() - 1) < 1e-12 and prior.argmax() < len(BETA_FACTORS) - 1
    predictor.new_person()
    assert np.allclose(np.exp(predictor.beta_log_prior), 1 / len(BETA_FACTORS))


def _synthetic(n: int = 6) -> TrajectoryDataset:
    """Straight reaches to alternating goals by two people, ``group`` A and B, 11 samples each."""
    trajectories = []
    for i in range(n):
        goal = ("left", "right")[i % 2]
        s = np.linspace(0, 1, 11)[:, None]
        trajectories.append(Trajectory(id=f"r{i}", t=np.linspace(0, 0.5, 11), positions=s * np.asarray(GOALS[goal]),
                                       goal=goal, group="AB"[i // (n // 2)]))
    return TrajectoryDataset("synthetic", trajectories, {g: np.asarray(p) for g, p in GOALS.items()}, "floor test frame",
                             "synthetic")


def test_adaptive_log_posteriors_reproduce_the_online_replay() -> None:
    data = _synthetic()
    straight, swapped_model = _straight(), _straight()
    swapped = TrajectoryDataset(data.name, data.trajectories, {"left": np.asarray(GOALS["right"]),
                                                               "right": np.asarray(GOALS["left"])}, data.frame, data.source)
    fractions = [0.1, 0.2, 0.3, 0.4, 0.6, 0.8]
    costs = [goal_costs(data, straight, fractions), goal_costs(swapped, swapped_model, fractions)]
    run = adaptive_log_posteriors(costs, [8.0, 8.0], 2, [t.group for t in data], ["true", "swapped"], [0.5, 0.5],
                                  [0, 1, 2, 3], list(range(6)))
    assert run.earlier.tolist() == [0, 1, 2, 0, 1, 2] and set(run.model_belief) == {"A", "B"}
    assert np.allclose(np.exp(run.log_posterior).sum(-1), 1.0)
    adaptive = _pair()
    result = replay(adaptive, data, [0.1, 0.2, 0.3, 0.4], adapt_by="group")
    truth = costs[0].truth.numpy()
    offline = np.take_along_axis(run.log_posterior, truth[:, None, None].repeat(4, 1), -1)[..., 0].mean(0)
    for row, value in zip(result.results, offline):
        assert row["mean_log_prob"] == pytest.approx(value, abs=1e-6)
    assert result.model_belief is not None
    for group in ("A", "B"):
        assert result.model_belief[group]["true"] == pytest.approx(run.model_belief[group]["true"], abs=1e-6)


def test_fit_model_prior_prefers_the_model_that_predicts_held_out_people() -> None:
    truth = torch.tensor([0, 1, 0, 1])
    good = torch.tensor([[0.0, 1.0], [1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])[:, None, :].repeat(1, 2, 1)
    costs = [GoalCosts(torch.zeros(4, 2), good, torch.zeros(4, 2, 2), truth, torch.zeros(4, 2, dtype=torch.bool)),
             GoalCosts(torch.zeros(4, 2), 1 - good, torch.zeros(4, 2, 2), truth, torch.zeros(4, 2, dtype=torch.bool))]
    prior, grids, score = fit_model_prior(costs, [5.0, 5.0], 2, ["a", "a", "b", "b"], ["good", "bad"], [0, 1])
    assert prior[0] > 0.5 and math.isfinite(score) and sum(prior) == pytest.approx(1.0)
    assert len(grids) == 2 and all(sum(g) == pytest.approx(1.0) and len(g) == len(BETA_FACTORS) for g in grids)


def test_the_stream_keeps_the_belief_across_reaches_and_forgets_it_for_a_new_person() -> None:
    adaptive = _pair()
    lines = []
    t = 0.0
    for goal in ("left", "right", "left"):
        lines.append(json.dumps({"reset": True, "start": [0.0, 0.0], "t": t}))
        end = np.asarray(GOALS[goal])
        lines += [json.dumps({"t": t + 0.05 * k, "position": (end * k / 10).tolist()}) for k in range(1, 11)]
        lines.append(json.dumps({"complete": goal}))
        t += 1.0
    lines += [json.dumps({"person": "new"}), json.dumps({"person": "old"}), json.dumps({"t": t, "position": [0.0, 0.0]})]
    out = io.StringIO()
    run_lines(adaptive, lines, out)
    replies = [json.loads(line) for line in out.getvalue().splitlines()]
    beliefs = [r for r in replies if "probabilities" in r]
    assert beliefs[0]["models"] == {"true": 0.5, "swapped": 0.5}
    assert beliefs[-2]["models"]["true"] > 0.75   # the third reach, after two learned ones
    assert replies[-3] == {"person": "new", "goals": ["left", "right"], "version": 1}
    assert replies[-2]["error"].startswith(f"line {len(lines) - 1}: expected {{\"person\": \"new\"}}")
    assert beliefs[-1]["models"] == {"true": 0.5, "swapped": 0.5}


def test_bad_adaptive_predictors_and_priors(tmp_path: Path) -> None:
    one = GoalPredictor(_straight(), GOALS, _scene())
    with pytest.raises(ValueError, match="at least two models"):
        AdaptivePredictor([one], ["a"])
    other = GoalPredictor(_straight(), {"left": GOALS["left"]}, _scene())
    with pytest.raises(ValueError, match="other goals"):
        AdaptivePredictor([one, other], ["a", "b"])
    with pytest.raises(ValueError, match="summing to 1"):
        AdaptivePredictor([one, GoalPredictor(_straight(), GOALS, _scene())], ["a", "b"], [0.5, 0.6])
    with pytest.raises(ValueError, match="adapt_by"):
        replay(one, _synthetic(), [0.5], adapt_by="person")
    assert load_prior(["x", "shortest-path"]) == ModelPrior.uniform(["x", "shortest-path"])
    shipped = load_prior(["shortest-path", "walking"])
    assert set(shipped.weights) == {"walking", "shortest-path"} and sum(shipped.weights.values()) == pytest.approx(1)
    bad = tmp_path / "prior.json"
    bad.write_text(json.dumps({"version": 1, "sets": [{"models": [{"model": "a", "prior": 1.5, "beta": 1},
                                                                 {"model": "b", "prior": 0.5, "beta": 1}]}]}))
    with pytest.raises(ConfigError, match=r"sets\[0\]\.models\[0\]\.prior.*probability"):
        load_prior(["a", "b"], bad)
    bad.write_text(json.dumps({"version": 2}))
    with pytest.raises(ConfigError, match="version"):
        load_prior(["a", "b"], bad)


def _write(tmp_path: Path) -> tuple[Path, Path]:
    data = _synthetic(8)
    trajectories, goals = tmp_path / "reaches.csv", tmp_path / "goals.csv"
    write_canonical(data, trajectories, goals)
    return trajectories, goals


def test_evaluate_adapt_json_shape(tmp_path: Path, capsys) -> None:
    trajectories, goals = _write(tmp_path)
    args = ["evaluate", "--trajectories", str(trajectories), "--goals", str(goals), "--model", "shortest-path",
            "--model", "shortest-path", "--adapt", "--fractions", "0.1,0.3", "--json", "--resamples", "50"]
    assert main(args) == 2 and "distinct models" in capsys.readouterr().err
    assert main(args[:7] + ["--adapt", "--json"]) == 2
    assert "at least two --model" in capsys.readouterr().err
    assert main(args[:7] + ["--adapt-by", "group"]) == 2 and "needs --adapt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(args[:7] + ["--adapt", "--adapt-by", "person"])
    assert "invalid choice: 'person'" in capsys.readouterr().err
    ok = ["evaluate", "--trajectories", str(trajectories), "--goals", str(goals), "--model", "shortest-path",
          "--model", str(ROOT / "models" / "walking.pt"), "--in-model-frame", "--adapt", "--adapt-by", "group",
          "--fractions", "0.1,0.3", "--json", "--resamples", "50"]
    assert main(ok) == 0
    report = json.loads(capsys.readouterr().out)
    block = report["adaptive"]
    assert [r["fraction"] for r in block["results"]] == [0.1, 0.3]
    assert set(block["results"][0]) == {"fraction", "accuracy", "mean_log_prob", "brier", "ece"}
    assert set(block["after"]) == {"3", "10"} and block["after"]["10"] == [] and len(block["after"]["3"]) == 2
    assert set(block["model_belief"]) == {"A", "B"}
    assert all(abs(sum(b.values()) - 1) < 1e-9 for b in block["model_belief"].values())
    assert [d["against"] for d in block["difference"]] == ["shortest-path", str(ROOT / "models" / "walking.pt")]
    assert len(report["models"]) == 2 and report["models"][0]["results"][0]["fraction"] == 0.1


def test_predict_streams_a_belief_over_two_models(monkeypatch, capsys) -> None:
    lines = [{"reset": True, "start": [0.2, 0.04, 0.0], "t": 0.0}, {"t": 0.05, "position": [0.22, 0.08, 0.02]},
             {"t": 0.1, "position": [0.24, 0.12, 0.03]}, {"complete": "red-square"}, {"person": "new"},
             {"t": 0.2, "position": [0.25, 0.15, 0.03]}]
    monkeypatch.setattr("sys.stdin", io.StringIO("\n".join(json.dumps(x) for x in lines) + "\n"))
    scene = ROOT / "search" / "scenes" / "tabletop.toml"
    assert main(["predict", "--model", str(ROOT / "models" / "reaching.pt"), "--model", "shortest-path",
                 "--scene", str(scene)]) == 0
    replies = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(replies) == len(lines) and not any("error" in r for r in replies)
    prior = load_prior(["reaching", "shortest-path"]).weights
    assert replies[1]["models"] == pytest.approx(prior) and replies[4]["person"] == "new"
    assert replies[5]["models"] == pytest.approx(prior)   # a new person starts from the prior again
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((ROOT / "legibml" / "schemas" / "predictor.schema.json").read_text())
    for message in lines + replies:
        jsonschema.validate(message, schema)
    assert main(["predict", "--model", "shortest-path", "--scene", str(scene), "--adapt-by", "group"]) == 2
    assert "--adapt-by: only a replay" in capsys.readouterr().err


def test_evaluate_adapt_reproduces_the_benchmarks_held_out_helmets(capsys) -> None:
    recorded = json.loads((ROOT / "benchmarks" / "results" / "adaptive_prediction.json").read_text())
    figures = recorded["results"]["thor-helmets"]
    assert main(["evaluate", "--dataset", "thor-magni", "--split", "test", "--model", str(ROOT / "models" / "walking.pt"),
                 "--model", "shortest-path", "--adapt", "--adapt-by", "group", "--fractions", "0.1,0.2,0.3,0.4",
                 "--json", "--resamples", "0"]) == 0
    block = json.loads(capsys.readouterr().out)["adaptive"]
    assert [r["accuracy"] for r in block["results"]] == pytest.approx(figures["adaptive"]["accuracy"], abs=1e-9)
    assert [r["mean_log_prob"] for r in block["after"]["3"]] == pytest.approx(
        figures["adaptive_after_3"]["log_p"], abs=1e-9)
    assert block["after_n"]["3"] == figures["adaptive_after_3"]["n"]


def test_the_straight_lines_closed_form_belief_in_3d_equals_the_models(monkeypatch) -> None:
    goals = {"a": [0.3, 0.4, 0.0], "b": [-0.2, 0.5, 0.0], "c": [0.0, 0.6, 0.1]}
    fast = GoalPredictor(_straight(), goals, _scene(), detect_end=False)
    fast.reset([0.0, 0.0, 0.0], 0.0)
    path = [np.array([0.02 * k, 0.03 * k, 0.01 * math.sin(k / 3)]) for k in range(1, 15)]
    expected = [fast.update(0.05 * k, p) for k, p in enumerate(path, 1)]
    slow = GoalPredictor(_straight(), goals, _scene(), detect_end=False)
    monkeypatch.setattr(slow, "_straight", False)  # the model's tensor costs instead of the closed form
    slow.reset([0.0, 0.0, 0.0], 0.0)
    for k, (p, belief) in enumerate(zip(path, expected), 1):
        other = slow.update(0.05 * k, p)
        assert other.probabilities == pytest.approx(belief.probabilities, abs=1e-12)
        assert other.beta == pytest.approx(belief.beta, abs=1e-9)


def test_a_rejected_or_flagged_observation_leaves_the_belief_over_models_unchanged() -> None:
    adaptive, twin = _pair([0.4, 0.6]), _pair([0.4, 0.6])
    before = _reach(adaptive, "left", 0.0, steps=5)[-1]
    _reach(twin, "left", 0.0, steps=5)
    with pytest.raises(ValueError, match="time must increase"):
        adaptive.update(0.1, [0.0, 0.1])
    with pytest.raises(ValueError, match="expected a 2-D position"):
        adaptive.update(1.0, [0.0, 0.1, 0.0])
    flagged = adaptive.update(1.0, [9.0, 9.0])
    assert flagged.flags == ("outside the workspace",) and flagged.probabilities == before.probabilities
    assert flagged.models == {"true": 0.4, "swapped": 0.6}
    assert adaptive.update(1.05, [-0.1, 0.3]) == twin.update(1.05, [-0.1, 0.3])


def test_one_models_beta_per_person_in_the_replay_is_the_offline_one() -> None:
    data = _synthetic()
    fractions = [0.1, 0.2, 0.3, 0.4, 0.6, 0.8]
    costs = [goal_costs(data, _straight(), fractions)]
    run = adaptive_log_posteriors(costs, [8.0], 2, [t.group for t in data], ["line"], [1.0], [0, 2], list(range(6)))
    result = replay(GoalPredictor(_straight(), GOALS, _scene(), detect_end=False), data, [0.1, 0.3], adapt_by="group")
    truth = costs[0].truth.numpy()
    offline = np.take_along_axis(run.log_posterior, truth[:, None, None].repeat(2, 1), -1)[..., 0].mean(0)
    assert [r["mean_log_prob"] for r in result.results] == pytest.approx(offline.tolist(), abs=1e-6)
    fresh = replay(GoalPredictor(_straight(), GOALS, _scene(), detect_end=False), data, [0.1, 0.3])
    assert fresh.model_belief is None and fresh.results != result.results   # learning β per person changes it


def test_top_level_import() -> None:
    from legibml import AdaptivePredictor as Top

    assert Top is AdaptivePredictor
