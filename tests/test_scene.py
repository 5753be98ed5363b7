"""Scene files: loading, the schema, and a clear error for each kind of bad input."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pytest

from legibml.errors import ConfigError
from legibml.scene import Scene, json_schema

ROOT = Path(__file__).resolve().parents[1]

BASE: dict[str, Any] = {
    "workspace": {"bounds": [[0.0, 0.0], [1.2, 0.8]], "start": [0.6, 0.05]},
    "items": [
        {"id": "red-square", "position": [0.3, 0.5], "size": [0.05, 0.05]},
        {"id": "blue-circle", "position": [0.6, 0.6], "size": [0.05, 0.05], "shape": "circle"},
        {"id": "yellow-square", "position": [0.9, 0.5], "size": [0.05, 0.05]},
    ],
    "obstacles": [{"polygon": [[0.5, 0.3], [0.7, 0.3], [0.7, 0.35], [0.5, 0.35]]}],
    "barriers": [{"center": [0.45, 0.4], "size": [0.2, 0.02], "angle": 30.0}],
    "task": {"subtasks": ["red-square", "blue-circle", "yellow-square"], "precedence": [["red-square", "yellow-square"]]},
    "legibility": {"beta": 10.0, "penalty": 1.0, "fractions": [0.2, 0.4, 0.6]},
}


def write(tmp_path: Path, data: dict[str, Any], name: str = "scene.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def edited(**changes: Any) -> dict[str, Any]:
    """BASE with dotted-path edits, e.g. ``edited(**{"items.0.position": [5, 5]})``."""
    data = copy.deepcopy(BASE)
    for dotted, value in changes.items():
        *parts, last = dotted.split(".")
        node: Any = data
        for part in parts:
            node = node[int(part)] if part.isdigit() else node[part]
        if last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value
    return data


def test_base_loads_from_json_and_toml(tmp_path: Path) -> None:
    scene = Scene.from_file(write(tmp_path, BASE))
    assert scene.item_ids == ("red-square", "blue-circle", "yellow-square")
    scene.save(tmp_path / "again.toml")
    again = Scene.from_file(tmp_path / "again.toml")
    assert again.to_dict() == scene.to_dict()


def test_shipped_scenes_load(tabletop, tabletop_barriers, warehouse) -> None:
    assert tabletop.task.count_orderings() == 36
    assert len(tabletop_barriers.spec.barriers) == 2
    assert warehouse.spec.robot is not None


def test_published_schema_is_current() -> None:
    published = (ROOT / "legibml" / "schemas" / "scene.schema.json").read_text()
    assert published == json_schema(), "run `legibml schema -o legibml/schemas/scene.schema.json`"


def test_overlapping_barriers_merge() -> None:
    data = edited(barriers=[{"center": [0.45, 0.4], "size": [0.2, 0.02], "angle": 30.0},
                                     {"center": [0.5, 0.42], "size": [0.2, 0.02], "angle": -30.0},
                                     {"center": [1.0, 0.2], "size": [0.2, 0.02]}])
    scene = Scene.from_dict(data)
    assert scene.barrier_groups() == [[0, 1], [2]]


BAD = [
    (edited(**{"task.subtasks": ["red-square", "green"]}), r"task.subtasks\[1\]: unknown item 'green' \(expected one of"),
    (edited(**{"task.precedence": [["red-square", "purple"]]}), r"task.precedence\[0\]\[1\]: unknown item 'purple'"),
    (edited(**{"task.precedence": [["red-square", "yellow-square"], ["yellow-square", "blue-circle"],
                                   ["blue-circle", "red-square"]]}),
     r"task.precedence: precedence cycle red-square -> yellow-square -> blue-circle -> red-square"),
    (edited(**{"items.0.position": [1.19, 0.5]}), r"items\[0\]: item 'red-square' lies \(partly\) outside workspace.bounds"),
    (edited(**{"items.1.position": [0.32, 0.51]}), r"items\[1\]: item 'blue-circle' overlaps item 'red-square'"),
    (edited(**{"items.1.position": [0.6, 0.32]}), r"items\[1\]: item 'blue-circle' lies inside obstacles\[0\]"),
    (edited(**{"items.1.position": [0.45, 0.4]}), r"items\[1\]: item 'blue-circle' lies under barriers\[0\]"),
    (edited(**{"items.0.position": [float("nan"), 0.5]}), r"items\[0\].position\[0\]: .*finite number"),
    (edited(**{"legibility.beta": float("inf")}), r"legibility.beta: .*finite number"),
    (edited(**{"workspace.start": [0.6, 0.325]}), r"workspace.start: \[0.6, 0.325\] lies inside obstacles\[0\]"),
    (edited(**{"workspace.start": [2.0, 0.3]}), r"workspace.start: .* lies outside workspace.bounds"),
    (edited(obstacles=[{"polygon": [[0.8, 0.4], [1.0, 0.4], [1.0, 0.6], [0.8, 0.6]]},
                       {"polygon": [[0.84, 0.45], [0.96, 0.45], [0.96, 0.47], [0.84, 0.47]]}]),
     r"items\[2\]: item 'yellow-square' lies inside obstacles\[0\]"),
    (edited(obstacles=[{"polygon": [[0.8, 0.4], [1.0, 0.4], [1.0, 0.6], [0.8, 0.6], [0.8, 0.56], [0.96, 0.56],
                                    [0.96, 0.44], [0.8, 0.44]]},
                       {"polygon": [[0.76, 0.38], [0.8, 0.38], [0.8, 0.62], [0.76, 0.62]]}]),
     r"items\[2\]: no path from workspace.start reaches item 'yellow-square': obstacles enclose it"),
    (edited(**{"human": {"clearance": 0.06}}, obstacles=[{"polygon": [[0.8, 0.53], [1.0, 0.53], [1.0, 0.6], [0.8, 0.6]]}]),
     r"items\[2\]: no path .* 'yellow-square': its centre lies inside obstacles\[0\] inflated by human.clearance"),
    (edited(**{"legibility.fractions": [0.0, 0.5]}), r"legibility.fractions\[0\]: input should be greater than 0"),
    (edited(**{"workspace.bounds": [[1.0, 0.0], [0.0, 1.0]]}), r"workspace.bounds: .*expected xmin < xmax"),
    (edited(**{"items.0.size": [0.05, -0.05]}), r"items\[0\].size\[1\]: input should be greater than or equal to 0.000001"),
    # Hostile sizes and coordinates (issue 36): no overflow, and the reason that is the reason.
    (edited(**{"barriers.0.size": [0.1, 1e-300]}), r"barriers\[0\].size\[1\]: input should be greater than or equal to 0.000001"),
    (edited(**{"obstacles.0.polygon": [[0.5, 0.3], [1e300, 0.15], [0.7, 0.35], [0.5, 0.35]]}),
     r"obstacles\[0\].polygon\[1\]\[0\]: input should be less than or equal to 1000000"),
    (edited(**{"workspace.bounds": [[0.0, 0.0], [1e200, 1e200]], "items.0.position": [1e199, 1e199]}),
     r"workspace.bounds\[1\]\[0\]: input should be less than or equal to 1000000"),
    (edited(**{"workspace.bounds": [[0.0, 0.0], [1500.0, 0.8]]}),
     r"workspace.bounds: .*the workspace spans 1500 m by 0.8 m \(at most 1000 m a side\)"),
    (edited(**{"legibility.fractions": [0.5] * 100_000}), r"legibility.fractions: list should have at most 64 items"),
    (edited(**{"items.0.size": [2000.0, 0.05]}), r"items\[0\].size\[0\]: input should be less than or equal to 1000"),
    (edited(**{"task.subtasks": ["red-square", "red-square", "yellow-square"]}), r"task.subtasks\[1\]: duplicate subtask 'red-square'"),
    (edited(**{"items.1.id": "red-square"}), r"items\[1\].id: duplicate item id 'red-square'"),
    (edited(**{"task.start_mode": "teleport"}), r"task.start_mode: input should be 'fixed' or 'previous-goal'"),
    (edited(**{"items.0.colour": "red"}), r"items\[0\].colour: unknown field"),
    (edited(obstacles=[{"polygon": [[0.8, 0.2], [1.0, 0.3], [1.0, 0.2], [0.8, 0.3]]}]), r"obstacles\[0\].polygon: expected a simple polygon"),
    (edited(obstacles=[{"polygon": [[2.0, 2.0], [3.0, 2.0], [3.0, 3.0]]}]), r"obstacles\[0\].polygon: lies wholly outside workspace.bounds"),
    (edited(barriers=[{"center": [50.0, 50.0], "size": [0.2, 0.02]}]), r"barriers\[0\]: lies wholly outside workspace.bounds"),
    (edited(**{"workspace.start": ["0.6", 0.1]}), r"workspace.start\[0\]: input should be a valid number \(got '0.6'\)"),
    (edited(**{"items.0.position": [True, 0.5]}), r"items\[0\].position\[0\]: input should be a valid number \(got True\)"),
    (edited(**{"items.0.movable": "yes"}), r"items\[0\].movable: input should be a valid boolean"),
    (edited(**{"items.0.color": "tab:reddish"}), r"items\[0\].color: unknown colour 'tab:reddish' \(expected a matplotlib"),
    (edited(obstacles=[{"polygon": [[0.8 + 0.1 * math.cos(a / 40 * math.tau), 0.3 + 0.1 * math.sin(a / 40 * math.tau)]
                                    for a in range(40)]}] * 7),
     r"obstacles and barriers have 284 corners in all \(limit 256"),
]


@pytest.mark.parametrize(("data", "pattern"), BAD)
def test_bad_scene_names_file_field_and_expectation(tmp_path: Path, data: dict[str, Any], pattern: str) -> None:
    path = write(tmp_path, data, "bad-scene.json")
    with pytest.raises(ConfigError, match=r"bad-scene.json: " + pattern):
        Scene.from_file(path)


def test_a_task_with_too_many_states_is_refused_with_what_it_would_take(tmp_path: Path) -> None:
    """12 items starting from the previous goal took 42 s and 858 MB a layout; refused, saying so."""
    names = [f"cube-{k}" for k in range(12)]
    data = edited(items=[{"id": n, "position": [0.1 + 0.09 * k, 0.6], "size": [0.04, 0.04]} for k, n in enumerate(names)],
                  obstacles=[], barriers=[], task={"subtasks": names, "start_mode": "previous-goal"})
    with pytest.raises(ConfigError, match=r"bad-scene.json: task.start_mode: with start_mode = 'previous-goal' the task "
                       r"has 24,565 states \(.*limit 8,192\): scoring one layout would take about 42 s and 860 MB"):
        Scene.from_file(write(tmp_path, data, "bad-scene.json"))
    data["task"]["start_mode"] = "fixed"  # 4,095 states
    assert Scene.from_dict(data).task.state_count("fixed") == 4095
    data["task"] = {"subtasks": names, "start_mode": "previous-goal", "precedence": [names[:6], names[6:]]}
    scene = Scene.from_dict(data)
    assert scene.task.state_count("previous-goal") == len(scene.task.states("previous-goal"))


def test_normalise_polygon_does_not_overflow() -> None:
    from legibml.scene.schema import normalise_polygon

    huge = [(0.0, 0.0), (1e300, 0.0), (1e300, 1e300), (0.0, 1e300)]
    assert normalise_polygon(huge) == huge
    with pytest.raises(ValueError, match="at least 3 distinct, non-collinear"):  # 1 m off a line of 1e300 m
        normalise_polygon([(0.0, 0.0), (1e300, 0.15), (1.0, 1.0), (0.0, 1.0)])


def test_missing_section_and_bad_syntax(tmp_path: Path) -> None:
    data = copy.deepcopy(BASE)
    del data["task"]
    with pytest.raises(ConfigError, match=r"scene.json: task: missing"):
        Scene.from_file(write(tmp_path, data))
    bad = tmp_path / "broken.toml"
    bad.write_text("[workspace\nbounds = 3")
    with pytest.raises(ConfigError, match=r"broken.toml: not valid TOML"):
        Scene.from_file(bad)
    with pytest.raises(ConfigError, match=r"scene.yaml: unknown file type '.yaml'"):
        (tmp_path / "scene.yaml").write_text("x: 1")
        Scene.from_file(tmp_path / "scene.yaml")
    with pytest.raises(ConfigError, match=r"nowhere.toml: cannot read the file"):
        Scene.from_file(tmp_path / "nowhere.toml")
    deep = tmp_path / "deep.json"
    deep.write_text('{"a":' * 100_000 + "1" + "}" * 100_000)
    with pytest.raises(ConfigError, match=r"deep.json: nested too deeply"):
        Scene.from_file(deep)


def test_an_obstacle_cutting_a_corner_with_every_vertex_outside_the_bounds_scores() -> None:
    from legibml.human import ShortestPathModel
    from legibml.legibility import TaskObjective

    plain = Scene.from_dict(edited(obstacles=[], barriers=[]))
    corner = Scene.from_dict(edited(obstacles=[{"polygon": [[-0.1, 0.6], [0.2, 0.9], [-0.1, 0.9]]}],
                                    barriers=[]))
    model = ShortestPathModel(0.0)
    objective = TaskObjective.from_scene(plain)
    # No corner of it is in the workspace, so no path bends at one: the same paths as without it.
    assert float(objective(corner.to_batch(), model)[0]) == pytest.approx(float(objective(plain.to_batch(), model)[0]))


def test_toml_nan_is_rejected(tmp_path: Path) -> None:
    text = (ROOT / "search" / "scenes" / "tabletop.toml").read_text().replace("[legibility]\n", "[legibility]\nbeta = nan\n")
    path = tmp_path / "nan.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"nan.toml: legibility.beta: .*finite number"):
        Scene.from_file(path)


def test_repeated_and_collinear_vertices_are_dropped(tabletop) -> None:
    from legibml.human import ShortestPathModel
    from legibml.legibility import TaskObjective

    messy = [[0.45, 0.12], [0.45, 0.12], [0.5, 0.12], [0.55, 0.12], [0.55, 0.16], [0.55, 0.16], [0.45, 0.16]]
    clean = [[0.45, 0.12], [0.55, 0.12], [0.55, 0.16], [0.45, 0.16]]
    scores = []
    for polygon in (messy, clean):
        data = tabletop.to_dict()
        data["obstacles"] = [{"polygon": polygon}]
        scene = Scene.from_dict(data)
        assert len(scene.spec.obstacles[0].polygon) == 4
        for clearance in (0.0, 0.02):
            scores.append(float(TaskObjective.from_scene(scene)(scene.to_batch(), ShortestPathModel(clearance))[0]))
    assert scores[:2] == pytest.approx(scores[2:], abs=1e-12)
    data = tabletop.to_dict()
    data["obstacles"] = [{"polygon": [[0.1, 0.1], [0.2, 0.1], [0.3, 0.1]]}]
    with pytest.raises(ConfigError, match=r"obstacles\[0\].polygon: .*3 distinct, non-collinear vertices"):
        Scene.from_dict(data)


def test_scene_batch_select_expand_repeat_and_free(tabletop_barriers) -> None:
    import numpy as np
    import torch

    from legibml.scene import SceneBatch, stack_scenes

    one = tabletop_barriers.to_batch()
    two = stack_scenes([tabletop_barriers, tabletop_barriers.with_layout(barrier_angles=np.array([10.0, -20.0]))])
    picked = two.select(torch.tensor([1]))
    torch.testing.assert_close(picked.barrier_angles, two.barrier_angles[1:])
    assert picked.obstacle_mask is two.obstacle_mask and picked.size == 1
    many = one.expand(4)
    assert many.size == 4 and many.items.data_ptr() == one.items.data_ptr()  # a view
    torch.testing.assert_close(one.repeat(3).items[2], one.items[0])
    with pytest.raises(ValueError, match="expand needs a batch of one layout"):
        two.expand(3)
    free = SceneBatch.free(one.bounds, one.start, one.items)
    assert free.obstacles.shape == (1, 0, 0, 2) and free.barrier_centers.shape == (1, 0, 2)
    assert free.polygons().mask.numel() == 0 or not free.polygons().mask.any()


def test_a_saved_scene_leaves_defaults_unset(tmp_path: Path) -> None:
    """β and the clearance a scene leaves to the model stay left to it in the file it is saved to."""
    from legibml.human import load_model, resolve_human

    scene = Scene.from_file(ROOT / "search" / "scenes" / "tabletop.toml")  # sets the clearance, not β
    scene.with_layout(item_positions=scene.item_positions).save(tmp_path / "best.toml")
    again = Scene.from_file(tmp_path / "best.toml")
    assert "beta" not in again.to_dict()["legibility"] and again.to_dict()["human"]["clearance"] == 0.02
    setup = resolve_human(again, load_model(ROOT / "models" / "reaching.pt"))
    assert setup.origin["beta"] == "model" and setup.origin["clearance"] == "scene"
    assert again.to_dict() == scene.to_dict()
