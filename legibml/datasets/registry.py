"""The known datasets by name, and where their files are found.

* ``"thor-magni"``: shipped with the repository in ``datasets/thor-magni/``.
* ``"kinect"``: not shipped (no licence); read from
  ``kinect-reaching/actor_a.csv`` in the shared datasets folder, or from an
  explicit path.

The shared datasets folder is the one named by the environment variable
``LEGIBML_SHARED_DATASETS`` or, by default, ``shared/datasets`` beside the
repository's folder.
"""

from __future__ import annotations

import os
from pathlib import Path

from legibml.datasets.canonical import read_canonical, read_goals
from legibml.datasets.kinect import load_kinect
from legibml.datasets.thor_magni import load_thor_magni, recording_day
from legibml.datasets.trajectory import TrajectoryDataset
from legibml.errors import ConfigError
from legibml.resources import SOURCE_ROOT, in_source_tree, shipped_root

DATASET_NAMES = ("thor-magni", "kinect")
"""Names accepted by `load_dataset`."""

FORMATS = ("canonical", "thor-magni", "kinect")
"""Recording formats accepted by `load_recordings`."""

SHARED_DATASETS_ENV = "LEGIBML_SHARED_DATASETS"
"""Environment variable that overrides `shared_datasets_dir`."""


KINECT_FILE = Path("kinect-reaching") / "actor_a.csv"
"""The Kinect file inside the shared datasets folder."""


def shared_datasets_dir() -> Path:
    """The shared datasets folder (data that may not be shipped).

    Returns:
        ``$LEGIBML_SHARED_DATASETS`` if set; else, in a source checkout,
        ``shared/datasets`` beside the repository's folder, and for an
        installed package ``shared/datasets`` in the working folder. The
        folder need not exist.
    """
    override = os.environ.get(SHARED_DATASETS_ENV)
    if override:
        return Path(override)
    return (SOURCE_ROOT.parent if in_source_tree() else Path.cwd()) / "shared" / "datasets"


def shipped_datasets_dir() -> Path:
    """The ``datasets/`` folder shipped with legibml (:func:`legibml.resources.shipped_root`)."""
    return shipped_root() / "datasets"


def load_dataset(name: str, split: str | None = None, root: str | Path | None = None) -> TrajectoryDataset:
    """Load a known dataset, or one split of it.

    Splits are deterministic and disjoint by group: THÖR-MAGNI holds out the
    helmets in `legibml.datasets.thor_magni.HELD_OUT_HELMETS`; Kinect holds
    out its own ``valid`` split.

    Args:
        name: ``"thor-magni"`` or ``"kinect"``.
        split: ``"train"``, ``"test"``, or ``"all"`` / None for everything.
        root: Where the files are instead of the default place: for
            ``"thor-magni"`` a folder holding ``Scenario_5.csv`` and
            ``goals_positions.csv``; for ``"kinect"`` the ``actor_a.csv``
            file or a folder holding it.

    Returns:
        The dataset, or its split.

    Raises:
        ConfigError: Unknown dataset or split name, or invalid data.
        FileNotFoundError: The data are not where they are looked for.
    """
    if name == "thor-magni":
        dataset = load_thor_magni(shipped_datasets_dir() / "thor-magni" if root is None else Path(root))
    elif name == "kinect":
        path = shared_datasets_dir() / KINECT_FILE if root is None else Path(root)
        if path.is_dir():
            path = path / KINECT_FILE.name
        if not path.is_file():
            raise FileNotFoundError(
                f"{path}: Kinect reaching data not found. They are not shipped with legibml (no licence): "
                "see datasets/README.md for where to get them, then pass the path of actor_a.csv "
                f"or set {SHARED_DATASETS_ENV} to the folder that holds {KINECT_FILE.as_posix()}"
            )
        dataset = load_kinect(path)
    else:
        expected = ", ".join(repr(n) for n in DATASET_NAMES)
        raise ConfigError("<load_dataset>", "name", f"unknown dataset {name!r} (expected one of {expected})")
    return dataset.split(split)


def load_recordings(
    trajectories: str | Path, format: str = "canonical", goals: str | Path | None = None
) -> tuple[TrajectoryDataset, str]:
    """Read recordings in any supported format, with the loaders' conversions.

    Another recording in the format of a shipped dataset (another actor's
    Kinect file, another THÖR-MAGNI scenario) is read with the same units,
    frame and segmentation as that dataset.

    Args:
        trajectories: The recordings file.
        format: ``"canonical"`` (``trajectory_id,t,x,y[,z],goal``; needs
            ``goals``), ``"thor-magni"`` (``Scenario_5.csv`` columns; goals
            default to ``goals_positions.csv`` beside it) or ``"kinect"``
            (``actor_a.csv`` columns; goals default to the mean end points of
            its training reaches).
        goals: A goals file: canonical ``goal,x,y[,z]`` for the canonical
            and Kinect formats, ``goals_positions.csv`` format for THÖR-MAGNI.

    Returns:
        The dataset, and a sentence saying where its goal positions came from.

    Raises:
        ConfigError: Unknown format, a missing goals file for the canonical
            format, goals that do not cover the trajectories, or invalid data.
    """
    path = Path(trajectories)
    if format == "canonical":
        if goals is None:
            raise ConfigError(path, "goals", "the canonical format needs a goals file (goal,x,y[,z]); pass --goals")
        return read_canonical(path, goals), f"goal positions from {goals}"
    if format == "thor-magni":
        dataset = load_thor_magni(path, goals)
        where = goals if goals is not None else (path if path.is_dir() else path.parent) / "goals_positions.csv"
        return dataset, f"goal positions from {where} (day {recording_day(path)}, millimetres to metres)"
    if format == "kinect":
        dataset = load_kinect(path)
        if goals is None:
            return dataset, "goal positions derived from the data: the mean end point of each item's training reaches"
        points = read_goals(goals)
        missing = sorted(set(dataset.goal_ids) - set(points))
        if missing:
            raise ConfigError(goals, "goal", f"no position for goals {missing} (expected every Kinect item)")
        try:
            replaced = TrajectoryDataset(dataset.name, dataset.trajectories, {g: points[g] for g in dataset.goal_ids},
                                         dataset.frame, dataset.source, dataset.test_groups)
        except ValueError as exc:
            raise ConfigError(goals, "", str(exc)) from None
        return replaced, f"goal positions from {goals}"
    expected = ", ".join(repr(f) for f in FORMATS)
    raise ConfigError(path, "format", f"unknown format {format!r} (expected one of {expected})")
