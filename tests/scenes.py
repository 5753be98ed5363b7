"""Random valid scenes for tests (seeded)."""

from __future__ import annotations

from typing import Any

import numpy as np

from legibml.errors import ConfigError
from legibml.scene import Scene


def random_scene_dict(rng: np.random.Generator, m: int, barriers: int, precedence: list[list[str]],
                      start_mode: str = "fixed", clearance: float = 0.01) -> dict[str, Any]:
    """A random 1 m x 1 m scene dict with ``m`` items 't0'.. and some barriers (may be invalid)."""
    return {
        "workspace": {"bounds": [[0.0, 0.0], [1.0, 1.0]], "start": rng.uniform(0.05, 0.95, 2).tolist()},
        "items": [
            {"id": f"t{i}", "position": rng.uniform(0.05, 0.95, 2).tolist(), "size": [0.04, 0.04]} for i in range(m)
        ],
        "barriers": [
            {"center": rng.uniform(0.1, 0.9, 2).tolist(), "size": [0.25, 0.02], "angle": float(rng.uniform(-90, 90))}
            for _ in range(barriers)
        ],
        "task": {"subtasks": [f"t{i}" for i in range(m)], "precedence": precedence, "start_mode": start_mode},
        "legibility": {"beta": float(rng.uniform(2, 20)), "penalty": float(rng.uniform(0, 2)),
                       "fractions": sorted(rng.uniform(0.05, 1.0, 3).tolist())},
        "human": {"clearance": clearance},
    }


def random_scene(rng: np.random.Generator, m: int, barriers: int = 1, precedence: list[list[str]] | None = None,
                 start_mode: str = "fixed", clearance: float = 0.01) -> Scene:
    """A random valid scene: redraws until the geometry validates."""
    for _ in range(200):
        try:
            return Scene.from_dict(random_scene_dict(rng, m, barriers, precedence or [], start_mode, clearance))
        except ConfigError:
            continue
    raise RuntimeError("no valid random scene in 200 draws")
