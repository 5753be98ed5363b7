"""Shared fixtures: shipped scenes and small random scenes."""

from __future__ import annotations

import signal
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


def pytest_configure(config: pytest.Config) -> None:
    """Let the tests' subprocesses receive Ctrl-C: a process started in the background by a shell without job
    control inherits SIGINT ignored, and so would every command a test interrupts."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
