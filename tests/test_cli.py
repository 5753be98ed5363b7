"""The ``legibml`` command line: score (text, JSON, plot), schema, and errors."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from legibml.cli import main
from legibml.datasets import TrajectoryDataset, read_canonical, shared_datasets_dir, write_canonical
from legibml.human import load_model
from legibml.legibility import TaskObjective
from legibml.scene import Scene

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


def test_the_library_scores_what_the_command_prints(capsys: pytest.CaptureFixture[str]) -> None:
    """:func:`legibml.legibility.score_scene` gives ``score --json``'s report, the draws asked for included."""
    from legibml.legibility import score_scene

    assert main(["score", str(TABLETOP), "--draws", "8", "--draw-seed", "3", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    scored = score_scene(Scene.from_file(TABLETOP), draws=8, draw_seed=3)
    assert json.loads(json.dumps(scored.report)) == printed
    assert scored.objective == printed["objective"] and printed["objective_kind"]["draws"] == 8
    assert scored.setup.beta == printed["settings"]["beta"]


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


def test_schema_output_that_cannot_be_written_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "afile"
    afile.write_text("")
    for target, reason in ((afile / "x.json", "Not a directory"), (tmp_path / "none" / "x.json", "No such file")):
        assert main(["schema", "-o", str(target)]) == 2
        assert capsys.readouterr().err == f"legibml: error: <command line>: -o: cannot write {target} ({reason}" + \
            ("" if reason == "Not a directory" else " or directory") + ")\n"
    assert main(["schema", "-o", str(tmp_path / "scene.schema.json")]) == 0
    assert json.loads((tmp_path / "scene.schema.json").read_text())["title"] == "legibml scene"


MODELS = ROOT / "models"


def _card_figures(name: str) -> tuple[dict, list[str]]:
    card = json.loads((MODELS / f"{name}.json").read_text())
    fractions = ",".join(str(r["fraction"]) for r in card["evaluation"]["learned"])
    return card, ["--split", "test", "--fractions", fractions, "--json"]


@pytest.mark.parametrize("name, dataset", [("walking", "thor-magni"), ("reaching", "kinect")])
def test_evaluate_reproduces_the_model_card(name: str, dataset: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Through main(), on the recordings as they come (Kinect: camera frame), the card's held-out figures.

    To 1e-12 (counts, then, exactly), since the last bits of the compiled
    and vectorised sums can differ between CPUs.
    """
    if dataset == "kinect" and not (shared_datasets_dir() / "kinect-reaching" / "actor_a.csv").exists():
        pytest.skip("the Kinect recordings are not shipped; they are absent here")
    card, options = _card_figures(name)
    model = str(MODELS / f"{name}.pt")
    assert main(["evaluate", "--dataset", dataset, "--model", model, *options]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n"] == card["evaluation"]["trajectories"]
    assert len(report["results"]) == len(card["evaluation"]["learned"])
    for mine, theirs in zip(report["results"], card["evaluation"]["learned"]):
        assert mine == pytest.approx(theirs, rel=1e-12, abs=1e-12)
    beta = str(card["evaluation"]["shortest_path_beta"])
    assert main(["evaluate", "--dataset", dataset, "--model", "shortest-path", "--beta", beta, *options]) == 0
    # The straight line is frame-free: in the camera frame it agrees with the card's (table frame) to rounding.
    for mine, theirs in zip(json.loads(capsys.readouterr().out)["results"], card["evaluation"]["shortest_path"]):
        assert mine == pytest.approx(theirs, rel=1e-12, abs=1e-12)


def test_evaluate_compares_models_with_the_block_validation_intervals(capsys: pytest.CaptureFixture[str]) -> None:
    """Two models, each with its own β (the card's), give the benchmark's paired bootstrap intervals.

    ``benchmarks/block_validation.py``'s ``thor-helmets`` scheme retrains the
    walking config on the shipped split (the shipped model) and fits the
    straight line's β on the training helmets (the card's), at 10-40 %.
    """
    card = json.loads((MODELS / "walking.json").read_text())
    beta = [str(card["evaluation"]["shortest_path_beta"]), str(card["beta"])]
    argv = ["evaluate", "--dataset", "thor-magni", "--split", "test", "--fractions", "0.1,0.2,0.3,0.4",
            "--model", "shortest-path", "--model", str(MODELS / "walking.pt"), "--beta", beta[0], "--beta", beta[1]]
    assert main([*argv, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [m["beta"] for m in report["models"]] == [float(b) for b in beta]
    assert "difference" not in report["models"][0]
    difference = report["models"][1]["difference"]
    bench = json.loads((ROOT / "benchmarks" / "results" / "block_validation.json").read_text())["thor-helmets"]
    want = bench["difference"]
    assert difference["against"] == "shortest-path" and difference["units"] == 32
    for row, acc, log_p in zip(difference["fractions"], want["accuracy"], want["log_p"]):
        assert row["accuracy"] == pytest.approx(acc, abs=1e-9)
        assert row["mean_log_prob"] == pytest.approx(log_p, abs=1e-9)
    assert difference["pooled_ece"] == pytest.approx(want["ece"], abs=1e-9)
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "minus shortest-path: 95% paired bootstrap intervals, 2000 resamples of 32 trajectories" in text
    assert main([*argv, "--resample-by", "group", "--resamples", "100", "--json"]) == 0
    by_person = json.loads(capsys.readouterr().out)["models"][1]["difference"]
    assert by_person["units"] == 2 and by_person["resamples"] == 100       # the two held-out helmets
    assert main([*argv, "--resamples", "0", "--json"]) == 0
    assert "difference" not in json.loads(capsys.readouterr().out)["models"][1]


def test_the_library_compares_models_as_evaluate_prints(capsys: pytest.CaptureFixture[str]) -> None:
    """:func:`legibml.comparison.compare_models` gives ``evaluate --json``'s report, intervals included, and
    refuses βs that match neither one nor every model."""
    from legibml.comparison import compare_models
    from legibml.datasets import load_dataset

    argv = ["evaluate", "--dataset", "thor-magni", "--split", "test", "--fractions", "0.1,0.3", "--model",
            "shortest-path", "--model", str(MODELS / "walking.pt"), "--resamples", "50", "--json"]
    assert main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    dataset = load_dataset("thor-magni", split="test")
    compared = compare_models(dataset, ["shortest-path", str(MODELS / "walking.pt")], [0.1, 0.3], resamples=50,
                              origin="dataset thor-magni, split test")
    assert json.loads(json.dumps(compared.report)) == printed
    assert list(compared.curves) == ["shortest-path", str(MODELS / "walking.pt")]
    with pytest.raises(ValueError, match="expected one value, or one per model"):
        compare_models(dataset, ["shortest-path"], [0.1], betas=[1.0, 2.0])


def test_evaluate_refuses_a_beta_per_model_that_does_not_match_the_models(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["evaluate", "--dataset", "thor-magni", "--split", "test", "--fractions", "0.2", "--model", "shortest-path",
            "--model", "shortest-path", "--beta", "1", "--beta", "2", "--beta", "3"]
    assert main(argv) == 2
    assert "--beta: expected one value, or one per --model (2), got 3" in capsys.readouterr().err


def test_evaluate_refuses_data_in_another_frame(capsys: pytest.CaptureFixture[str]) -> None:
    canonical = ROOT / "datasets" / "thor-magni" / "canonical"
    argv = ["evaluate", "--trajectories", str(canonical / "trajectories.csv"), "--goals",
            str(canonical / "goals.csv"), "--model", str(MODELS / "walking.pt"), "--fractions", "0.2"]
    assert main(argv) == 2
    assert "frame: the data are in the frame 'unspecified (canonical CSV)'" in capsys.readouterr().err
    assert main([*argv, "--in-model-frame", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n"] > 0


def test_evaluate_does_not_depend_on_where_the_lab_floor_frame_lies(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """Another lab's walks, declared in the model's frame: turned, moved and mirrored, the same figures.

    The walking cost sees positions relative to each other only, so the
    learned model's and the straight line's figures (and the domain count)
    are those of the recordings as they are, to rounding.
    """
    canonical = ROOT / "datasets" / "thor-magni" / "canonical"
    data = read_canonical(canonical / "trajectories.csv", canonical / "goals.csv")
    data = TrajectoryDataset(data.name, data.trajectories[:10], data.goals, data.frame, data.source)
    angle = np.deg2rad(127.0)
    turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]) @ np.diag([1.0, -1.0])
    shift = np.array([20.0, -7.0])
    moved = TrajectoryDataset(
        data.name, tuple(dataclasses.replace(tr, positions=tr.positions @ turn.T + shift) for tr in data),
        {g: turn @ p + shift for g, p in data.goals.items()}, data.frame, data.source)
    reports = []
    for name, dataset in (("as-recorded", data), ("moved", moved)):
        write_canonical(dataset, tmp_path / f"{name}.csv", tmp_path / f"{name}-goals.csv")
        assert main(["evaluate", "--trajectories", str(tmp_path / f"{name}.csv"), "--goals",
                     str(tmp_path / f"{name}-goals.csv"), "--in-model-frame", "--fractions", "0.1,0.3",
                     "--model", "shortest-path", "--model", str(MODELS / "walking.pt"), "--resamples", "0",
                     "--json"]) == 0
        reports.append(json.loads(capsys.readouterr().out)["models"])
    for mine, theirs in zip(*reports):
        assert mine["outside_domain"] == theirs["outside_domain"]
        for a, b in zip(mine["results"], theirs["results"]):
            assert a == pytest.approx(b, rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("beta", ["nan", "inf", "-5", "0"])
def test_evaluate_rejects_a_bad_beta(beta: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--dataset", "thor-magni", "--beta", beta])
    assert exc.value.code == 2
    assert "expected a positive finite number" in capsys.readouterr().err


def test_score_warns_outside_the_model_domain(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The walking model was trained on walks of a few metres; a 40 m walk is outside its domain."""
    scene = tmp_path / "far.toml"
    scene.write_text("""
[workspace]
bounds = [[0.0, 0.0], [60.0, 4.0]]
start = [1.0, 2.0]

[[items]]
id = "a"
position = [45.0, 1.0]
size = [0.4, 0.4]

[[items]]
id = "b"
position = [45.0, 3.0]
size = [0.4, 0.4]

[task]
subtasks = ["a", "b"]
""")
    assert main(["score", str(scene), "--model", str(MODELS / "walking.pt"), "--json"]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["out_of_domain"] == 1.0
    assert "100 % of the planned reaches lie outside the model's training domain" in captured.err
    assert report["settings"]["beta_from"] == "model" and report["settings"]["clearance_from"] == "model"
    assert report["settings"]["clearance"] == 0.3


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

[[barriers]]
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
    # The scene's clearance over the model's, the model's fitted β; the value as the library computes it.
    model = load_model(MODELS / "walking.pt")
    assert report["settings"]["clearance"] == 0.2 and report["settings"]["clearance_from"] == "scene"
    assert report["settings"]["beta"] == model.beta and report["settings"]["beta_from"] == "model"
    model.clearance = 0.2
    layout = Scene.from_file(scene)
    with torch.no_grad():
        expected = float(TaskObjective.from_scene(layout, beta=model.beta)(layout.to_batch(), model)[0])
    assert report["objective"] == pytest.approx(expected, rel=1e-9)
    assert report["states"][0]["valid"] == ["a", "b"]


@pytest.mark.parametrize("value", ["0", "-5", "two"])
def test_demo_rejects_bad_iterations(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--iterations", value])
    assert exc.value.code == 2
    assert "expected a whole number" in capsys.readouterr().err


def test_plot_path_without_suffix_gets_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["score", str(TABLETOP), "--plot", str(tmp_path / "picture")]) == 0
    assert f"picture    {tmp_path / 'picture.png'}" in capsys.readouterr().out
    assert (tmp_path / "picture.png").read_bytes()[:4] == b"\x89PNG"


def test_plot_into_a_file_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "afile").write_text("x")
    assert main(["score", str(TABLETOP), "--plot", str(tmp_path / "afile" / "x.png")]) == 2
    assert "afile/x.png: cannot write the picture" in capsys.readouterr().err


def test_thread_policy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import torch

    export = ["export", str(TABLETOP), "--out", str(tmp_path / "scene.json")]  # a quick command that runs tensors
    before = torch.get_num_threads()
    try:
        monkeypatch.delenv("LEGIBML_THREADS", raising=False)
        assert main(export) == 0 and torch.get_num_threads() == 1
        monkeypatch.setenv("LEGIBML_THREADS", "2")
        assert main(export) == 0 and torch.get_num_threads() == 2
        assert main(["--threads", "1", *export]) == 0 and torch.get_num_threads() == 1
        assert main(["--threads", "2", "schema"]) == 0 and torch.get_num_threads() == 1  # schema runs no tensors
        monkeypatch.setenv("LEGIBML_THREADS", "zero")
        with pytest.raises(SystemExit, match="LEGIBML_THREADS: expected a whole number"):
            main(["schema"])
    finally:
        torch.set_num_threads(before)


def test_a_scene_model_path_is_relative_to_the_scene_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """No fallback to the working folder: `models/walking.pt` in a scene means beside the scene file."""
    scene = tmp_path / "scene.toml"
    scene.write_text(TABLETOP.read_text().replace('model = "shortest-path"', 'model = "models/walking.pt"'))
    monkeypatch.chdir(ROOT)  # where a models/walking.pt exists
    assert main(["score", str(scene)]) == 2
    assert f"{tmp_path / 'models' / 'walking.pt'}: no such model file" in capsys.readouterr().err


def _command(*args: str) -> list[str]:
    return [sys.executable, "-m", "legibml", *args]


def test_train_into_a_closed_pipe_still_writes_its_model(tmp_path: Path) -> None:
    from tests.test_learned import small_config

    config = small_config(tmp_path, rounds=1)
    reader = subprocess.Popen(["head", "-c", "1"], stdin=subprocess.PIPE, stdout=subprocess.DEVNULL)
    job = subprocess.run(_command("train", str(config), "--out", str(tmp_path / "out"), "--quiet"),
                         stdout=reader.stdin, stderr=subprocess.PIPE, text=True, timeout=300)
    reader.stdin.close()
    reader.wait()
    assert job.returncode == 0, job.stderr
    assert "Traceback" not in job.stderr
    assert (tmp_path / "out" / "tiny.pt").exists() and (tmp_path / "out" / "tiny.json").exists()


def test_ctrl_c_is_one_line_and_status_130(tmp_path: Path) -> None:
    from tests.test_learned import small_config

    config = small_config(tmp_path, rounds=3)
    # Unbuffered, so that the first line arrives when it is printed, not when the job ends.
    job = subprocess.Popen(_command("train", str(config), "--out", str(tmp_path / "out")), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert job.stdout.readline().startswith("data:")  # started: the data are loaded
    job.send_signal(signal.SIGINT)
    _, err = job.communicate(timeout=120)
    assert job.returncode == 130
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("legibml: interrupted")


def test_score_takes_a_learned_models_iterations(capsys: pytest.CaptureFixture[str]) -> None:
    scene = str(ROOT / "search" / "scenes" / "tabletop.toml")
    with pytest.raises(SystemExit) as exc:
        main(["score", scene, "--model", str(MODELS / "reaching.pt"), "--model-iterations", "0"])
    assert exc.value.code == 2 and "--model-iterations" in capsys.readouterr().err
    assert main(["score", scene, "--model", str(MODELS / "reaching.pt"), "--model-iterations", "3", "--json"]) == 0
    few = json.loads(capsys.readouterr().out)["objective"]
    assert main(["score", scene, "--model", str(MODELS / "reaching.pt"), "--json"]) == 0
    assert few != json.loads(capsys.readouterr().out)["objective"]  # the optimiser stopped earlier


def test_train_never_replaces_a_shipped_model_without_force(capsys: pytest.CaptureFixture[str]) -> None:
    before = (ROOT / "models" / "walking.pt").stat().st_mtime_ns
    assert main(["train", str(ROOT / "training" / "walking.toml"), "--out", str(ROOT / "models"), "--quiet"]) == 2
    assert "is a shipped model: give --force" in capsys.readouterr().err
    assert (ROOT / "models" / "walking.pt").stat().st_mtime_ns == before
