"""AR export: the JSON message and the glTF binary of every shipped scene load back with the same geometry."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from legibml.ar import ar_glb, ar_message
from legibml.cli import main
from legibml.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
SCENES = sorted((ROOT / "search" / "scenes").glob("*.toml"))


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_json_and_glb_exports_agree_with_the_scene(path: Path, tmp_path: Path, capsys) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    scene = Scene.from_file(path)
    out = tmp_path / "scene.json"
    assert main(["export", str(path), "--format", "json", "--out", str(out)]) == 0
    message = json.loads(out.read_text())
    jsonschema.validate(message, json.loads((ROOT / "legibml" / "schemas" / "ar.schema.json").read_text()))
    expected = scene.obstacle_shapes(0.0)[len(scene.spec.obstacles):]
    assert len(message["barriers"]) == len(expected)
    for barrier, shape in zip(message["barriers"], expected):
        assert Polygon(barrier["polygon"]).area == pytest.approx(shape.area, abs=1e-9)
        assert Polygon(barrier["polygon"]).exterior.is_ccw
    assert [i["id"] for i in message["items"]] == list(scene.item_ids)
    glb = tmp_path / "scene.glb"
    assert main(["export", str(path), "--format", "glb", "--out", str(glb)]) == 0
    back = trimesh.load(glb, file_type="glb")
    for k, barrier in enumerate(message["barriers"]):
        mesh = back.geometry[f"barrier:{k}"]
        assert mesh.is_watertight
        assert mesh.volume / barrier["height"] == pytest.approx(Polygon(barrier["polygon"]).area, abs=1e-6)
        # glTF is y up: the scene's (x, y) is glTF's (x, -z); positions within 1 mm.
        lo, hi = mesh.bounds
        poly = np.asarray(barrier["polygon"])
        np.testing.assert_allclose([lo[0], -hi[2], hi[0], -lo[2]], [*poly.min(0), *poly.max(0)], atol=1e-3)
        assert lo[1] == pytest.approx(0.0, abs=1e-6) and hi[1] == pytest.approx(barrier["height"], abs=1e-6)
        assert f"barrier-edge:{k}" in back.geometry
    for item in message["items"]:
        lo, hi = back.geometry[f"item:{item['id']}"].bounds
        np.testing.assert_allclose([(lo[0] + hi[0]) / 2, -(lo[2] + hi[2]) / 2], item["position"], atol=1e-3)


def test_export_of_a_search_folder_and_bad_input(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "run"
    folder.mkdir()
    assert main(["export", str(folder)]) == 2
    assert "no best.toml in this folder" in capsys.readouterr().err
    (folder / "best.toml").write_text((ROOT / "search" / "scenes" / "tabletop-barriers.toml").read_text())
    assert main(["export", str(folder), "--out", str(tmp_path / "x.json")]) == 0
    assert json.loads((tmp_path / "x.json").read_text())["version"] == 3
    bad = tmp_path / "bad.toml"
    bad.write_text("[workspace]\n")
    assert main(["export", str(bad)]) == 2
    assert "bad.toml" in capsys.readouterr().err
    with pytest.raises(ValueError, match="height must be a positive number"):
        ar_message(Scene.from_file(ROOT / "search" / "scenes" / "tabletop.toml"), height=0.0)
    assert ar_glb(Scene.from_file(ROOT / "search" / "scenes" / "tabletop.toml"))[:4] == b"glTF"


def test_a_rotated_item_is_exported_rotated(tmp_path: Path) -> None:
    scene = Scene.from_file(ROOT / "search" / "scenes" / "tabletop.toml")
    data = scene.to_dict()
    data["items"][0].update(shape="rectangle", size=[0.06, 0.02], angle=30.0)
    rotated = Scene.from_dict(data)
    message = ar_message(rotated)
    assert message["items"][0]["angle"] == 30.0
    glb = tmp_path / "rotated.glb"
    glb.write_bytes(ar_glb(rotated))
    mesh = trimesh.load(glb, file_type="glb").geometry["item:red-square"]
    lo, hi = mesh.bounds
    footprint = rotated.item_footprint(0)  # the rotated rectangle, as the objective sees it
    fx0, fy0, fx1, fy1 = footprint.bounds
    np.testing.assert_allclose([lo[0], -hi[2], hi[0], -lo[2]], [fx0, fy0, fx1, fy1], atol=1e-6)
    assert mesh.volume / 0.02 == pytest.approx(footprint.area, rel=1e-5)  # glTF stores float32
