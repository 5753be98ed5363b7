"""The table frame: plane fit on synthetic reaches, the transform, and the Kinect recording."""

from __future__ import annotations

import numpy as np
import pytest

from legibml.datasets import Trajectory, TrajectoryDataset, load_kinect, shared_datasets_dir
from legibml.datasets.table_frame import TableFrame, fit_table_frame, to_table_frame

REAL_FILE = shared_datasets_dir() / "kinect-reaching" / "actor_a.csv"


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def synthetic(
    rotation: np.ndarray, origin: np.ndarray, noise: float = 0.003, seed: int = 0, lift: float = 0.06
) -> TrajectoryDataset:
    """Reaches in a camera frame: rest at the table origin, six goals on the table, arcs ``lift`` above it."""
    rng = np.random.default_rng(seed)
    angles = np.linspace(0.0, 3.0, 6)
    goals_table = {f"g{i}": np.array([0.4 * np.cos(a), 0.3 + 0.2 * np.sin(a), 0.0]) for i, a in enumerate(angles)}
    trajectories = []
    for k in range(60):
        goal = f"g{k % 6}"
        s = np.linspace(0.0, 1.0, 25)[:, None]
        path = (1 - s) * np.zeros(3) + s * goals_table[goal]
        path[:, 2] += lift * np.sin(np.pi * s[:, 0])
        path += rng.normal(scale=noise, size=path.shape)
        if k == 7:
            path[-1, 2] += 0.08  # an outlier end point
        camera = path @ rotation.T + origin
        trajectories.append(Trajectory(f"r{k}", np.arange(25) / 20.0, camera, goal, f"train/r{k}"))
    goals = {g: p @ rotation.T + origin for g, p in goals_table.items()}
    test_groups = frozenset({"train/r0", "train/r1"})
    return TrajectoryDataset("synthetic", tuple(trajectories), goals, "a camera frame", "<synthetic>", test_groups)


# A camera looking down at the table: the table's normal (up) is tilted 35° from the camera's -z axis.
TRUE_ROTATION = rotation_about([1.0, 0.2, 0.0], np.radians(-145.0)) @ rotation_about([0, 0, 1], np.radians(10.0))
TRUE_ORIGIN = np.array([0.1, -0.2, 1.3])


def test_synthetic_plane_is_recovered() -> None:
    dataset = synthetic(TRUE_ROTATION, TRUE_ORIGIN)
    frame = fit_table_frame(dataset)
    rotation = frame.rotation
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    true_normal = TRUE_ROTATION[:, 2]
    assert np.degrees(np.arccos(np.clip(frame.normal @ true_normal, -1, 1))) < 1.0
    # x is the camera's x projected onto the table; y = z × x.
    camera_x = np.eye(3)[0] - true_normal[0] * true_normal
    assert np.degrees(np.arccos(np.clip(rotation[:, 0] @ camera_x / np.linalg.norm(camera_x), -1, 1))) < 1.0
    np.testing.assert_allclose(np.cross(rotation[:, 2], rotation[:, 0]), rotation[:, 1], atol=1e-12)
    # Origin: the hand's rest (the table origin here) on the plane, within the noise.
    assert np.linalg.norm(frame.origin - TRUE_ORIGIN) < 0.005
    assert frame.fit_rms is not None and frame.fit_rms < 0.006


def test_normal_points_to_the_side_of_the_motion() -> None:
    for lift in (0.06, -0.06):
        frame = fit_table_frame(synthetic(TRUE_ROTATION, TRUE_ORIGIN, lift=lift))
        assert np.sign(frame.normal @ TRUE_ROTATION[:, 2]) == np.sign(lift)


def test_round_trip_and_shapes() -> None:
    frame = fit_table_frame(synthetic(TRUE_ROTATION, TRUE_ORIGIN))
    points = np.random.default_rng(1).normal(size=(4, 5, 3))
    assert frame.to_table(points).shape == (4, 5, 3)
    np.testing.assert_allclose(frame.to_camera(frame.to_table(points)), points, atol=1e-12)
    np.testing.assert_allclose(frame.to_table(frame.to_camera(points)), points, atol=1e-12)
    np.testing.assert_allclose(frame.to_table(frame.origin), np.zeros(3), atol=1e-12)
    np.testing.assert_allclose(frame.to_camera(np.eye(3)) - frame.origin, frame.rotation.T, atol=1e-12)
    assert frame == TableFrame(frame.rotation, frame.origin, frame.fit_rms)
    with pytest.raises(ValueError):
        TableFrame(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(ValueError):
        TableFrame(np.eye(3), np.zeros(2))


def test_to_table_frame_keeps_the_dataset() -> None:
    dataset = synthetic(TRUE_ROTATION, TRUE_ORIGIN)
    table = to_table_frame(dataset)
    assert table.name == dataset.name and table.source == dataset.source
    assert table.test_groups == dataset.test_groups
    assert table.goal_ids == dataset.goal_ids
    assert [(t.id, t.goal, t.group) for t in table] == [(t.id, t.goal, t.group) for t in dataset]
    for before, after in zip(dataset, table, strict=True):
        np.testing.assert_array_equal(before.t, after.t)
    assert np.abs(table.goal_positions()[:, 2]).max() < 0.01
    samples = np.concatenate([t.positions for t in table])
    assert (samples[:, 2] > -0.015).mean() > 0.95
    frame = fit_table_frame(dataset)
    assert frame.describe() in table.frame and dataset.frame in table.frame
    assert to_table_frame(dataset, frame) == table
    planar = (Trajectory("a", [0.0, 1.0], np.zeros((2, 2)), "g", "a"),)
    flat = TrajectoryDataset("flat", planar, {"g": np.zeros(2)}, "", "")
    with pytest.raises(ValueError):
        fit_table_frame(flat)
    with pytest.raises(ValueError):
        to_table_frame(flat)


@pytest.fixture(scope="module")
def real() -> TrajectoryDataset:
    if not REAL_FILE.is_file():
        pytest.skip(f"{REAL_FILE} is absent (the Kinect data are not shipped)")
    return load_kinect(REAL_FILE)


def test_real_goals_lie_on_the_table(real: TrajectoryDataset) -> None:
    frame = fit_table_frame(real)
    assert fit_table_frame(real) == frame  # deterministic
    table = to_table_frame(real, frame)
    assert np.abs(table.goal_positions()[:, 2]).max() < 0.03
    samples = np.concatenate([t.positions for t in table])
    assert (samples[:, 2] > -0.02).mean() > 0.90
    rest = np.stack([t.positions[0] for t in table]).mean(axis=0)
    assert np.abs(rest).max() < 0.02  # the hand rests at the origin
    # The Kinect's y axis is up: the table normal is within 10° of it.
    assert frame.normal[1] > np.cos(np.radians(10.0))
    assert "origin at camera" in frame.describe() and frame.fit_rms is not None and frame.fit_rms < 0.02
