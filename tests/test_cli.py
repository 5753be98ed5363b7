"""The ``legibml`` command line: score (text, JSON, plot), schema, and errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from legibml.cli import main

ROOT = Path(__file__).resolve().parents[1]
TABLETOP = ROOT / "search" / "scenes" / "tabletop-barriers.toml"


def test_score_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["score", str(TABLETOP), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["orderings"] == 36
    assert report["reachable"] is True
    # The breakdown adds up to the objective: Σ weight × state score.
    total = sum(st["weight"] * st["score"] for st in report["states"])
    assert report["objective"] == pytest.approx(total, rel=1e-12)
    first = report["states"][0]
    assert first["start"] == "workspace" and first["done"] == [[]]
    assert first["valid"] == ["red-square", "blue-circle", "yellow-square"]
    row = first["goals"][0]["fractions"][0]
    assert sum(row["posterior"].values()) == pytest.approx(1.0)


def test_score_text_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "scene.png"
    assert main(["score", str(TABLETOP), "--plot", str(png), "--clearance", "0.01"]) == 0
    out = capsys.readouterr().out
    assert "objective" in out and "valid goals: red-square, blue-circle, yellow-square" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_score_bad_scene_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(TABLETOP.read_text().replace('subtasks = ["red-square"', 'subtasks = ["green-square"'))
    assert main(["score", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: task.subtasks[0]: unknown item 'green-square'" in err


def test_unknown_model_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["score", str(TABLETOP), "--model", "teleport"]) == 2
    assert "unknown human model 'teleport'" in capsys.readouterr().err


def test_schema(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert {"workspace", "items", "task"} <= set(schema["required"])


MODELS = ROOT / "models"


def test_evaluate_with_shipped_walking_model(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["evaluate", "--dataset", "thor-magni", "--split", "test", "--model", str(MODELS / "walking.pt"),
            "--model", "shortest-path", "--fractions", "0.2", "--json"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    names = [m["model"] for m in report["models"]]
    assert names == [str(MODELS / "walking.pt"), "shortest-path"]
    assert 0.0 <= report["results"][0]["accuracy"] <= 1.0


def test_score_with_a_trained_model_named_in_the_scene(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scene = tmp_path / "small.toml"
    scene.write_text(f"""
[workspace]
bounds = [[0.0, 0.0], [6.0, 4.0]]
start = [3.0, 0.5]

[[items]]
id = "a"
position = [1.0, 3.0]
size = [0.4, 0.4]

[[items]]
id = "b"
position = [5.0, 3.0]
size = [0.4, 0.4]

[[virtual_obstacles]]
center = [3.0, 2.0]
size = [1.0, 0.1]

[task]
subtasks = ["a", "b"]

[human]
model = "{(MODELS / 'walking.pt').as_posix()}"
clearance = 0.2
""")
    assert main(["score", str(scene), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert "LearnedModel('walking'" in report["model"] and report["reachable"]
    # 2 orderings x (2 + 1 valid goals over the two steps) x 3 fractions x EnvLegibility in [-1, 1]
    assert -18.0 <= report["objective"] <= 18.0
    assert report["states"][0]["valid"] == ["a", "b"]
