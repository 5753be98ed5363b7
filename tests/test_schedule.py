"""Schedules of barriers by task state: the file format, its errors, the objective that splits over states, export."""

from __future__ import annotations

import copy
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
import torch
import trimesh

from legibml.ar import ar_glb, ar_message
from legibml.cli import main
from legibml.configfile import read_config_file
from legibml.errors import ConfigError
from legibml.human import ShortestPathModel
from legibml.legibility import ScheduleObjective, TaskObjective
from legibml.scene import Scene, done_names
from tests.scenes import random_scene

ROOT = Path(__file__).resolve().parents[1]
WAREHOUSE = ROOT / "search" / "scenes" / "warehouse.toml"

#: Valid barriers on the warehouse floor (metres, degrees).
BARRIERS = [
    [{"center": [3.0, 2.0], "size": [1.5, 0.1], "angle": 30.0}],
    [{"center": [9.0, 2.0], "size": [1.5, 0.1], "angle": 0.0}, {"center": [9.0, 2.5], "size": [1.5, 0.1], "angle": 90.0}],
    [],
    [{"center": [7.5, 1.0], "size": [1.5, 0.1], "angle": -60.0}],
]


def warehouse(schedule: list[dict[str, Any]] | None = None, barriers: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    data = read_config_file(WAREHOUSE)
    data["barriers"] = BARRIERS[0] if barriers is None else barriers
    if schedule is not None:
        data["schedule"] = schedule
    return data


def every_state(scene: Scene) -> list[list[str]]:
    return [done_names(scene, done) for done in scene.task.down_sets()]


def varied_schedule() -> list[dict[str, Any]]:
    """Entries for most warehouse states, cycling through the barrier sets (the top-level one included)."""
    plain = Scene.from_dict(warehouse())
    return [{"done": done, "barriers": BARRIERS[k % len(BARRIERS)]}
            for k, done in enumerate(every_state(plain)) if k % 5 != 4]


def test_schedule_round_trips_through_toml_json_and_the_schema(tmp_path: Path) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    scene = Scene.from_dict(warehouse(varied_schedule()), source="<warehouse>")
    schema = json.loads((ROOT / "legibml" / "schemas" / "scene.schema.json").read_text())
    jsonschema.validate(scene.to_dict(), schema)
    for suffix in (".toml", ".json"):
        scene.save(tmp_path / f"s{suffix}")
        back = Scene.from_file(tmp_path / f"s{suffix}")
        assert back.spec == scene.spec
        assert [e.done for e in back.schedule.entries] == [e.done for e in scene.schedule.entries]
    assert "[[schedule]]" in (tmp_path / "s.toml").read_text()
    moved = scene.translated([1.0, -2.0])
    np.testing.assert_allclose(moved.schedule.entries[1].scene.spec.barriers[0].center, [10.0, 0.0])


def test_a_schedule_of_one_barrier_set_is_the_static_objective_exactly() -> None:
    model = ShortestPathModel(0.3)
    static = Scene.from_dict(warehouse())
    scene = Scene.from_dict(warehouse([{"done": d, "barriers": BARRIERS[0]} for d in every_state(static)]))
    objective, batches = ScheduleObjective.from_scene(scene)
    assert len(batches) == 1
    with torch.no_grad():
        assert torch.equal(objective(batches, model), TaskObjective.from_scene(static)(static.to_batch(), model))
    rng = np.random.default_rng(5)
    for mode in ("fixed", "previous-goal"):
        other = random_scene(rng, 4, barriers=2, precedence=[["t0", "t2"]], start_mode=mode)
        data = other.to_dict()
        data["schedule"] = [{"done": d, "barriers": data["barriers"]} for d in every_state(other)[::2]]
        scheduled, batches = ScheduleObjective.from_scene(Scene.from_dict(data))
        model = ShortestPathModel(other.clearance)
        with torch.no_grad():
            assert torch.equal(scheduled(batches, model), TaskObjective.from_scene(other)(other.to_batch(), model))


@pytest.mark.parametrize("mode", ["fixed", "previous-goal"])
def test_a_schedule_objective_is_the_sum_of_each_state_scored_with_its_barriers(mode: str) -> None:
    data = warehouse(varied_schedule())
    data["task"]["start_mode"] = mode
    scene = Scene.from_dict(data)
    model = ShortestPathModel(0.3)
    whole = TaskObjective.from_scene(scene)
    objective, batches = ScheduleObjective.from_scene(scene)
    assert len(batches) == len(BARRIERS)
    with torch.no_grad():
        evaluation = objective.evaluate(batches, model)
        separately = sum(float(whole.for_states([d])(scene.schedule.scene_for(d).to_batch(), model)[0])
                         for d in scene.task.down_sets())
    assert float(evaluation.objective[0]) == pytest.approx(separately, rel=1e-12)
    states = evaluation.breakdown(scene.task.subtasks, whole.fractions)
    assert sum(st["weight"] * st["score"] for st in states) == pytest.approx(float(evaluation.objective[0]), rel=1e-12)
    if mode == "fixed":  # not the static objective: the schedule's barriers change the trips from the repository
        with torch.no_grad():
            assert float(whole(scene.to_batch(), model)[0]) != pytest.approx(separately, rel=1e-6)


def test_score_reads_a_schedule(tmp_path: Path, capsys) -> None:
    path = tmp_path / "scheduled.toml"
    path.write_text(tomli_w.dumps(warehouse(varied_schedule())))
    assert main(["score", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    scene = Scene.from_file(path)
    objective, batches = ScheduleObjective.from_scene(scene)
    with torch.no_grad():
        expected = float(objective(batches, ShortestPathModel(0.3, spread=scene.spec.human.shortest_path_spread))[0])
    assert report["objective"] == pytest.approx(expected, rel=1e-12) and report["schedule"] == len(varied_schedule())
    assert sum(st["weight"] * st["score"] for st in report["states"]) == pytest.approx(expected, rel=1e-12)


BAD = [
    (lambda s: s[0]["done"].append("bin-Z"), "schedule[0].done[0]", "unknown subtask 'bin-Z'"),
    (lambda s: s.append({"done": ["bin-C"]}), "schedule[4].done", "{bin-C} is not a reachable task state"),
    (lambda s: s.append({"done": ["bin-B", "bin-A"]}), "schedule[4].done", "already has an entry, schedule[3]"),
    (lambda s: s[1]["done"].append("bin-A"), "schedule[1].done[1]", "subtask 'bin-A' is listed twice"),
    (lambda s: s[2]["barriers"].append({"center": [30.0, 3.0], "size": [1.5, 0.1]}),
     "schedule[2].barriers[0]", "lies wholly outside workspace.bounds"),
    (lambda s: s[2]["barriers"].append({"center": [2.0, 3.6], "size": [1.5, 0.1]}),
     "schedule[2].barriers", "items[0]: item 'bin-A' lies under barriers[0]"),
    (lambda s: s[2]["barriers"].append({"center": [6.0, 0.6], "size": [1.5, 0.1]}),
     "schedule[2].barriers", "workspace.start"),
    (lambda s: s[2].update(virtual_obstacles=[]), "schedule[2].virtual_obstacles", "unknown field"),
]


@pytest.mark.parametrize("change, field, message", BAD, ids=[b[1] + ":" + b[2][:20] for b in BAD])
def test_bad_schedules_are_one_line_errors_naming_the_file_and_field(tmp_path: Path, capsys, change: Any, field: str,
                                                                    message: str) -> None:
    schedule: list[dict[str, Any]] = [{"done": [], "barriers": []}, {"done": ["bin-A"]},
                                      {"done": ["bin-E"], "barriers": []},
                                      {"done": ["bin-A", "bin-B"], "barriers": copy.deepcopy(BARRIERS[1])}]
    change(schedule)
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(warehouse(schedule)))
    with pytest.raises(ConfigError) as info:
        Scene.from_file(path)
    assert info.value.field == field and message in info.value.message
    assert main(["score", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"bad.toml: {field}:" in err


def test_export_holds_every_state_as_json_and_glb_groups(tmp_path: Path) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    scene = Scene.from_dict(warehouse(varied_schedule()))
    message = ar_message(scene)
    jsonschema.validate(message, json.loads((ROOT / "legibml" / "schemas" / "ar.schema.json").read_text()))
    assert message["version"] == 3 and "states" not in ar_message(Scene.from_dict(warehouse()))
    assert message["barriers"] == ar_message(Scene.from_dict(warehouse()))["barriers"]
    assert len(message["states"]) == len(scene.schedule)
    for state, entry in zip(message["states"], scene.schedule.entries):
        assert set(state) == {"done", "barriers"}
        assert state["done"] == done_names(scene, entry.done)
        assert state["barriers"] == ar_message(entry.scene)["barriers"]  # merged alike
    back = trimesh.load(io.BytesIO(ar_glb(scene)), file_type="glb")
    parents = back.graph.transforms.parents
    for k, state in enumerate(message["states"]):
        assert parents[f"state-{k}"] == back.graph.base_frame
        for j in range(len(state["barriers"])):
            assert parents[f"state-{k}/barrier:{j}"] == f"state-{k}"
            assert parents[f"state-{k}/barrier-edge:{j}"] == f"state-{k}"
    assert "barrier:0" in back.geometry
