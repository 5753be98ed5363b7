"""The online goal predictor: bad input, onset and end of reaches, the task's state, the stream, the replay."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from legibml.cli import main
from legibml.compiled import MESSAGE
from legibml.datasets import TrajectoryDataset, load_dataset
from legibml.evaluation import evaluate_goal_prediction
from legibml.observation import data_scene
from legibml.human import ShortestPathModel
from legibml.predictor import GoalPredictor, replay
from tests.network import free_port, zenoh_round_trip

ROOT = Path(__file__).resolve().parents[1]
TABLETOP = ROOT / "search" / "scenes" / "tabletop.toml"


def _predictor(**options) -> GoalPredictor:
    model = ShortestPathModel(0.02)
    model.rest_speed = 0.05
    options.setdefault("beta", 60.0)  # per metre: cubes 8 cm apart
    return GoalPredictor.load(model, TABLETOP, **options)


def _reach(predictor: GoalPredictor, goal: str, steps: int = 10, t0: float = 0.0) -> list:
    start = np.array([0.2, 0.04])
    end = np.asarray(predictor.goal_points[predictor.goal_ids.index(goal)][:2])
    return [predictor.update(t0 + 0.05 * (k + 1), start + (end - start) * (k + 1) / steps) for k in range(steps)]


def test_a_reach_toward_a_goal_commits_to_it() -> None:
    predictor = _predictor()
    predictor.reset([0.2, 0.04], 0.0)
    beliefs = _reach(predictor, "yellow-square")
    assert beliefs[-1].most_likely == "yellow-square" and beliefs[-1].committed == "yellow-square"
    assert set(beliefs[0].probabilities) == set(predictor.goals) == {"red-square", "blue-circle", "yellow-square"}
    assert all(abs(sum(b.probabilities.values()) - 1) < 1e-12 for b in beliefs)


@pytest.mark.parametrize("position, t, message", [
    ([float("nan"), 0.1], 0.5, "position must be finite"),
    ([0.2, 0.1, 0.0], 0.5, "expected a 2-D position"),
    ([0.2, 0.1], 0.05, "time must increase"),
    ([0.2, 0.1], float("inf"), "time must be finite"),
])
def test_a_rejected_observation_leaves_the_state_unchanged(position, t, message) -> None:
    a, b = _predictor(), _predictor()
    for p in (a, b):
        p.reset([0.2, 0.04], 0.0)
        _reach(p, "red-square", steps=4)
    with pytest.raises(ValueError, match=message):
        a.update(t, position)
    far = a.update(0.3, [9.0, 9.0])  # far outside the workspace: flagged, not used
    assert far.flags == ("outside the workspace",)
    assert a.update(0.35, [0.1, 0.2]) == b.update(0.35, [0.1, 0.2])


def test_onset_and_end_are_detected_from_speed() -> None:
    predictor = _predictor(hold=0.1)
    predictor.reset()  # wait for an onset
    t = 0.0
    for _ in range(5):  # at rest
        t += 0.05
        assert not predictor.update(t, [0.2, 0.04]).reaching
    moving = _reach(predictor, "blue-circle", steps=8, t0=t)
    assert moving[-1].reaching and moving[-1].most_likely == "blue-circle"
    t += 0.4
    end = predictor.goal_points[predictor.goal_ids.index("blue-circle")][:2].numpy()
    rest = [predictor.update(t + 0.05 * (k + 1), end) for k in range(5)]
    assert not rest[-1].reaching  # the hand came to rest: the reach ended by itself
    assert rest[-1].committed is None


def test_complete_follows_the_precedence() -> None:
    predictor = _predictor()
    first = set(predictor.goals)
    with pytest.raises(ValueError, match="not valid now"):
        predictor.complete("red-circle")  # column 2 before column 1 is done
    with pytest.raises(ValueError, match="unknown goal 'green'"):
        predictor.complete("green")
    assert set(predictor.goals) == first
    for goal in ("red-square", "blue-circle", "yellow-square"):
        predictor.complete(goal)
    assert set(predictor.goals) == {"blue-square", "yellow-circle", "red-circle"}


def test_a_person_unlike_the_model_makes_the_belief_less_sure() -> None:
    """Moving away from every goal: the confidence-aware belief is flatter than the model's fixed β."""
    predictor = _predictor()
    fixed = _predictor()
    fixed.betas = fixed.betas[-1:]
    for p in (predictor, fixed):
        p.reset([0.2, 0.2], 0.0)
        for k in range(6):
            last = p.update(0.05 * (k + 1), [0.2 + 0.01 * k, 0.2 - 0.03 * k])
    assert last.confidence < 1.0
    assert predictor.update(0.4, [0.27, 0.02]).confidence <= fixed.update(0.4, [0.27, 0.02]).confidence
    assert predictor.update(0.45, [0.28, 0.01]).beta < fixed.betas[-1]


def test_stream_round_trip(monkeypatch, capsys) -> None:
    lines = [{"reset": True, "start": [0.2, 0.04], "t": 0.0}, {"t": 0.05, "position": [0.22, 0.08]},
             {"t": 0.1, "position": [0.24, 0.12]}, {"t": 0.1, "position": [0.25, 0.13]}, {"complete": "nope"},
             {"complete": "red-square"}, "not json", {"t": 0.2, "position": [0.25, 0.15]}]
    text = "\n".join(json.dumps(x) if not isinstance(x, str) else x for x in lines) + "\n"
    monkeypatch.setattr("sys.stdin", io.StringIO(text))
    assert main(["predict", "--model", "shortest-path", "--scene", str(TABLETOP)]) == 0
    replies = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(replies) == len(lines) and all(r["version"] == 1 for r in replies)
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((ROOT / "legibml" / "schemas" / "predictor.schema.json").read_text())
    for message in [x for x in lines if isinstance(x, dict)] + replies:
        jsonschema.validate(message, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"version": 1, "t": 0.1, "probabilities": {"a": 2.0}, "most_likely": "a",
                             "confidence": 2.0, "committed": None}, schema)
    assert replies[0]["goals"] == ["red-square", "blue-circle", "yellow-square"]
    assert {"t", "probabilities", "most_likely", "confidence", "committed"} <= set(replies[2])
    assert replies[3]["error"].startswith("line 4: time must increase")
    assert replies[4]["error"].startswith("line 5: unknown goal 'nope'")
    assert replies[5] == {"completed": "red-square", "goals": ["blue-circle", "yellow-square"], "version": 1}
    assert "error" in replies[6]
    assert set(replies[7]["probabilities"]) == {"blue-circle", "yellow-square"}


def test_replay_equals_evaluate_on_thor_magni(capsys) -> None:
    data = load_dataset("thor-magni", split="test")
    model = ShortestPathModel()
    model.beta = 5.42
    fractions = [0.1, 0.2, 0.3, 0.4]
    result = replay(GoalPredictor.for_dataset(model, data, detect_end=False), data, fractions)
    exact = evaluate_goal_prediction(data, model, fractions)
    for mine, theirs in zip(result.results, exact):
        assert abs(mine["accuracy"] - theirs.accuracy) <= 0.02
    assert result.commit["correct"] + result.commit["wrong"] + result.commit["none"] == len(data)
    assert main(["predict", "--model", "shortest-path", "--dataset", "thor-magni", "--split", "test",
                 "--fractions", "0.1,0.2,0.3,0.4", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n"] == len(data) and set(report["commit"]) >= {"threshold", "correct", "wrong", "none"}


def test_bad_predictor_arguments() -> None:
    with pytest.raises(ValueError, match="release_threshold"):
        _predictor(commit_threshold=0.5, release_threshold=0.9)
    data = load_dataset("thor-magni", split="test")
    small = TrajectoryDataset(data.name, data.trajectories[:1], data.goals, data.frame, data.source)
    with pytest.raises(ValueError, match="goals are 3-D, the model is 2-D"):
        from legibml.human import FEATURES, LearnedModel
        import torch

        GoalPredictor(LearnedModel(torch.ones(len(FEATURES)), torch.ones(len(FEATURES)), dim=2),
                      {"a": [0.0, 0.0, 0.0]}, data_scene(small))


def test_top_level_import() -> None:
    from legibml import GoalPredictor as Top

    assert Top is GoalPredictor


def test_zenoh_round_trip_on_loopback() -> None:
    """A served predictor answers observations published on legibml/NAME/observation, on 127.0.0.1 only."""
    pytest.importorskip("zenoh")
    messages = [{"reset": True, "start": [0.2, 0.04], "t": 0.0}, {"t": 0.05, "position": [0.22, 0.09]},
                {"t": 0.04, "position": [0.22, 0.09]}]
    replies, stopped = zenoh_round_trip(_predictor(), "test", [json.dumps(m) for m in messages])
    assert stopped
    assert [r["version"] for r in replies] == [1, 1, 1]
    assert replies[0]["reset"] is True and set(replies[1]["probabilities"]) == set(replies[0]["goals"])
    assert replies[2]["error"].startswith("line 3: time must increase")


def test_predict_serve_ends_with_one_line_on_a_bad_endpoint_and_130_on_ctrl_c(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys

    pytest.importorskip("zenoh")
    base = [sys.executable, "-m", "legibml", "predict", "--model", "shortest-path", "--scene", str(TABLETOP), "--serve"]
    bad = subprocess.run([*base, "--listen", "nonsense"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].startswith(
        "legibml: error: <command line>: --listen: not a Zenoh endpoint: nonsense"), bad.stderr
    assert "Traceback" not in bad.stderr
    port = free_port()
    job = subprocess.Popen([*base, "--listen", f"tcp/127.0.0.1:{port}"], stderr=subprocess.PIPE, text=True)
    assert job.stderr is not None
    line = job.stderr.readline()
    if line.strip() == MESSAGE:  # a cold cache compiles first
        line = job.stderr.readline()
    assert line.startswith("serving legibml/")
    job.send_signal(signal.SIGINT)
    _, err = job.communicate(timeout=60)
    assert job.returncode == 130 and err.strip() == "legibml: interrupted"


def test_a_schedule_gives_the_predictor_each_states_barriers() -> None:
    from legibml.scene import Scene

    data = Scene.from_file(TABLETOP).to_dict()
    data["schedule"] = [{"done": ["red-square"], "barriers": [{"center": [0.3, 0.17], "size": [0.1, 0.02]}]}]
    scheduled = Scene.from_dict(data)
    predictor = GoalPredictor.load("shortest-path", scheduled)
    plain = GoalPredictor.load("shortest-path", TABLETOP)
    assert predictor.scene.barrier_centers.shape[1] == 0  # the start shows the top-level barriers (none)
    predictor.complete("red-square")
    plain.complete("red-square")
    assert predictor.scene.barrier_centers.shape[1] == 1
    assert predictor.scene.barrier_centers[0, 0].tolist() == [0.3, 0.17]
    beliefs = []
    for p in (predictor, plain):
        p.reset([0.2, 0.04], 0.0)
        p.update(0.1, [0.23, 0.08])
        beliefs.append(p.update(0.2, [0.27, 0.12]).probabilities)
    assert beliefs[0] != beliefs[1]  # the barrier changes the paths the posterior compares


BARRIERS = ROOT / "search" / "scenes" / "tabletop-barriers.toml"


def _learned():
    from legibml.human import LearnedModel

    return LearnedModel.load(ROOT / "models" / "reaching.pt")


@pytest.mark.parametrize("continuation", [False, True])
def test_cost_tracker_cold_solve_and_path_cost_are_the_models(continuation: bool) -> None:
    import torch

    from legibml.human.tracker import CostTracker
    from legibml.scene import Scene

    model = _learned()
    model.heading_continuation = continuation
    batch = Scene.from_file(BARRIERS).to_batch()
    goals = np.concatenate([batch.items[0].numpy(), np.zeros((6, 1))], 1)
    tracker = CostTracker(model, batch, goals)
    source, heading = np.array([0.21, 0.07, 0.03]), np.array([0.0, 0.8, 0.6])
    with torch.no_grad():
        exact = model.cost_to_go(batch, torch.as_tensor(source)[None, None], torch.as_tensor(goals)[None],
                                 heading=torch.as_tensor(heading)[None, None])[0, 0].numpy()
    fast = tracker.cost_to_go(source, heading)
    finite = np.isfinite(exact)
    assert np.array_equal(finite, np.isfinite(fast)) and finite.sum() >= 4
    assert np.allclose(fast[finite], exact[finite], rtol=1e-6, atol=0)
    rng = np.random.default_rng(0)
    observed = source + np.cumsum(rng.normal(0.0, 0.01, (23, 3)), 0)
    with torch.no_grad():
        expected = float(model.trajectory_cost(batch, torch.as_tensor(observed)[None, None])[0, 0])
    assert tracker.path_cost(observed) == pytest.approx(expected, rel=1e-12)


def test_warm_solves_track_the_exact_costs_of_a_moving_point() -> None:
    import torch

    from legibml.human.tracker import CostTracker
    from legibml.scene import Scene

    model = _learned()
    batch = Scene.from_file(TABLETOP).to_batch()
    goals = np.concatenate([batch.items[0].numpy(), np.zeros((6, 1))], 1)
    tracker = CostTracker(model, batch, goals, warm_iterations=model.iterations)
    heading = np.array([0.0, 1.0, 0.0])
    for k in range(6):  # the hand moves 1 cm a step towards the far edge
        source = np.array([0.2, 0.05 + 0.01 * k, 0.01])
        fast = tracker.cost_to_go(source, heading)
        with torch.no_grad():
            exact = model.cost_to_go(batch, torch.as_tensor(source)[None, None], torch.as_tensor(goals)[None],
                                     heading=torch.as_tensor(heading)[None, None])[0, 0].numpy()
        # Warm or cold, each solve stops at an optimum by the same tolerances.
        assert np.allclose(fast, exact, rtol=2e-3, atol=0), (k, fast, exact)


def test_a_warm_solve_runs_at_most_its_iterations_after_follow_too() -> None:
    """An onset's solves from Q (after follow) are capped like every update's: the stream's latency is bounded."""
    from legibml.human.tracker import CostTracker
    from legibml.scene import Scene

    model = _learned()
    batch = Scene.from_file(TABLETOP).to_batch()
    goals = np.concatenate([batch.items[0].numpy(), np.zeros((6, 1))], 1)
    start = CostTracker(model, batch, goals)
    start.cost_to_go(np.array([0.2, 0.04, 0.0]), None)  # cold: the model's own iterations, converged
    assert start.converged
    from_q = CostTracker(model, batch, goals, warm_iterations=1)
    from_q.follow(start)
    from_q.cost_to_go(np.array([0.2, 0.05, 0.005]), np.array([0.0, 1.0, 0.0]))  # a heading: another problem
    assert not from_q.converged  # one iteration, not the model's 40
    for _ in range(60):  # the next updates at the same point go on from there, and converge
        from_q.cost_to_go(np.array([0.2, 0.05, 0.005]), np.array([0.0, 1.0, 0.0]))
    assert from_q.converged


@pytest.mark.parametrize("scene", [TABLETOP, BARRIERS])  # warm solves in free space; cold among barriers
def test_amortised_belief_agrees_with_the_exact_one(scene: Path) -> None:
    model = _learned()
    amortised, exact = (GoalPredictor.load(model, scene, amortised=flag) for flag in (True, False))
    rng = np.random.default_rng(3)
    for predictor in (amortised, exact):
        predictor.reset([0.2, 0.04, 0.0], 0.0)
    goal = np.append(np.asarray(amortised.goal_points[1][:2]), 0.0)
    start = np.array([0.2, 0.04, 0.0])
    noise = rng.normal(0.0, 0.002, (14, 3))
    for k in range(14):
        s = (k + 1) / 15
        point = start + s * (goal - start) + np.array([0.0, 0.0, 0.1 * s * (1 - s)]) + noise[k]
        a, e = (p.update(0.05 * (k + 1), point) for p in (amortised, exact))
        assert a.probabilities.keys() == e.probabilities.keys()
        assert max(abs(a.probabilities[g] - e.probabilities[g]) for g in a.probabilities) <= 0.01, k
        assert a.most_likely == e.most_likely and a.committed == e.committed
