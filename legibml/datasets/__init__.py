"""Recorded human motion: loaders that turn recordings into one validated form.

Every dataset becomes a `TrajectoryDataset` of `Trajectory` objects (times in
seconds, positions in metres, a known goal, a group for splits), and can be
written to and read from the canonical trajectory CSV.
"""

from legibml.datasets.canonical import read_canonical, read_goals, write_canonical
from legibml.datasets.kinect import load_kinect
from legibml.datasets.registry import (
    DATASET_NAMES,
    FORMATS,
    load_dataset,
    load_recordings,
    shared_datasets_dir,
    shipped_datasets_dir,
)
from legibml.datasets.table_frame import TableFrame, fit_table_frame, to_table_frame
from legibml.datasets.thor_magni import load_thor_magni
from legibml.datasets.trajectory import SPLITS, Trajectory, TrajectoryDataset

__all__ = [
    "DATASET_NAMES",
    "FORMATS",
    "SPLITS",
    "TableFrame",
    "Trajectory",
    "TrajectoryDataset",
    "fit_table_frame",
    "load_dataset",
    "load_kinect",
    "load_recordings",
    "load_thor_magni",
    "read_canonical",
    "read_goals",
    "shared_datasets_dir",
    "shipped_datasets_dir",
    "to_table_frame",
    "write_canonical",
]
