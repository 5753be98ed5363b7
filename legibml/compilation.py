"""Compiling the package's loops ahead of their first use: ``legibml compile``.

numba compiles each loop the first time a process calls it and keeps the
machine code in its cache (:mod:`legibml.compiled`); on 2 cores the loops a
search and the predictor use take minutes to compile. :func:`compile_all`
runs each of :data:`WORKLOADS` (the shipped search jobs, predictors, ``score``
and ``evaluate`` on their defaults, computing one layout, a few
observations or a dataset's walks each, writing nothing)
in a pool of processes, so that the cache is full before a first search,
``legibml predict`` or test run. Workloads that share a loop compile it
once when they run one after the other in a process, and load it from the
cache when another process saved it first.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from legibml import compiled
from legibml.resources import shipped


@dataclasses.dataclass(frozen=True)
class Workload:
    """One user path to compile: what it stands for, and its function (run in a worker process)."""

    name: str
    run: Callable[[], None]


@dataclasses.dataclass(frozen=True)
class WorkloadTime:
    """How one workload went.

    Attributes:
        name: The workload's name.
        seconds: Its wall time in its worker, compiling and running.
        compiled: How many legibml loops (signatures) it compiled; 0 when the cache held them all.
    """

    name: str
    seconds: float
    compiled: int


def _search(config: str, model: str | None = None) -> Callable[[], None]:
    def run() -> None:
        from legibml.search.job import warm_up_search

        warm_up_search(shipped("search", config), model)

    return run


def _predictor(model: str, scene: str) -> Callable[[], None]:
    def run() -> None:
        from legibml.predictor import GoalPredictor

        path = model if model == "shortest-path" else shipped("models", model)
        predictor = GoalPredictor.load(path, shipped("search", "scenes", scene))
        start = np.zeros(predictor.dim)
        start[:2] = predictor.scene.start[0].numpy()  # on the table (the reaching model's height 0)
        goal = predictor.goal_points[predictor.goal_ids.index(predictor.goals[0])].numpy()
        predictor.reset(start, 0.0)
        for step in range(1, 11):  # a straight reach to the first goal, at 10 Hz
            predictor.update(0.1 * step, start + (goal - start) * step / 10)
        predictor.learn(predictor.goals[0])

    return run


def _score() -> None:
    from legibml.legibility import score_scene
    from legibml.scene import Scene

    scene = Scene.from_file(shipped("search", "scenes", "tabletop-barriers.toml"))
    for model in (None, "shortest-path"):  # the scene's learned reaching model, and the shortest path
        for objective in ("exact", "expected"):
            score_scene(scene, model, objective=objective, draws=4)


def _evaluate() -> None:
    from legibml.comparison import compare_models
    from legibml.datasets import load_dataset

    dataset = load_dataset("thor-magni", split="test")
    compare_models(dataset, ["shortest-path", str(shipped("models", "walking.pt"))], [0.1, 0.2], resamples=0)


#: The user paths :func:`compile_all` compiles, in the order the pool takes them: the two that compile the
#: learned model's optimiser first (each on its own core), then those that find most of their loops cached.
WORKLOADS: tuple[Workload, ...] = (
    Workload("tabletop search, reaching model", _search("tabletop.toml")),
    Workload("predictor, reaching model, tabletop", _predictor("reaching.pt", "tabletop.toml")),
    Workload("warehouse search, walking model", _search("warehouse.toml")),
    Workload("predictor, walking model, warehouse", _predictor("walking.pt", "warehouse.toml")),
    Workload("score, exact and expected", _score),
    Workload("evaluate, walking model", _evaluate),
    Workload("tabletop search, shortest path", _search("tabletop.toml", "shortest-path")),
    Workload("warehouse search, shortest path", _search("warehouse.toml", "shortest-path")),
    Workload("predictor, shortest path, tabletop", _predictor("shortest-path", "tabletop.toml")),
)


def _ignore_interrupts() -> None:
    """A worker's start: Ctrl-C is the parent's to handle (it ends the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run(index: int) -> tuple[int, WorkloadTime]:
    """Run :data:`WORKLOADS` ``[index]`` in this (worker) process, one torch thread, quietly."""
    import torch

    from legibml.human.visibility import use_torch_threads

    torch.set_num_threads(1)
    use_torch_threads()
    compiled.quiet()
    before = compiled.compile_count()
    started = time.perf_counter()
    WORKLOADS[index].run()
    return index, WorkloadTime(WORKLOADS[index].name, time.perf_counter() - started,
                               compiled.compile_count() - before)


def default_processes() -> int:
    """Worker processes of :func:`compile_all` by default: one per core, at most one per workload."""
    return min(os.cpu_count() or 1, len(WORKLOADS))


def compile_all(processes: int | None = None, progress: bool = True) -> list[WorkloadTime]:
    """Compile the loops of every workload, in ``processes`` worker processes.

    Args:
        processes: Worker processes (default: the machine's cores, at most the workloads').
        progress: Show a progress bar over the workloads.

    Returns:
        Each workload's time, in :data:`WORKLOADS`' order.

    Raises:
        ValueError: ``processes`` is not positive.
        KeyboardInterrupt: Ctrl-C, once the workers are ended (what they compiled so far stays cached).
    """
    from tqdm import tqdm

    count = default_processes() if processes is None else processes
    if count < 1:
        raise ValueError(f"processes must be positive, got {count}")
    results: dict[int, WorkloadTime] = {}
    context = multiprocessing.get_context("spawn")  # a fresh interpreter: no threads of this one carried over
    pool = context.Pool(count, initializer=_ignore_interrupts)
    try:
        with tqdm(total=len(WORKLOADS), desc="compile", unit="path", disable=not progress) as bar:

            def show_running() -> None:  # the pool takes the workloads in order: the first `count` not done
                running = [w.name for i, w in enumerate(WORKLOADS) if i not in results][:count]
                bar.set_postfix_str("; ".join(running))

            show_running()
            for index, result in pool.imap_unordered(_run, range(len(WORKLOADS))):
                results[index] = result
                show_running()
                bar.update()
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return [results[i] for i in range(len(WORKLOADS))]


def cache_folders() -> list[Path]:
    """Where the compiled loops are cached: ``$NUMBA_CACHE_DIR``, or each package folder's ``__pycache__``."""
    import numba

    if numba.config.CACHE_DIR:
        return [Path(numba.config.CACHE_DIR)]
    root = Path(__file__).resolve().parent
    return sorted({(root / name).parent / "__pycache__" for name in compiled.SOURCES})


__all__ = ["WORKLOADS", "Workload", "WorkloadTime", "cache_folders", "compile_all", "default_processes"]
