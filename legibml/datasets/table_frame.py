"""A table frame for tabletop reaching data: x, y on the table, z up, metres.

Recorded reaches (e.g. `legibml.datasets.load_kinect`) come in the camera's
frame. The hand touches the table twice per reach: at rest before it (the
first sample) and at the item it takes (the last sample, the goal). The table
plane is fitted to those start and end points; the table frame is then

* z: the plane's unit normal, pointing to the side where most of the hand's
  samples lie (up, away from the table);
* x: the camera's x axis projected onto the plane (the in-plane direction
  closest to it);
* y = z × x (right-handed);
* origin: the mean start point (the hand's rest) projected onto the plane,
  so the hand rests at about (0, 0, 0) and every item has z ≈ 0.

For the Kinect V2 data (camera x to the sensor's left, y up, z out of the
lens) with the sensor on the far side of the table facing the person, table x
is the person's right, y points away from the person across the table and z
is up: the orientation `legibml.human.arm.ArmChain` assumes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legibml.datasets.trajectory import Trajectory, TrajectoryDataset

_TRIM_SIGMAS = 3.0
"""Points farther from the plane than this many robust standard deviations are dropped and the plane refitted."""

_TRIM_FLOOR = 0.005
"""Points within this distance (metres) of the plane are never dropped."""

_TRIM_ROUNDS = 5
"""At most this many refits."""


def _frozen(values: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    array = np.array(values, dtype=np.float64, copy=True)
    if array.shape != shape:
        raise ValueError(f"expected shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError("values must be finite")
    array.setflags(write=False)
    return array


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cosine = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


@dataclass(frozen=True, eq=False)
class TableFrame:
    """A rigid transform between a camera frame and a table frame.

    A point with table coordinates ``p`` has camera coordinates
    ``origin + rotation @ p``. Arrays are copied and made read-only. Two
    frames are equal when all fields are equal (arrays element by element).

    Attributes:
        rotation: Shape (3, 3), a rotation (orthonormal, determinant +1):
            column i is the table frame's i-th axis (x, y, z) in camera
            coordinates.
        origin: Shape (3,), the table frame's origin in camera coordinates,
            metres.
        fit_rms: Root-mean-square distance (metres) of the points the plane
            was fitted to (those kept by the robust fit) from the plane, or
            None when the frame was not fitted.

    Raises:
        ValueError: Shapes are wrong, values are not finite, or ``rotation``
            is not a rotation (to 1e-6).
    """

    rotation: np.ndarray
    origin: np.ndarray
    fit_rms: float | None = None

    def __post_init__(self) -> None:
        rotation = _frozen(self.rotation, (3, 3))
        origin = _frozen(self.origin, (3,))
        if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) or np.linalg.det(rotation) < 0:
            raise ValueError("rotation must be orthonormal with determinant +1")
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "origin", origin)

    @property
    def normal(self) -> np.ndarray:
        """The table's upward unit normal (table z) in camera coordinates, shape (3,)."""
        return self.rotation[:, 2].copy()

    def to_table(self, points: np.ndarray) -> np.ndarray:
        """Camera coordinates to table coordinates.

        Args:
            points: Shape (..., 3), metres, camera frame.

        Returns:
            Shape (..., 3), metres, table frame.
        """
        return (np.asarray(points, dtype=np.float64) - self.origin) @ self.rotation

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """Table coordinates to camera coordinates (the inverse of `to_table`).

        Args:
            points: Shape (..., 3), metres, table frame.

        Returns:
            Shape (..., 3), metres, camera frame.
        """
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.origin

    def describe(self) -> str:
        """One sentence stating the transform with its numbers (for data cards)."""
        axes = self.rotation.T
        x, y, z = (", ".join(f"{v:+.3f}" for v in axis) for axis in axes)
        tilt = ", ".join(f"{_angle_deg(self.rotation[:, 2], e):.1f}°" for e in np.eye(3))
        origin = ", ".join(f"{v:+.3f}" for v in self.origin)
        fit = ""
        if self.fit_rms is not None:
            fit = f"; the fitted points lie {100 * self.fit_rms:.1f} cm (RMS) from the plane"
        return (
            f"Table frame (metres): origin at camera ({origin}); "
            f"x = camera ({x}), y = camera ({y}), z (table normal, up) = camera ({z}), "
            f"at {tilt} from the camera's x, y, z axes{fit}."
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TableFrame):
            return NotImplemented
        return (
            np.array_equal(self.rotation, other.rotation)
            and np.array_equal(self.origin, other.origin)
            and self.fit_rms == other.fit_rms
        )


def _fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust least-squares plane: SVD fit, drop > 3 robust sigmas, refit.

    Returns:
        A point on the plane (the kept points' centroid), the unit normal
        (sign arbitrary), and the mask of kept points.
    """
    keep = np.ones(len(points), dtype=bool)
    for _ in range(_TRIM_ROUNDS):
        centroid = points[keep].mean(axis=0)
        normal = np.linalg.svd(points[keep] - centroid, full_matrices=False)[2][-1]
        residuals = (points - centroid) @ normal
        kept = residuals[keep]
        sigma = 1.4826 * np.median(np.abs(kept - np.median(kept)))
        new_keep = np.abs(residuals) <= max(_TRIM_SIGMAS * sigma, _TRIM_FLOOR)
        if np.array_equal(new_keep, keep) or new_keep.sum() < 3:
            break
        keep = new_keep
    centroid = points[keep].mean(axis=0)
    normal = np.linalg.svd(points[keep] - centroid, full_matrices=False)[2][-1]
    return centroid, normal, keep


def fit_table_frame(dataset: TrajectoryDataset, split: str | None = "train") -> TableFrame:
    """Fit the table plane to a 3-D reaching dataset and build the table frame.

    The plane is fitted by least squares (SVD) to the first and last sample
    of every reach of ``split``, robustly: points more than 3 robust
    standard deviations (1.4826 × median absolute deviation, at least 5 mm)
    from the plane are dropped and the plane refitted, up to 5 times. The
    axes and origin are as in the module docstring: z the normal toward the
    side holding most samples, x the camera's x axis projected onto the
    plane (the camera's z axis when x is within 1° of the normal), origin
    the mean start point projected onto the plane. The result is
    deterministic.

    Args:
        dataset: 3-D trajectories in a camera frame, metres.
        split: The split whose reaches are fitted to (``"train"`` by
            default, so held-out reaches inform nothing; ``"all"`` or None
            for all).

    Returns:
        The table frame, with ``fit_rms`` set.

    Raises:
        ValueError: The dataset is not 3-D, or the split has fewer than 2
            reaches.
        ConfigError: ``split`` is not a split name.
    """
    if dataset.dim != 3:
        raise ValueError(f"dataset {dataset.name!r} is {dataset.dim}-D; a table frame needs 3-D positions")
    reaches = dataset.split(split)
    if len(reaches) < 2:
        raise ValueError(f"dataset {dataset.name!r}: {len(reaches)} reaches in split {split!r} (at least 2 needed)")
    starts = np.stack([t.positions[0] for t in reaches])
    ends = np.stack([t.positions[-1] for t in reaches])
    centroid, normal, keep = _fit_plane(np.concatenate([starts, ends]))
    samples = np.concatenate([t.positions for t in reaches])
    if np.median((samples - centroid) @ normal) < 0:
        normal = -normal
    x_axis = np.eye(3)[0] - normal[0] * normal
    if np.linalg.norm(x_axis) < np.sin(np.radians(1.0)):
        x_axis = np.eye(3)[2] - normal[2] * normal
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(normal, x_axis)
    rest = starts.mean(axis=0)
    origin = rest - np.dot(rest - centroid, normal) * normal
    points = np.concatenate([starts, ends])[keep]
    fit_rms = float(np.sqrt(np.mean(((points - centroid) @ normal) ** 2)))
    return TableFrame(np.stack([x_axis, y_axis, normal], axis=1), origin, fit_rms)


def to_table_frame(dataset: TrajectoryDataset, frame: TableFrame | None = None) -> TrajectoryDataset:
    """A 3-D dataset with every position and goal in the table frame.

    Args:
        dataset: 3-D trajectories in a camera frame, metres.
        frame: The transform; None fits it with `fit_table_frame` (on the
            training split).

    Returns:
        A dataset with the same name, source, trajectory ids, times, goals'
        ids, groups and test groups; positions and goals in the table frame;
        ``frame`` the original frame's description followed by
        `TableFrame.describe`.

    Raises:
        ValueError: The dataset is not 3-D (or, when fitting, has too few
            reaches).
    """
    if dataset.dim != 3:
        raise ValueError(f"dataset {dataset.name!r} is {dataset.dim}-D; a table frame needs 3-D positions")
    if frame is None:
        frame = fit_table_frame(dataset)
    trajectories = tuple(
        Trajectory(id=t.id, t=t.t, positions=frame.to_table(t.positions), goal=t.goal, group=t.group) for t in dataset
    )
    goals = {goal: frame.to_table(position) for goal, position in dataset.goals.items()}
    description = f"table frame (x, y on the table, z up, metres) of: {dataset.frame}. {frame.describe()}"
    return TrajectoryDataset(
        name=dataset.name,
        trajectories=trajectories,
        goals=goals,
        frame=description,
        source=dataset.source,
        test_groups=dataset.test_groups,
    )
