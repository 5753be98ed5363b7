"""Known datasets by name: default places, overrides and bad names."""

from __future__ import annotations

from pathlib import Path

import pytest

from legibml.datasets import DATASET_NAMES, load_dataset, shared_datasets_dir, shipped_datasets_dir
from legibml.datasets.kinect import TAKE_ACTIONS
from legibml.datasets.registry import SHARED_DATASETS_ENV
from legibml.resources import SOURCE_ROOT as REPOSITORY_ROOT
from legibml.errors import ConfigError


def _write_kinect(path: Path) -> Path:
    rows = ["split,segment,action,sample,x,y,z"]
    for k, action in enumerate(TAKE_ACTIONS):
        for split in ("train", "valid"):
            rows += [f"{split},{split}-{k},{action},{i},{10.0 * k * i},0,70" for i in range(3)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")
    return path


def test_default_places_are_relative_to_the_repository(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(SHARED_DATASETS_ENV, raising=False)
    assert (REPOSITORY_ROOT / "pyproject.toml").is_file()
    assert shared_datasets_dir() == REPOSITORY_ROOT.parent / "shared" / "datasets"
    assert shipped_datasets_dir() == REPOSITORY_ROOT / "datasets"
    assert DATASET_NAMES == ("thor-magni", "kinect")


def test_environment_variable_overrides_the_shared_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _write_kinect(tmp_path / "kinect-reaching" / "actor_a.csv")
    monkeypatch.setenv(SHARED_DATASETS_ENV, str(tmp_path))
    assert shared_datasets_dir() == tmp_path
    dataset = load_dataset("kinect")
    assert (len(dataset), len(dataset.split("train")), len(dataset.split("test"))) == (12, 6, 6)
    assert load_dataset("kinect", "test") == dataset.split("test")


def test_kinect_root_may_be_the_file_or_its_folder(tmp_path: Path) -> None:
    path = _write_kinect(tmp_path / "data" / "actor_a.csv")
    assert load_dataset("kinect", root=path) == load_dataset("kinect", root=path.parent)


def test_missing_kinect_data_say_where_to_look(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(SHARED_DATASETS_ENV, str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"not shipped with legibml.*LEGIBML_SHARED_DATASETS"):
        load_dataset("kinect")


def test_thor_magni_root_override() -> None:
    source = shared_datasets_dir() / "thor-magni"
    if not source.is_dir():
        pytest.skip(f"{source} is absent")
    assert load_dataset("thor-magni", "train", root=source) == load_dataset("thor-magni", "train")


def test_unknown_names() -> None:
    with pytest.raises(ConfigError, match=r"name: unknown dataset 'thor' \(expected one of 'thor-magni', 'kinect'\)"):
        load_dataset("thor")
    with pytest.raises(ConfigError, match=r"split: unknown split 'valid'"):
        load_dataset("thor-magni", "valid")
