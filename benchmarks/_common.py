"""Helpers shared by the benchmark scripts: timing, random valid layouts and timed search configs."""

from __future__ import annotations

import platform
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from legibml.errors import ConfigError
from legibml.scene import Scene
from legibml.search import SearchConfig, run_search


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
    m, k = len(scene.item_ids), len(scene.spec.barriers)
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


def model_argument(name: str) -> str:
    """A ``--model`` argument as a search config takes it: ``.pt`` paths made absolute (from the working folder).

    A config resolves relative model paths against its own folder, not the folder the benchmark runs from.
    """
    return str(Path(name).resolve()) if name.endswith(".pt") else name


def timed_config(base: SearchConfig, seconds: float, *, model: str, seed: int, algorithm: str | None = None,
                 layout: Mapping[str, object] | None = None) -> SearchConfig:
    """``base`` with a wall-clock budget of ``seconds`` (no iteration limit), a human model and a seed.

    Args:
        base: The loaded search config.
        seconds: Wall-clock budget of the search, seconds.
        model: ``"shortest-path"`` or an absolute ``.pt`` path.
        seed: The search's seed.
        algorithm: Replaces ``[algorithm] name``; ``None`` keeps the config's.
        layout: ``[layout]`` fields to replace (``barriers``, ``move_items``, …).
    """
    update: dict[str, object] = {
        "model": model,
        "seed": seed,
        "budget": base.budget.model_copy(update={"iterations": None, "seconds": seconds}),
    }
    if algorithm is not None:
        update["algorithm"] = base.algorithm.model_copy(update={"name": algorithm})
    if layout is not None:
        update["layout"] = base.layout.model_copy(update=dict(layout))
    return base.model_copy(update=update)


def warm_up(path: Path, base: SearchConfig, folder: Path, algorithms: Sequence[str]) -> None:
    """One untimed iteration of each algorithm: pyribs compiles parts of its emitters on first use (numba).

    Args:
        path: The search config file.
        base: Its loaded config (its own model is used).
        folder: Where the throw-away outputs go.
        algorithms: Algorithm names to warm up.
    """
    for name in algorithms:
        warm = base.model_copy(update={"algorithm": base.algorithm.model_copy(update={"name": name}),
                                       "budget": base.budget.model_copy(update={"iterations": 1})})
        run_search(path, output=folder / f"warm-{name}", progress=False, config=warm, log=lambda _: None)
