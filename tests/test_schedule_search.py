"""Searching barriers per task state: the job end to end, its budget, its checkpoints, its config errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import shapely
from shapely.geometry import Polygon

from legibml.cli import main
from legibml.errors import ConfigError
from legibml.legibility import TaskObjective
from legibml.scene import Scene
from legibml.search import load_search_config, run_search
from legibml.search.config import BudgetSpec
from legibml.search.state_search import (
    gap_share,
    searched_states,
    state_batch,
    state_encoding,
    state_evaluations,
    static_budget,
)
from tests.test_search_job import stopping_after

ROOT = Path(__file__).resolve().parents[1]


def config_file(tmp_path: Path, budget: str, extra: str = "", barriers: int = 2) -> Path:
    path = tmp_path / "per-state.toml"
    path.write_text(f"""
scene = "{(ROOT / 'search' / 'scenes' / 'warehouse.toml').as_posix()}"
model = "shortest-path"
seed = 3
output = "out"

[layout]
barriers = {barriers}
barrier_size = [1.5, 0.1]
move_items = false
barriers_per_state = true
{extra}

[archive]
measures = ["active_barriers"]
dims = [3]

[algorithm]
name = "map-elites"
emitters = 1
batch_size = 4
initial = 8

[budget]
{budget}
""")
    return path


def test_search_per_state_writes_a_schedule_that_score_reads_back(tmp_path: Path, capsys) -> None:
    path = config_file(tmp_path, "evaluations = 120")
    assert main(["search", str(path), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "schedule" in printed and "per state" in printed
    out = tmp_path / "out"
    report = json.loads((out / "report.json").read_text())
    assert report["evaluations"] == report["static_evaluations"] + report["state_evaluations"] <= 120
    assert (out / "static" / "best.toml").exists() and not (out / "checkpoint.pt").exists()
    best = Scene.from_file(out / "best.toml")
    assert len(best.schedule) == len(report["states"]) > 0
    assert main(["score", str(out / "best.toml"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["objective"] == pytest.approx(report["best_objective"], rel=1e-12)
    # No state ends below the static set, and the schedule scores at least the static best.
    assert all(st["objective"] >= st["static_objective"] for st in report["states"])
    assert report["best_objective"] >= report["static_objective"] - 1e-6
    # Every state's barriers obey the search's rules: off the items and the start, out of the robot's area.
    config = load_search_config(path)
    robot = Polygon(best.spec.robot.area)
    for entry in best.schedule.entries:
        assert state_encoding(entry.scene, config.layout).violated(entry.scene.to_batch()) == [[]]
        for shape in entry.scene.obstacle_shapes(0.0)[len(best.spec.obstacles):]:
            assert shapely.intersection(shape, robot).area == 0
        assert len(entry.scene.spec.barriers) <= config.layout.barriers


def test_a_per_state_search_resumes_to_the_same_schedule(tmp_path: Path) -> None:
    path = config_file(tmp_path, "iterations = 4")
    full = run_search(path, output=tmp_path / "full", progress=False, log=lambda _: None)
    with stopping_after(states=2), pytest.raises(KeyboardInterrupt, match="states' searches"):
        run_search(path, output=tmp_path / "cut", progress=False, log=lambda _: None)
    assert (tmp_path / "cut" / "checkpoint.pt").exists()
    with pytest.raises(ConfigError, match="resume it with --resume"):
        run_search(path, output=tmp_path / "cut", progress=False, log=lambda _: None)
    resumed = run_search(path, output=tmp_path / "cut", progress=False, log=lambda _: None, resume=True)
    assert (tmp_path / "cut" / "best.toml").read_text() == (tmp_path / "full" / "best.toml").read_text()
    assert resumed.report["best_objective"] == full.report["best_objective"]
    assert resumed.report["evaluations"] == full.report["evaluations"]
    assert not (tmp_path / "cut" / "checkpoint.pt").exists()


@pytest.mark.parametrize("barriers, extra, field, message", [
    (0, "", "layout.barriers_per_state", "needs barrier slots"),
    (2, "state_share = 1.0", "layout.state_share", "less than 1"),
])
def test_bad_per_state_configs_name_the_file_and_field(tmp_path: Path, barriers: int, extra: str, field: str,
                                                       message: str) -> None:
    path = config_file(tmp_path, "iterations = 2", extra, barriers)
    with pytest.raises(ConfigError) as info:
        load_search_config(path)
    assert info.value.source == str(path) and info.value.field == field and message in info.value.message


def test_the_budget_splits_between_the_phases() -> None:
    assert static_budget(BudgetSpec(iterations=24, evaluations=None, seconds=60.0), 0.25) == \
        BudgetSpec(iterations=18, evaluations=None, seconds=45.0)
    # 18 iterations scored 288 layouts: the job's 24 would have scored 384.
    assert state_evaluations(BudgetSpec(iterations=24), 288, 18) == 96
    assert state_evaluations(BudgetSpec(iterations=None, evaluations=400), 208, 13) == 192
    assert state_evaluations(BudgetSpec(iterations=None, seconds=5.0), 100, 10) is None
    assert state_batch(8, 16) == 7 and state_batch(8, 5) == 4 and state_batch(8, None) == 8
    assert gap_share([3.0, 1.0, 0.0]) == 0.75 and gap_share([0.0, 0.0]) == 0.5


def test_states_with_one_valid_goal_are_not_searched() -> None:
    scene = Scene.from_file(ROOT / "search" / "scenes" / "warehouse.toml")
    objective = TaskObjective.from_scene(scene)
    states = searched_states(objective)
    assert len(states) == 12 and 0 in states
    for group in objective.groups:
        assert (len(group.valid) >= 2) == all(d in states for d in group.done)
