"""A learned model knows its frame: round trips, mapping camera data, refusing data in another frame."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from legibml.datasets import TableFrame, Trajectory, TrajectoryDataset, to_table_frame
from legibml.errors import ConfigError
from legibml.human import FEATURES, LearnedModel, ModelDomain, ModelFrame

CAMERA = "a camera frame"


def _rotation(seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _camera_dataset() -> TrajectoryDataset:
    rng = np.random.default_rng(3)
    goals = {"a": rng.normal(size=3), "b": rng.normal(size=3)}
    trajs = tuple(Trajectory(f"t{i}", np.arange(5) * 0.05, rng.normal(size=(5, 3)), "ab"[i % 2], f"g{i}")
                  for i in range(4))
    return TrajectoryDataset("toy", trajs, goals, CAMERA, "<memory>", frozenset({"g3"}))


def _frame() -> tuple[ModelFrame, TrajectoryDataset, TableFrame]:
    camera = _camera_dataset()
    transform = TableFrame(_rotation(0), np.array([0.1, -0.2, 0.7]), 0.004)
    mapped = to_table_frame(camera, transform)
    return ModelFrame.of_training_data(mapped, camera, transform), camera, transform


def test_frame_json_round_trip_is_exact() -> None:
    frame, _, transform = _frame()
    back = ModelFrame.from_json(json.loads(json.dumps(frame.to_json())))
    assert back.description == frame.description and back.source == CAMERA and back.kind == "table"
    assert np.array_equal(back.transform.rotation, transform.rotation)
    assert np.array_equal(back.transform.origin, transform.origin)


def test_camera_data_map_into_the_model_frame_and_back() -> None:
    frame, camera, transform = _frame()
    mapped = frame.map(camera)
    assert mapped.frame == frame.description
    for a, b in zip(camera, mapped):
        np.testing.assert_allclose(transform.to_camera(b.positions), a.positions, atol=1e-12)
    assert frame.map(mapped) is mapped  # already there: unchanged


def test_data_in_another_frame_are_refused() -> None:
    frame, camera, _ = _frame()
    other = TrajectoryDataset("toy", camera.trajectories, camera.goals, "somewhere else", "<memory>")
    with pytest.raises(ConfigError, match="data.csv: frame: the data are in the frame 'somewhere else'"):
        frame.map(other, "data.csv")


def test_checkpoint_keeps_frame_and_domain(tmp_path) -> None:
    frame, camera, _ = _frame()
    mapped = frame.map(camera)
    domain = ModelDomain.of(mapped, (0.1, -0.1, 0.3))
    model = LearnedModel(torch.ones(len(FEATURES)), torch.ones(len(FEATURES)), dim=3, frame=frame, domain=domain)
    model.save(tmp_path / "m.pt")
    back = LearnedModel.load(tmp_path / "m.pt")
    assert back.frame.to_json() == frame.to_json()
    assert back.domain == domain
    assert back.frame.map(camera) == mapped


@pytest.mark.parametrize("field, value, message", [
    ("frame", {"kind": "table"}, "bad.pt: frame"),
    ("frame", {"description": "x", "kind": "ceiling"}, "bad.pt: frame"),
    ("domain", {"distance": [0, 1]}, "bad.pt: domain"),
    ("waypoints", 100000, "config.waypoints"),
    ("heading_window", float("nan"), "config.heading_window"),
    ("clearance", -1.0, "config.clearance"),
])
def test_malformed_checkpoint_settings_are_refused(tmp_path, field, value, message) -> None:
    model = LearnedModel(torch.ones(len(FEATURES)), torch.ones(len(FEATURES)), dim=2)
    config = model.config()
    config[field] = value
    path = tmp_path / "bad.pt"
    torch.save({"weights": model.weights, "scales": model.scales, "config": json.dumps(config)}, path)
    with pytest.raises(ConfigError, match=message):
        LearnedModel.load(path)


def test_a_frame_of_the_wrong_dimension_is_refused() -> None:
    frame, _, _ = _frame()
    with pytest.raises(ValueError, match="cannot work in a table frame"):
        LearnedModel(torch.ones(len(FEATURES)), torch.ones(len(FEATURES)), dim=2, frame=frame)
