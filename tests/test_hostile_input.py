"""The predictor's stream under hostile input: every line gets one reply and the stream goes on; no bad sample
moves the belief (the red-team list of issue 36)."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from legibml.cli import main
from legibml.errors import ConfigError
from legibml.geometry import points_at_arc_length
from legibml.human import LearnedModel, ShortestPathModel
from legibml.predictor import GoalPredictor, _Reach
from legibml.stream import ECHO_LIMIT, check_name, handle, run_lines
from legibml.viewer.feed import LiveFeed, read_lines
from tests.network import zenoh_round_trip

ROOT = Path(__file__).resolve().parents[1]
TABLETOP = ROOT / "search" / "scenes" / "tabletop.toml"

#: The payloads that ended the stream: a huge integer time, a huge integer coordinate, a huge integer reset
#: time, and nesting too deep for the JSON parser.
HOSTILE = [
    '{"t": 1' + "0" * 400 + ', "position": [0.2, 0.04]}',
    '{"t": 0.5, "position": [1' + "0" * 400 + ', 0.04]}',
    '{"reset": true, "start": [0.2, 0.04], "t": 1' + "0" * 400 + "}",
    "[" * 100000 + "]" * 100000,
]


def _predictor(**options) -> GoalPredictor:
    model = ShortestPathModel(0.02)
    model.rest_speed = 0.05
    options.setdefault("beta", 60.0)
    return GoalPredictor.load(model, TABLETOP, **options)


def _answers(lines: list[str | bytes], predictor: GoalPredictor | None = None) -> list[dict]:
    sink = io.StringIO()
    run_lines(predictor or _predictor(), [line if isinstance(line, bytes) else line + "\n" for line in lines], sink)
    return [json.loads(line) for line in sink.getvalue().splitlines()]


def test_every_hostile_line_gets_an_error_reply_and_the_stream_goes_on() -> None:
    lines = [json.dumps({"reset": True, "start": [0.2, 0.04], "t": 0.0})]
    for payload in HOSTILE:
        lines += [payload, json.dumps({"t": 0.05 * len(lines), "position": [0.21, 0.05 + 0.001 * len(lines)]})]
    replies = _answers(lines)
    assert len(replies) == len(lines) and all(r["version"] == 1 for r in replies)
    errors = [replies[k]["error"] for k in range(1, len(lines), 2)]
    assert errors[0].startswith("line 2: t: expected a finite number, got an integer too large for a float")
    assert errors[1].startswith("line 4: position[0]: expected a finite number")
    assert errors[2].startswith("line 6: t: expected a finite number")
    assert errors[3] == "line 8: JSON nested too deep to read"
    assert all("probabilities" in replies[k] for k in range(2, len(lines), 2))  # the observations after each


@pytest.mark.parametrize("request_, message", [
    ({"t": True, "position": [0.2, 0.05]}, "t: expected a number, got true"),
    ({"t": 0.5, "position": [True, False]}, "position[0]: expected a number, got true"),
    ({"t": 0.5, "position": ["0.2", 0.05]}, 'position[0]: expected a number, got "0.2"'),
    ({"t": 0.5, "position": {"x": 0.2}}, "position: expected an array of numbers"),
    ({"reset": True, "t": float("nan")}, "t: expected a finite number, got nan"),
    ({"reset": True, "start": [0.2, float("inf")]}, "start[1]: expected a finite number, got inf"),
    ({"reset": 1}, "reset: expected true, got 1"),
    ({"complete": ["red-square"]}, "complete: expected a goal id (a string)"),
    ({"t": float("nan"), "position": [0.2, 0.05]}, "t: expected a finite number, got nan"),
])
def test_booleans_strings_and_non_finite_numbers_are_refused(request_, message) -> None:
    predictor = _predictor()
    predictor.reset([0.2, 0.04], 0.0)
    predictor.update(0.05, [0.21, 0.06])
    reply = handle(predictor, json.dumps(request_), 3)
    assert set(reply) == {"error", "version"} and reply["error"].startswith(f"line 3: {message}")
    # Nothing changed: the next observation gets the belief of a predictor that never saw the request.
    assert predictor.update(0.1, [0.22, 0.08]) == _twin_after([(0.05, [0.21, 0.06]), (0.1, [0.22, 0.08])])[-1]


def _twin_after(samples: list[tuple[float, list[float]]]) -> list:
    twin = _predictor()
    twin.reset([0.2, 0.04], 0.0)
    return [twin.update(t, p) for t, p in samples]


def test_echoed_values_and_errors_are_cut() -> None:
    predictor = _predictor()
    huge = "x" * 10_000_000
    for request_ in ({"complete": huge}, {"t": huge, "position": [0.2, 0.05]}, {"reset": huge}):
        reply = handle(predictor, json.dumps(request_), 1)
        assert len(json.dumps(reply)) < 2 * ECHO_LIMIT and reply["error"].endswith("...")


def test_a_failure_of_the_predictor_is_answered_naming_its_class(monkeypatch) -> None:
    predictor = _predictor()

    def broken(t: float, position: list[float]) -> None:
        raise KeyError("a bug")

    monkeypatch.setattr(predictor, "update", broken)
    replies = _answers(['{"t": 0.1, "position": [0.2, 0.05]}', '{"reset": true}'], predictor)
    assert replies[0]["error"] == "line 1: the predictor failed (KeyError: 'a bug')"
    assert replies[1] == {"reset": True, "goals": list(predictor.goals), "version": 1}


def test_a_line_that_is_not_utf8_gets_an_error_reply_after_the_line_before() -> None:
    replies = _answers([b'{"reset": true, "start": [0.2, 0.04], "t": 0}\n', b'{"t": 0.1, "position": [0.2, \xff]}\n',
                        b'{"t": 0.2, "position": [0.21, 0.06]}\n'])
    assert replies[0]["reset"] is True
    assert replies[1]["error"] == "line 2: not UTF-8 (invalid start byte at byte 29)"
    assert "probabilities" in replies[2]


def test_predict_on_stdin_answers_every_line_under_strict_decoding() -> None:
    """The reproducer: invalid UTF-8 under PYTHONIOENCODING=utf-8:strict ended the stream before answering."""
    text = (b'{"reset": true, "start": [0.2, 0.04], "t": 0}\n\xff\xfe\n' + HOSTILE[0].encode() + b"\n"
            + HOSTILE[3].encode() + b'\n{"t": 0.1, "position": [0.21, 0.06]}\n')
    env = {**os.environ, "PYTHONIOENCODING": "utf-8:strict", "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-m", "legibml", "predict", "--model", "shortest-path", "--scene",
                           str(TABLETOP)], input=text, capture_output=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    replies = [json.loads(line) for line in done.stdout.decode().splitlines()]
    assert [next(iter(set(r) & {"reset", "error", "probabilities"})) for r in replies] == \
        ["reset", "error", "error", "error", "probabilities"]
    assert replies[1]["error"].startswith("line 2: not UTF-8")


def test_zenoh_answers_every_hostile_payload_on_the_belief_key() -> None:
    pytest.importorskip("zenoh")
    payloads = [json.dumps({"reset": True, "start": [0.2, 0.04], "t": 0.0}).encode(), HOSTILE[0].encode(),
                HOSTILE[3].encode(), b"\xff\xfe{", json.dumps({"t": 0.1, "position": [0.21, 0.06]}).encode()]
    replies, stopped = zenoh_round_trip(_predictor(), "hostile", payloads)
    assert stopped and len(replies) == len(payloads)
    assert replies[0]["reset"] is True and "probabilities" in replies[4]
    assert replies[1]["error"].startswith("line 2: t: expected a finite number")
    assert replies[2]["error"] == "line 3: JSON nested too deep to read"
    assert replies[3]["error"].startswith("line 4: not UTF-8")


@pytest.mark.parametrize("name", ["", "a b$?", "**", "a/b", "x*", "#", "é"])
def test_a_predictor_name_must_be_one_key_chunk(name: str, capsys) -> None:
    with pytest.raises(ConfigError, match="--name: expected a name of letters, digits"):
        check_name(name)
    assert main(["predict", "--model", "shortest-path", "--scene", str(TABLETOP), "--serve", "--name", name]) == 2
    assert capsys.readouterr().err.startswith("legibml: error: <command line>: --name: expected a name")


def test_names_of_one_chunk_are_kept() -> None:
    assert [check_name(n) for n in ("predictor", "arm_2", "cell-3.left")] == ["predictor", "arm_2", "cell-3.left"]


def test_the_live_feed_keeps_going_after_replies_of_the_wrong_shape() -> None:
    """``view --predict-from stdin`` fed ``{"goals": 5}`` froze on a stale belief; now it reports and goes on."""
    feed = LiveFeed()
    belief = {"t": 0.1, "probabilities": {"a": 1.0}, "most_likely": "a", "confidence": 1.0, "committed": None}
    lines: list[str | bytes] = [json.dumps(belief), '{"goals": 5}', '{"goals": ["a"], "completed": 3}',
                                '{"probabilities": [1], "t": 0.2}', '{"probabilities": {"a": "1"}, "t": 0.2}',
                                "[" * 100000, b"\xff\n", json.dumps({**belief, "t": 0.3})]
    reader = threading.Thread(target=read_lines, args=(feed, lines))
    reader.start()
    reader.join(10)
    snapshot = feed.snapshot()
    assert snapshot["ended"] and snapshot["seq"] == len(lines) + 1
    assert snapshot["belief"]["t"] == 0.3 and snapshot["goals"] is None and snapshot["done"] == []
    feed = LiveFeed()
    for line, error in [('{"goals": 5}', "not an acknowledgement of the schema"),
                        ('{"probabilities": [1], "t": 0.2}', "not a belief of the schema"),
                        ("[" * 100000, "not a JSON line"), (b"\xff", "not a UTF-8 line"),
                        (json.dumps({"error": "e" * 10_000}), "e" * ECHO_LIMIT)]:
        feed.push(line)
        assert feed.snapshot()["error"].startswith(error)


# ------------------------------------------------------------------ heights and starts (a 3-D model)
@pytest.fixture(scope="module")
def reaching() -> GoalPredictor:
    """A reaching predictor that plans every update from scratch: the same samples give the same beliefs."""
    return GoalPredictor.load(LearnedModel.load(ROOT / "models" / "reaching.pt"), TABLETOP, amortised=False)


def _path(predictor: GoalPredictor, steps: int = 8) -> list[tuple[float, np.ndarray]]:
    start = np.array([0.2, 0.04, 0.0])
    goal = np.append(np.asarray(predictor.goal_points[1][:2]), 0.0)
    return [(0.05 * (k + 1), start + (k + 1) / 12 * (goal - start) + np.array([0.0, 0.0, 0.05]))
            for k in range(steps)]


@pytest.mark.parametrize("height", [1e308, 1e6, -50.0, 3.0])
def test_a_sample_far_above_or_below_the_table_is_flagged_and_not_used(reaching: GoalPredictor,
                                                                        height: float) -> None:
    path = _path(reaching)
    reaching.reset([0.2, 0.04, 0.0], 0.0)
    clean = [reaching.update(t, p) for t, p in path]
    reaching.reset([0.2, 0.04, 0.0], 0.0)
    beliefs = []
    for k, (t, p) in enumerate(path):
        if k == 4:
            flagged = reaching.update(t - 0.01, [p[0], p[1], height])
            assert flagged.flags == ("outside the workspace",) and flagged.probabilities == beliefs[-1].probabilities
        beliefs.append(reaching.update(t, p))
    assert beliefs == clean


def test_heights_come_from_the_models_domain(reaching: GoalPredictor) -> None:
    low, high = reaching.model.domain.positions[2]
    assert reaching._heights == (low - reaching.max_distance, high + reaching.max_distance)
    assert _predictor()._heights[0] == -0.5  # a 2-D model's (unused): the table up to the workspace's side


def test_a_reset_start_outside_the_workspace_is_refused_and_changes_nothing(reaching: GoalPredictor) -> None:
    path = _path(reaching)
    reaching.reset([0.2, 0.04, 0.0], 0.0)
    clean = [reaching.update(t, p) for t, p in path]
    reaching.reset([0.2, 0.04, 0.0], 0.0)
    beliefs = [reaching.update(t, p) for t, p in path[:3]]
    for start in ([1e6, 1e6, 0.0], [0.2, 0.04, 1e6], [0.2, -5.0, 0.0]):
        with pytest.raises(ValueError, match=r"start .* lies outside the workspace \(more than max_distance"):
            reaching.reset(start, 0.1)
    reply = handle(reaching, json.dumps({"reset": True, "start": [1e6, 1e6, 0]}), 9)
    assert reply["error"].startswith("line 9: start [1000000.0, 1000000.0, 0.0] lies outside the workspace")
    beliefs += [reaching.update(t, p) for t, p in path[3:]]
    assert beliefs == clean


# ------------------------------------------------------------------ an endless reach
def test_the_reach_resamples_as_points_at_arc_length_does() -> None:
    rng = np.random.default_rng(7)
    fractions = torch.linspace(0.0, 1.0, 17, dtype=torch.float64)
    for count in (1, 2, 3, 40):
        points = rng.normal(0.0, 0.01, (count, 3)).cumsum(0)
        if count > 3:  # the hand rests: repeated samples, in the middle and at the end
            points[10:14] = points[10]
            points[-5:] = points[-5]
        reach = _Reach(0.0, points[0])
        for k in range(1, count):
            reach.append(0.01 * k, points[k])
        expected = points_at_arc_length(torch.as_tensor(points), fractions)[0].numpy()
        assert np.array_equal(reach.resampled(fractions.numpy()), expected)
    assert reach.length == pytest.approx(float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()), rel=1e-14)


@pytest.mark.parametrize("amortised", [True, False])
def test_the_prefix_cost_is_the_models_trajectory_cost(reaching: GoalPredictor, amortised: bool) -> None:
    model = reaching.model
    predictor = GoalPredictor.load(model, TABLETOP) if amortised else reaching
    rng = np.random.default_rng(1)
    points = np.array([0.2, 0.04, 0.0]) + np.abs(rng.normal(0.0, 0.004, (30, 3))).cumsum(0)
    reach = _Reach(0.0, points[0])
    for k in range(1, len(points)):
        reach.append(0.02 * k, points[k])
    with torch.no_grad():
        expected = float(model.trajectory_cost(predictor.scene, torch.as_tensor(points)[None, None])[0, 0])
    assert predictor._prefix_cost(reach) == pytest.approx(expected, rel=1e-12)
    trackers = predictor._trackers_now()
    if trackers is not None:
        assert trackers[1].resampled_cost(reach.resampled(trackers[1].fractions)) == pytest.approx(expected, rel=1e-12)
    assert _predictor()._prefix_cost(reach) == pytest.approx(float(np.linalg.norm(np.diff(points, axis=0),
                                                                                   axis=1).sum()), rel=1e-12)
