"""Helpers shared by the benchmark scripts: timing and random valid layouts."""

from __future__ import annotations

import platform
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from legibml.errors import ConfigError
from legibml.scene import Scene


def median_seconds(fn: Callable[[], object], repeats: int = 5, warmup: int = 1) -> float:
    """Median wall-clock seconds of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def random_layouts(scene: Scene, count: int, rng: np.random.Generator, margin: float = 0.06) -> list[Scene]:
    """``count`` valid layouts of ``scene``: items and barriers moved uniformly at random.

    Items land in the workspace shrunk by ``margin``; barriers anywhere with
    any angle; invalid draws (overlaps, unreachable goals) are redrawn.
    """
    (x0, y0), (x1, y1) = scene.bounds
    m, k = len(scene.item_ids), len(scene.spec.virtual_obstacles)
    out: list[Scene] = []
    while len(out) < count:
        try:
            out.append(scene.with_layout(
                item_positions=rng.uniform([x0 + margin, y0 + 3 * margin], [x1 - margin, y1 - margin], (m, 2)),
                barrier_centers=rng.uniform([x0 + margin, y0 + margin], [x1 - margin, y1 - margin], (k, 2)),
                barrier_angles=rng.uniform(-90, 90, k),
            ))
        except ConfigError:
            continue
    return out


def machine() -> str:
    """A one-line description of this machine."""
    return (f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, "
            f"Python {platform.python_version()}, torch {torch.__version__}")
