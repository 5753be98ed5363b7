"""Recorded goal-directed trajectories and datasets of them, in one in-memory form."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from legibml.errors import ConfigError

SPLITS = ("all", "train", "test")
"""Names accepted by `TrajectoryDataset.split`."""


def _frozen_array(values: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    array: np.ndarray = np.array(values, dtype=dtype, copy=True)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One recorded motion toward a known goal.

    Arrays are copied and made read-only on construction. Two trajectories
    are equal when all fields are equal, arrays element by element.

    Attributes:
        id: Identifier, unique within its dataset.
        t: Sample times, shape (n,), seconds, strictly increasing, n >= 2.
        positions: Sampled positions, shape (n, d), metres, d = 2 (walking,
            planar) or 3 (reaching).
        goal: Id of the goal the motion ends at (a key of the dataset's
            ``goals``).
        group: The recording unit that splits keep together (a subject, a
            helmet, a recording): no group is in both a train and a test
            split.

    Raises:
        ValueError: Shapes, finiteness or time order are wrong.
    """

    id: str
    t: np.ndarray
    positions: np.ndarray
    goal: str
    group: str

    def __post_init__(self) -> None:
        t = _frozen_array(self.t)
        positions = _frozen_array(self.positions)
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"trajectory {self.id!r}: t must have shape (n,) with n >= 2, got {t.shape}")
        if positions.shape not in ((t.size, 2), (t.size, 3)):
            raise ValueError(
                f"trajectory {self.id!r}: positions must have shape ({t.size}, 2) or ({t.size}, 3), "
                f"got {positions.shape}"
            )
        if not (np.isfinite(t).all() and np.isfinite(positions).all()):
            raise ValueError(f"trajectory {self.id!r}: t and positions must be finite")
        if not (np.diff(t) > 0).all():
            raise ValueError(f"trajectory {self.id!r}: t must be strictly increasing")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "positions", positions)

    @property
    def dim(self) -> int:
        """Number of spatial dimensions d (2 or 3)."""
        return int(self.positions.shape[1])

    @property
    def path_length(self) -> float:
        """Length of the polyline through the samples, metres."""
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def __len__(self) -> int:
        """Number of samples n."""
        return int(self.t.size)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Trajectory):
            return NotImplemented
        return (
            (self.id, self.goal, self.group) == (other.id, other.goal, other.group)
            and np.array_equal(self.t, other.t)
            and np.array_equal(self.positions, other.positions)
        )


@dataclass(frozen=True, eq=False)
class TrajectoryDataset:
    """Trajectories toward a fixed set of goals, with a deterministic split.

    Two datasets are equal when name, frame, test groups, goals and
    trajectories are equal; ``source`` (where they were read from) is not
    compared.

    Attributes:
        name: Dataset name, e.g. ``"thor-magni"``.
        trajectories: The trajectories, in a fixed order.
        goals: Goal id to goal position, shape (d,), metres. Read-only; its
            order is the order of `goal_ids`.
        frame: Description of the coordinate frame of all positions.
        source: Where the data were read from (a path or a description).
        test_groups: Groups held out as the ``"test"`` split; every other
            group is ``"train"``.

    Raises:
        ValueError: Ids repeat, a trajectory's goal is not in ``goals``,
            there are no goals, or dimensions differ.
    """

    name: str
    trajectories: tuple[Trajectory, ...]
    goals: Mapping[str, np.ndarray]
    frame: str
    source: str
    test_groups: frozenset[str] = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        trajectories = tuple(self.trajectories)
        goals = {str(g): _frozen_array(p) for g, p in self.goals.items()}
        if not goals:
            raise ValueError(f"dataset {self.name!r}: no goals")
        dims = {p.shape for p in goals.values()}
        if len(dims) != 1 or next(iter(dims)) not in ((2,), (3,)):
            raise ValueError(f"dataset {self.name!r}: goals must all have shape (2,) or all (3,), got {dims}")
        dim = next(iter(dims))[0]
        seen: set[str] = set()
        for trajectory in trajectories:
            if trajectory.id in seen:
                raise ValueError(f"dataset {self.name!r}: trajectory id {trajectory.id!r} repeats")
            seen.add(trajectory.id)
            if trajectory.goal not in goals:
                raise ValueError(
                    f"dataset {self.name!r}: trajectory {trajectory.id!r} has unknown goal {trajectory.goal!r}"
                )
            if trajectory.dim != dim:
                raise ValueError(
                    f"dataset {self.name!r}: trajectory {trajectory.id!r} is {trajectory.dim}-D, goals are {dim}-D"
                )
        object.__setattr__(self, "trajectories", trajectories)
        object.__setattr__(self, "goals", MappingProxyType(goals))
        object.__setattr__(self, "test_groups", frozenset(self.test_groups))

    @property
    def dim(self) -> int:
        """Number of spatial dimensions d (2 or 3)."""
        return int(next(iter(self.goals.values())).size)

    @property
    def goal_ids(self) -> tuple[str, ...]:
        """The goal ids, in the order of ``goals``."""
        return tuple(self.goals)

    def goal_positions(self) -> np.ndarray:
        """All goal positions, shape (n_goals, d), metres, in `goal_ids` order."""
        return np.stack(list(self.goals.values()))

    def split(self, name: str | None) -> TrajectoryDataset:
        """The trajectories of one split, in their original order.

        Args:
            name: ``"test"`` (groups in ``test_groups``), ``"train"`` (the
                other groups), or ``"all"`` / None (everything).

        Returns:
            A dataset with the same name, goals, frame, source and test
            groups, holding only that split's trajectories.

        Raises:
            ConfigError: ``name`` is not a split name.
        """
        if name is None or name == "all":
            return self
        if name not in SPLITS:
            expected = ", ".join(repr(s) for s in SPLITS)
            raise ConfigError(f"<dataset {self.name}>", "split", f"unknown split {name!r} (expected one of {expected})")
        held_out = name == "test"
        kept = tuple(t for t in self.trajectories if (t.group in self.test_groups) == held_out)
        return TrajectoryDataset(self.name, kept, self.goals, self.frame, self.source, self.test_groups)

    def __len__(self) -> int:
        """Number of trajectories."""
        return len(self.trajectories)

    def __iter__(self) -> Iterator[Trajectory]:
        """Iterate over the trajectories."""
        return iter(self.trajectories)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TrajectoryDataset):
            return NotImplemented
        return (
            (self.name, self.frame, self.test_groups) == (other.name, other.frame, other.test_groups)
            and self.goal_ids == other.goal_ids
            and all(np.array_equal(self.goals[g], other.goals[g]) for g in self.goal_ids)
            and self.trajectories == other.trajectories
        )
