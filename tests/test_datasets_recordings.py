"""load_recordings: any supported format read with the loaders' conversions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from legibml.datasets import load_dataset, load_recordings, shared_datasets_dir, shipped_datasets_dir, write_canonical
from legibml.errors import ConfigError

KINECT = shared_datasets_dir() / "kinect-reaching" / "actor_a.csv"


def test_thor_magni_file_equals_named_dataset() -> None:
    data, note = load_recordings(shipped_datasets_dir() / "thor-magni" / "Scenario_5.csv", "thor-magni")
    assert data == load_dataset("thor-magni")
    assert "goals_positions.csv" in note and "3009" in note


def test_canonical_round_trip_and_missing_goals(tmp_path: Path) -> None:
    data = load_dataset("thor-magni", split="test")
    write_canonical(data, tmp_path / "t.csv", tmp_path / "g.csv")
    again, _ = load_recordings(tmp_path / "t.csv", "canonical", tmp_path / "g.csv")
    assert [t.id for t in again] == [t.id for t in data]
    with pytest.raises(ConfigError, match=r"t.csv: goals: the canonical format needs a goals file"):
        load_recordings(tmp_path / "t.csv")


def test_unknown_format(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"x.csv: format: unknown format 'parquet'"):
        load_recordings(tmp_path / "x.csv", "parquet")


@pytest.mark.skipif(not KINECT.is_file(), reason="Kinect data not present (not shipped)")
def test_kinect_goals_derived_or_given(tmp_path: Path) -> None:
    data, note = load_recordings(KINECT, "kinect")
    assert "derived from the data" in note
    goals = tmp_path / "goals.csv"
    shifted = {g: p + 0.01 for g, p in data.goals.items()}
    goals.write_text("goal,x,y,z\n" + "".join(f"{g},{p[0]},{p[1]},{p[2]}\n" for g, p in shifted.items()))
    given, note = load_recordings(KINECT, "kinect", goals)
    assert note == f"goal positions from {goals}"
    np.testing.assert_allclose(given.goal_positions(), data.goal_positions() + 0.01)
    goals.write_text("goal,x,y,z\ncard,0,0,0\n")
    with pytest.raises(ConfigError, match=r"goals.csv: goal: no position for goals \['baymax-card'"):
        load_recordings(KINECT, "kinect", goals)
