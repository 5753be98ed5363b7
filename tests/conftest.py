"""Shared fixtures: shipped scenes and small random scenes."""

from __future__ import annotations

from pathlib import Path

import pytest

from legibml.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "search" / "scenes"


@pytest.fixture(scope="session")
def tabletop() -> Scene:
    """The shipped tabletop baseline scene."""
    return Scene.from_file(SCENES / "tabletop.toml")


@pytest.fixture(scope="session")
def tabletop_barriers() -> Scene:
    """The shipped tabletop scene with two barriers."""
    return Scene.from_file(SCENES / "tabletop-barriers.toml")


@pytest.fixture(scope="session")
def warehouse() -> Scene:
    """The shipped warehouse scene."""
    return Scene.from_file(SCENES / "warehouse.toml")
