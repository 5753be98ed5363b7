"""The expected objective on the user's path: ``legibml score --draws``, a search's report and best scene, and the
training domain as a constraint."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from legibml.cli import main
from legibml.human import load_model
from legibml.scene import Scene
from legibml.search import LayoutEncoding, LayoutProblem, run_search
from tests.test_search_job import tiny_config

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "search" / "scenes"
REACHING = ROOT / "models" / "reaching.pt"


def test_score_with_draws_reports_the_expected_objective_and_its_accuracy(capsys: pytest.CaptureFixture[str]) -> None:
    scene = SCENES / "tabletop.toml"
    argv = ["score", str(scene), "--model", str(REACHING), "--draws", "8", "--json"]
    assert main([*argv, "--draw-seed", "0"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["objective_kind"] == {"kind": "expected", "draws": 8, "draw_seed": 0}
    assert first["ceiling"] == 648.0 and first["objective"] < first["ceiling"]
    assert first["settings"]["spread_from"] == "model" and first["settings"]["spread"] > 0
    accuracy = first["prediction_accuracy"]
    assert [row["fraction"] for row in accuracy] == [0.05, 0.1, 0.2]  # the shipped scene's
    assert all(0 <= row["accuracy"] <= 1 for row in accuracy)
    assert main([*argv, "--draw-seed", "1"]) == 0
    second = json.loads(capsys.readouterr().out)
    assert second["objective"] != first["objective"]  # an independent draw
    assert main(["score", str(scene), "--model", str(REACHING), "--objective", "exact", "--json"]) == 0
    exact = json.loads(capsys.readouterr().out)
    assert exact["objective_kind"]["kind"] == "exact" and exact["objective"] > first["objective"]


def test_score_refuses_bad_draw_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    for bad in (["--draws", "0"], ["--draw-seed", "-1"], ["--spread", "-0.1"], ["--objective", "mean"]):
        with pytest.raises(SystemExit) as exc:
            main(["score", str(SCENES / "tabletop.toml"), *bad])
        assert exc.value.code == 2
        assert bad[0] in capsys.readouterr().err


def test_a_search_report_and_its_best_scene_reproduce_through_score(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """``legibml score best.toml`` gives the search's best objective without flags: the scene names the model."""
    scene = tmp_path / "tabletop.toml"
    text = (SCENES / "tabletop.toml").read_text().replace("draws = 128", "draws = 8").replace("draw_seed = 0",
                                                                                          "draw_seed = 3")
    scene.write_text(text)
    config = tiny_config(tmp_path, "map-elites", iterations=2)
    config.write_text(config.read_text().replace((SCENES / "tabletop.toml").as_posix(), scene.as_posix())
                      .replace('output = "out"', f'output = "out"\nmodel = "{REACHING.as_posix()}"\n'
                               'model_iterations = 40'))
    result = run_search(config, progress=False, log=lambda _: None)
    report = json.loads((result.output / "report.json").read_text())
    assert report["objective"]["kind"] == "expected" and report["objective"]["draws"] == 8
    assert report["objective"]["draw_seed"] == 3 and report["ceiling"] == 648.0
    assert report["out_of_domain"]["baseline"] == 0.0 and report["out_of_domain"]["elites_max"] == 0.0
    objectives = result.archive.data()["objective"]
    assert report["qd_above_baseline"] == pytest.approx(float(np.maximum(objectives - report["baseline_objective"],
                                                                         0).sum()))
    best = Scene.from_file(result.output / "best.toml")
    assert best.spec.human.model.endswith("reaching.pt") and best.spec.human.iterations == 40
    assert main(["score", str(result.output / "best.toml"), "--json"]) == 0
    scored = json.loads(capsys.readouterr().out)
    assert scored["objective"] == pytest.approx(report["best_objective"], abs=1e-9)


def test_a_layout_outside_the_models_domain_is_infeasible_unless_asked(tmp_path: Path) -> None:
    scene = Scene.from_file(SCENES / "tabletop.toml")
    model = load_model(REACHING, clearance=scene.clearance)
    encoding = LayoutEncoding(scene, barriers=0)
    x = encoding.encode(scene)
    far = x.copy()
    far[encoding.item_slice][:2] = encoding.encode(scene.with_layout(item_positions=np.array(
        [[0.56, 0.30], *scene.item_positions[1:]])))[encoding.item_slice][:2]  # 0.43 m from the hand rest
    solutions = np.stack([x, far])
    inside = LayoutProblem(scene, model, encoding, ["min_item_distance"], domain="inside")
    kept = LayoutProblem(scene, model, encoding, ["min_item_distance"], domain="warn")
    with torch.no_grad():
        share = inside.objective.outside_domain(encoding.decode(torch.as_tensor(solutions)), model)
    assert share[0] == 0 and share[1] > 0
    assert inside.values(solutions)[2].tolist() == [True, False]
    assert kept.values(solutions)[2].tolist() == [True, True]
    with pytest.raises(ValueError, match="domain"):
        LayoutProblem(scene, model, encoding, ["min_item_distance"], domain="outside")


def test_a_layout_with_an_item_beyond_the_seated_arm_is_infeasible_unless_asked(tmp_path: Path,
                                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """On the shipped table widened to the left and away from the person, a cube moved to the far-left corner
    lies beyond the arm chain's reach from the hand rest: the layout is infeasible under ``reach = "inside"``,
    kept under ``"warn"``; ``score`` names the item and the shortfall, and checks nothing for a model without
    an arm."""
    wide = tmp_path / "wide.toml"
    wide.write_text((SCENES / "tabletop.toml").read_text().replace("bounds = [[0.0, 0.0], [0.6, 0.34]]",
                                                                  "bounds = [[-0.3, 0.0], [0.6, 0.6]]"))
    scene = Scene.from_file(wide)
    model = load_model(REACHING, clearance=scene.clearance)
    encoding = LayoutEncoding(scene, barriers=0)
    x = encoding.encode(scene)
    corner = scene.with_layout(item_positions=np.array([[-0.2, 0.5], *scene.item_positions[1:]]))
    solutions = np.stack([x, encoding.encode(corner)])
    inside = LayoutProblem(scene, model, encoding, ["min_item_distance"], domain="ignore", reach="inside")
    kept = LayoutProblem(scene, model, encoding, ["min_item_distance"], domain="ignore", reach="warn")
    with torch.no_grad():
        share = inside.objective.out_of_reach(encoding.decode(torch.as_tensor(solutions)), model)
    assert share.tolist() == [0.0, pytest.approx(1 / 6)]
    assert inside.values(solutions)[2].tolist() == [True, False]
    assert kept.values(solutions)[2].tolist() == [True, True]
    with pytest.raises(ValueError, match="reach"):
        LayoutProblem(scene, model, encoding, ["min_item_distance"], reach="outside")
    path = tmp_path / "corner.toml"
    corner.save(path)
    assert main(["score", str(path), "--model", str(REACHING), "--objective", "exact", "--json"]) == 0
    captured = capsys.readouterr()
    short = json.loads(captured.out)["out_of_reach"]
    assert list(short) == [scene.item_ids[0]] and short[scene.item_ids[0]] == pytest.approx(0.266, abs=0.002)
    assert f"a seated person's arm does not reach {scene.item_ids[0]} (26.6 cm short" in captured.err
    assert main(["score", str(path), "--model", "shortest-path", "--objective", "exact", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["out_of_reach"] == {}  # no arm to check
