"""The search job behind ``legibml search CONFIG``: run, report, write scenes and pictures.

Outputs in the output folder:

* ``archive.csv`` — every elite: cell index, objective, measures, solution;
* ``best.toml`` and ``elites/cell-<index>.toml`` — scene files that
  ``legibml score`` reads;
* ``heatmap.png`` — the archive (``ribs.visualize``);
* ``best.png`` — the best layout, its barriers and the model's paths;
* ``report.json`` — ``qd_score``, ``coverage``, ``best_objective``,
  ``baseline_objective`` (the scene's own layout under the same model),
  ``evaluations``, ``search_seconds`` (the budgeted search loop), ``wall_seconds``
  (the whole job) and the settings.

While it runs, the job writes ``checkpoint.pt`` atomically every
``checkpoint_every`` iterations and when it receives SIGINT or SIGTERM: the
record of every evaluation so far (tensors only, loaded with
``weights_only=True``). ``--resume`` replays that record through the same
seeded algorithm, which asks for the same layouts again and is told the
recorded results without evaluating them, so the resumed search reaches
exactly the state, and then the result, of an uninterrupted one. The
record's digest is no signature (anyone can recompute it), so a resume
checks the record's keys, shapes and dtypes, refuses a record whose layouts
are not those the search proposes, and once the replay is over evaluates
again every replayed layout that is then an elite (what the outputs report),
and a sample of the others, and refuses the checkpoint if one scores
otherwise than recorded.

With ``[distributed]`` enabled, each batch is evaluated on a Dask cluster
(:mod:`legibml.search.distributed`), which the job closes when it ends, is
interrupted or fails; replayed batches never reach the cluster.

With ``[layout] barriers_per_state`` the job searches a schedule
(:mod:`legibml.search.state_search`): the static phase writes the outputs above
to ``<output>/static/`` (and checkpoints there); the per-state phase (in the
search's process) writes ``best.toml`` (the static best's items and
barriers, and a ``[[schedule]]`` entry per searched state) and
``report.json`` (``best_objective``: the schedule's objective as ``legibml
score`` computes it, ``static_objective``, ``baseline_objective``,
``evaluations`` of both phases, and per state its ``done`` set,
``evaluations``, ``static_objective`` and ``objective``). Its checkpoint,
``checkpoint.pt``, is written after the static phase and after each
state's search; ``--resume`` skips what it holds (a state interrupted
mid-search is searched again, with its own seed, to the same result). Its
per-state objectives are taken as recorded; ``best_objective`` is scored
afresh from the written ``best.toml``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, closing, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
import torch
from ribs.archives import GridArchive
from tqdm import tqdm

from legibml.atomic import write_text_atomically
from legibml.checkpoint import config_digest, load_checkpoint, record_digest, save_checkpoint
from legibml.compiled import compiled_here
from legibml.configfile import relative_to
from legibml.errors import ConfigError
from legibml.human import HumanModel, HumanSetup, LearnedModel, resolve_human
from legibml.lock import FolderLock
from legibml.legibility import ScheduleObjective, TaskObjective
from legibml.scene import Scene, SceneBatch, done_names
from legibml.search.algorithms import GRADIENT_ALGORITHMS, Searcher
from legibml.search.config import DistributedSpec, SearchConfig, load_search_config
from legibml.search.encoding import LayoutEncoding
from legibml.search.measures import MEASURES
from legibml.search.problem import LayoutProblem, ReplayMismatch
from legibml.search.state_search import (
    StateResult,
    gap_share,
    schedule_scene,
    search_state,
    searched_states,
    state_evaluations,
    state_ceiling,
    state_seed,
    static_budget,
    static_terms,
    transplant,
)

if TYPE_CHECKING:
    from legibml.search.distributed import DaskEvaluator


@dataclass(frozen=True)
class SearchResult:
    """What a search produced.

    Attributes:
        report: The contents of ``report.json``.
        archive: The result archive; ``None`` for a schedule search
            (``barriers_per_state``), whose static phase's elites are in
            ``static/archive.csv``.
        output: The output folder.
    """

    report: dict[str, Any]
    archive: GridArchive | None
    output: Path


def _archive(config: SearchConfig, encoding: LayoutEncoding, floor: float, learning_rate: float,
             seed: int) -> GridArchive:
    spec = config.archive
    ranges = spec.ranges or [MEASURES[name].range_for(encoding) for name in spec.measures]
    return GridArchive(solution_dim=encoding.solution_dim, dims=list(spec.dims), ranges=[(lo, hi) for lo, hi in ranges],
                       learning_rate=learning_rate, threshold_min=floor, qd_score_offset=floor, seed=seed)


def _archives(config: SearchConfig, encoding: LayoutEncoding, floor: float) -> tuple[GridArchive, GridArchive | None]:
    """The job's archive, and CMA-MAEGA's annealed archive beside it (``None`` for the other algorithms)."""
    alg = config.algorithm
    train = (_archive(config, encoding, floor, alg.archive_learning_rate, config.seed) if alg.name == "cma-maega"
             else None)
    return _archive(config, encoding, floor, 1.0, config.seed), train


#: Version of the search checkpoint layout.
CHECKPOINT_FORMAT = 2

#: Version of the per-state phase's checkpoint layout.
SCHEDULE_CHECKPOINT_FORMAT = 1


class _Abort(KeyboardInterrupt):
    """A second SIGINT / SIGTERM: stop at once, inside the current iteration."""


class _Stop:
    """SIGINT / SIGTERM while a search runs.

    The first asks the search to checkpoint and stop after the current
    iteration (or state); a second raises :class:`_Abort` at once, and the
    search checkpoints what it has evaluated so far before it stops (a
    resume replays those evaluations and redoes the rest of that
    iteration).
    """

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _Stop:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: no handlers
                pass
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise _Abort()
        self.requested = True

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _evaluator(config: SearchConfig, config_path: Path,
               problem: LayoutProblem) -> AbstractContextManager[DaskEvaluator | None]:
    """The config's Dask evaluator for ``problem`` (closed on exit), or ``None`` to evaluate in process.

    Raises:
        ConfigError: ``distributed.scheduler_address`` cannot be reached.
    """
    spec = config.distributed
    if not spec.active:
        return nullcontext(None)
    # Imported here: `distributed` takes a while to import, and only these searches need it.
    from legibml.search.distributed import DaskEvaluator

    try:
        return DaskEvaluator(problem, spec.workers, spec.scheduler_address, spec.connect_timeout)
    except ConnectionError as exc:
        raise ConfigError(config_path, "distributed.scheduler_address", str(exc)) from None


def run_search(
    config_path: str | Path,
    output: str | Path | None = None,
    progress: bool = True,
    config: SearchConfig | None = None,
    log: Callable[[str], None] = print,
    resume: bool = False,
    overwrite: bool = False,
) -> SearchResult:
    """Run a search job and write its outputs.

    Args:
        config_path: The TOML config (relative paths in it are relative to it).
        output: Overrides the config's output folder.
        progress: Show a progress bar.
        config: An already loaded config (e.g. with a changed budget).
        log: Where stage messages go.
        resume: Continue from ``<output>/checkpoint.pt`` if it exists.
        overwrite: Start afresh even though ``<output>/checkpoint.pt`` exists
            (without it, and without ``resume``, that is an error).

    Raises:
        KeyboardInterrupt: After SIGINT / SIGTERM, once the checkpoint is
            written: after the current iteration, or at once on a second
            signal.
        ConfigError: A bad config, scene or model; an unreachable Dask
            scheduler; an output folder another job is writing into.
    """
    started = time.perf_counter()
    config_path = Path(config_path)
    config = load_search_config(config_path) if config is None else config
    out = Path(output) if output is not None else relative_to(config_path, config.output)
    search = _schedule_search if config.layout.barriers_per_state else _static_search
    return search(config_path, config, out, progress, log, resume, overwrite, started)


def _setup(config: SearchConfig, config_path: Path, log: Callable[[str], None]) -> tuple[Scene, HumanSetup, str]:
    """The config's scene, its human model's setup (logged) and the model's name as resolved."""
    scene = Scene.from_file(relative_to(config_path, config.scene))
    model_name = config.model
    if model_name.endswith(".pt"):
        model_name = str(relative_to(config_path, model_name))
    try:
        setup = resolve_human(scene, model_name)
    except ValueError as exc:
        raise ConfigError(config_path, "model", str(exc)) from None
    if config.model_iterations is not None and isinstance(setup.model, LearnedModel):
        setup.model.iterations = config.model_iterations  # (the shortest path has no optimiser: nothing to set)
    log(f"human model {setup.model.name}: {setup.describe()}"
        + (f", {setup.model.iterations} L-BFGS iterations" if isinstance(setup.model, LearnedModel) else ""))
    return scene, setup, model_name


def _digest(config: SearchConfig, scene: Scene, model_name: str) -> str:
    """The digest a checkpoint of this job carries: the config and the files it reads."""
    # Where batches are evaluated does not change the search: a checkpoint resumes on or off a cluster.
    read = [Path(scene.source)] + ([Path(model_name)] if model_name.endswith(".pt") else [])
    return config_digest(config.model_copy(update={"distributed": DistributedSpec()}), read)


def _static_search(config_path: Path, config: SearchConfig, out: Path, progress: bool, log: Callable[[str], None],
                   resume: bool, overwrite: bool, started: float) -> SearchResult:
    """The search over items and one barrier set (see :func:`run_search`; also a schedule's static phase).

    Its stages: the problem (:func:`_problem`), a cluster if the config asks
    for one, the output folder's lock, the checkpoint to resume
    (:func:`_resumed`), the loop (:func:`_loop`) and the outputs.
    """
    scene, setup, model_name = _setup(config, config_path, log)
    encoding, definition = _problem(config, config_path, scene, setup)
    alg = config.algorithm
    archive, train_archive = _archives(config, encoding, definition.floor)
    # The cluster first, then the output folder: a failed connection leaves nothing behind.
    with _evaluator(config, config_path, definition) as evaluator, FolderLock(out):
        ckpt = out / "checkpoint.pt"
        digest = _digest(config, scene, model_name)
        calls, replayed, before = _resumed(ckpt, digest, resume, overwrite, log, definition)
        problem = definition.running(calls, evaluator)
        with torch.no_grad():
            baseline = float(problem.objective(scene.to_batch(), setup.model)[0])
        if compiled_here() and evaluator is None:  # a cold cache: the rest compiles now, not under the progress bar
            _warm_up(definition, encoding, config.seed, jacobian=alg.name in GRADIENT_ALGORITHMS)
        searcher = Searcher(alg, problem, archive, encoding.encode(scene), config.seed, train_archive)
        iteration, searched = _loop(config, searcher, problem, archive, ckpt, digest, replayed, before, progress)
        report = _write_outputs(config, config_path, scene, setup, problem, archive, out, baseline, iteration,
                                searched, time.perf_counter() - started, log)
        ckpt.unlink(missing_ok=True)
    log(f"wrote {out} ({report['elites']} elites, best {report['best_objective']}, "
        f"baseline {report['baseline_objective']:.3f})")
    return SearchResult(report, archive, out)


#: Random layouts with every barrier shown that :func:`_warm_up` draws to find a feasible one.
WARM_UP_DRAWS = 64


def _warm_up(definition: LayoutProblem, encoding: LayoutEncoding, seed: int, jacobian: bool) -> None:
    """Evaluate one layout as the search does, unrecorded, so that what it compiles (the baseline's layout,
    without barriers, leaves some loops uncompiled) compiles before the progress bar starts.

    The layout is the first feasible one of :data:`WARM_UP_DRAWS` random layouts with every barrier shown
    (the first of them where none is), drawn with their own generator: the search is unchanged.
    """
    drawn = encoding.sample(WARM_UP_DRAWS, np.random.default_rng(seed), p_on=1.0)
    feasible = np.flatnonzero(encoding.feasible(drawn))
    row = int(feasible[0]) if len(feasible) else 0
    definition.compute(drawn[row:row + 1], jacobian)


def warm_up_search(config_path: str | Path, model: str | None = None) -> None:
    """Compile what a search of this job runs, writing nothing: the baseline's objective, one random layout
    with every barrier shown without and with the gradients (:func:`_warm_up`), and one iteration of the job's
    algorithm into a new archive (pyribs' archive compiles loops of its own, in numpy_groupies).

    Args:
        config_path: The job's TOML config.
        model: Another human model than the config's (``"shortest-path"``, a ``.pt``).

    Raises:
        ConfigError: A bad config, scene or model.
    """
    config_path = Path(config_path)
    config = load_search_config(config_path)
    if model is not None:
        config = config.model_copy(update={"model": model})
    scene, setup, _ = _setup(config, config_path, lambda _: None)
    encoding, definition = _problem(config, config_path, scene, setup)
    with torch.no_grad():
        definition.objective(scene.to_batch(), setup.model)
    for jacobian in (False, True):
        _warm_up(definition, encoding, config.seed, jacobian)
    archive, train = _archives(config, encoding, definition.floor)
    Searcher(config.algorithm, definition.running(), archive, encoding.encode(scene), config.seed, train).step()


def _problem(config: SearchConfig, config_path: Path, scene: Scene,
             setup: HumanSetup) -> tuple[LayoutEncoding, LayoutProblem]:
    """The layout encoding and the search problem of a static search.

    Raises:
        ConfigError: The layout leaves nothing to search.
    """
    layout, alg = config.layout, config.algorithm
    encoding = LayoutEncoding(scene, barriers=layout.barriers, barrier_size=layout.barrier_size,
                              move_items=layout.move_items)
    if encoding.solution_dim == 0:
        raise ConfigError(config_path, "layout", "nothing to search: no barrier slots (barriers = 0) and no items "
                          "to move (move_items = false, or no movable items in the scene)")
    problem = LayoutProblem(scene, setup.model, encoding, list(config.archive.measures), alg.temperature,
                            alg.constraint_weight, config.distributed.chunk_size, setup.beta, domain=layout.domain,
                            reach=layout.reach)
    return encoding, problem


#: Relative and absolute tolerance of a re-evaluated objective or measure against its record.
RECORD_TOLERANCE = (1e-6, 1e-9)

#: Replayed calls drawn at random (with the job's seed) whose piece a resume re-evaluates besides the elites'.
SPOT_CHECKS = 2


def _resumed(ckpt: Path, digest: str, resume: bool, overwrite: bool, log: Callable[[str], None],
             problem: LayoutProblem) -> tuple[list[dict[str, torch.Tensor]], int, float]:
    """The checkpoint to resume: its record of calls, iterations and seconds (nothing, 0, 0 without one).

    The record is checked for its shapes and types (:func:`_record_of`) and its digest; what the digest
    cannot vouch for (anyone can recompute it) is re-evaluated once replayed (:func:`_verify_replayed`).

    Raises:
        ConfigError: A checkpoint is there but neither ``resume`` nor
            ``overwrite`` was given; or it is of another job, malformed, or altered.
    """
    if not resume and ckpt.exists() and not overwrite:
        raise ConfigError(ckpt, "", "a checkpoint of an earlier run is here: resume it with --resume, or start "
                          "afresh with --overwrite")
    state = load_checkpoint(ckpt, "search", CHECKPOINT_FORMAT, digest, "search") if resume else None
    if state is None:
        return [], 0, 0.0
    calls, replayed, seconds = _record_of(ckpt, state, problem)
    if state.get("calls_digest") != record_digest(calls):
        raise ConfigError(ckpt, "calls", "cannot resume: the record of evaluations does not match its digest "
                          "(the file was altered or damaged)")
    log(f"resuming from {ckpt} after {replayed} iterations")
    return calls, replayed, seconds


def _record_of(ckpt: Path, state: dict[str, Any],
               problem: LayoutProblem) -> tuple[list[dict[str, torch.Tensor]], int, float]:
    """A checkpoint's calls, iterations and seconds, each call's tensors of the shapes and types it records.

    Raises:
        ConfigError: A key is missing or another, or a value of another type, shape or dtype (naming it).
    """
    def refuse(field: str, what: str) -> ConfigError:
        return ConfigError(ckpt, field, f"cannot resume: {what} (the file was altered or damaged)")

    iterations, seconds, calls = state.get("iterations"), state.get("seconds"), state.get("calls")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
        raise refuse("iterations", f"expected a count of iterations, got {type(iterations).__name__}")
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not 0 <= seconds < math.inf:
        raise refuse("seconds", f"expected the seconds searched, got {type(seconds).__name__}")
    if not isinstance(calls, list):
        raise refuse("calls", f"expected a list of calls, got {type(calls).__name__}")
    n, m = problem.encoding.solution_dim, len(problem.measures)
    for k, call in enumerate(calls):
        field = f"calls[{k}]"
        if not isinstance(call, dict):
            raise refuse(field, f"expected a call's tensors, got {type(call).__name__}")
        keys = set(call) - {"jacobian"}
        if keys != {"solutions", "objective", "measures", "feasible"}:
            raise refuse(field, f"expected solutions, objective, measures, feasible (and jacobian), got "
                         f"{', '.join(sorted(map(str, call))) or 'nothing'}")
        solutions = call["solutions"]
        rows = solutions.shape[0] if isinstance(solutions, torch.Tensor) and solutions.dim() == 2 else -1
        shapes = {"solutions": ((rows, n), torch.float64), "objective": ((rows,), torch.float64),
                  "measures": ((rows, m), torch.float64), "feasible": ((rows,), torch.bool),
                  "jacobian": ((rows, 1 + m, n), torch.float64)}
        for key, value in call.items():
            shape, dtype = shapes[key]
            if not isinstance(value, torch.Tensor) or tuple(value.shape) != shape or value.dtype != dtype:
                got = f"{tuple(value.shape)} {value.dtype}" if isinstance(value, torch.Tensor) else type(value).__name__
                raise refuse(f"{field}.{key}", f"expected a {shape} {dtype} tensor, got {got}")
        if not bool(torch.isfinite(call["objective"]).all()):
            raise refuse(f"{field}.objective", "expected finite objectives")
    return calls, iterations, float(seconds)


def _verify_replayed(ckpt: Path, problem: LayoutProblem, archive: GridArchive, count: int, seed: int) -> None:
    """Re-evaluate the replayed layouts that are elites of the archive once the replay is over, and a sample
    of the others; refuse a record that disagrees.

    What a resume reports comes from the archive's elites (their objectives, measures and cells), so every
    elite that a replayed call (the first ``count`` calls of ``problem.log``) brought is evaluated again,
    with the rest of its piece of ``chunk_size`` layouts (as the search evaluated it: equal pieces give
    equal results), and compared within :data:`RECORD_TOLERANCE`; so is one piece of each of
    :data:`SPOT_CHECKS` calls drawn with ``seed``. Another replayed layout reaches the outputs only through
    what the search proposed next, which the replay checks (:class:`~legibml.search.problem.ReplayMismatch`),
    or by its absence (a forged value that lost its cell). Recorded Jacobians are not re-evaluated.

    Raises:
        ConfigError: A re-evaluated objective, measure or feasibility disagrees with the record.
    """
    where = {}
    for k, call in enumerate(problem.log[:count]):
        for row, solution in enumerate(call["solutions"].numpy()):
            where[solution.tobytes()] = (k, row)
    size = problem.chunk_size

    def piece(k: int, row: int) -> tuple[int, int, int]:
        rows = len(problem.log[k]["objective"])
        return (k, 0, rows) if size is None else (k, row - row % size, min(row - row % size + size, rows))

    pieces = set()
    for solution in archive.data("solution"):
        found = where.get(np.ascontiguousarray(solution, dtype=np.float64).tobytes())
        if found is not None:
            pieces.add(piece(*found))
    rng = np.random.default_rng(seed)
    for k in rng.choice(count, size=min(SPOT_CHECKS, count), replace=False).tolist():
        if len(problem.log[k]["objective"]):
            pieces.add(piece(k, int(rng.integers(len(problem.log[k]["objective"])))))
    rtol, atol = RECORD_TOLERANCE
    for k, lo, hi in sorted(pieces):
        call = problem.log[k]
        fresh = problem.compute(call["solutions"][lo:hi].numpy())
        same = np.array_equal(fresh["feasible"], call["feasible"][lo:hi].numpy()) and all(
            np.allclose(fresh[key], call[key][lo:hi].numpy(), rtol=rtol, atol=atol, equal_nan=True)
            for key in ("objective", "measures"))
        if not same:
            raise ConfigError(ckpt, f"calls[{k}]", f"cannot resume: layouts {lo}-{hi - 1} of this call score "
                              "otherwise than the record says (the file was altered, or made by another version)")


def _loop(config: SearchConfig, searcher: Searcher, problem: LayoutProblem, archive: GridArchive, ckpt: Path,
          digest: str, replayed: int, before: float, progress: bool) -> tuple[int, float]:
    """Search until the budget is spent; returns the iterations run and the search's seconds (resumed ones included).

    Checkpoints every ``checkpoint_every`` iterations and on a signal
    (:class:`_Stop`); while a resume replays its checkpoint (``replayed``
    iterations) the longer checkpoint on disk is kept.

    Raises:
        KeyboardInterrupt: After a signal, once checkpointed.
        ConfigError: The checkpoint holds more evaluations than the budget.
    """
    budget = config.budget
    iteration = 0
    replaying = len(problem.replay)  # calls to replay, verified once replayed (0: verified)

    def save(done: int) -> None:
        save_checkpoint(ckpt, "search", CHECKPOINT_FORMAT, digest, iterations=done,
                        seconds=before + time.perf_counter() - clock, calls=problem.log,
                        calls_digest=record_digest(problem.log))

    bar = tqdm(total=budget.iterations, desc=f"search {config.algorithm.name}", unit="it", disable=not progress)
    with _Stop() as stop, closing(bar):
        # The time budget is the search's: loading, the baseline's score and a cluster's start are outside it.
        clock = time.perf_counter()
        while True:
            elapsed = before + time.perf_counter() - clock
            if budget.iterations is not None and iteration >= budget.iterations:
                break
            if budget.evaluations is not None and problem.evaluations >= budget.evaluations:
                break
            if budget.seconds is not None and elapsed >= budget.seconds and iteration >= replayed:
                break
            try:
                searcher.step(None if budget.seconds is None else clock + budget.seconds - before)
            except ReplayMismatch:
                raise ConfigError(ckpt, "calls", "cannot resume: the record's layouts are not those this search "
                                  "proposes (the file was altered, or made by another version)") from None
            except _Abort:
                if iteration >= replayed:  # what this iteration evaluated so far is replayed on resume
                    save(iteration)
                raise KeyboardInterrupt(f"search stopped at once in iteration {iteration + 1}, after "
                                        f"{problem.evaluations} evaluations; resume with --resume") from None
            if replaying and not problem.replay:
                _verify_replayed(ckpt, problem, archive, replaying, config.seed)
                replaying = 0
            iteration += 1
            stats = archive.stats
            bar.set_postfix(evals=problem.evaluations, qd=f"{float(stats.qd_score):.1f}",
                            coverage=f"{float(stats.coverage):.3f}",
                            best=f"{float(stats.obj_max):.2f}" if stats.obj_max is not None else "-")
            bar.update(1)
            interrupted = stop.requested
            # While replaying, the checkpoint on disk holds more than this run has redone: keep it.
            if (interrupted or iteration % config.checkpoint_every == 0) and iteration >= replayed:
                save(iteration)
            if interrupted:
                raise KeyboardInterrupt(f"search stopped after {iteration} iterations; resume with --resume")
    if problem.replay:
        raise ConfigError(ckpt, "calls", "cannot resume: the checkpoint holds more evaluations than this budget")
    return iteration, before + time.perf_counter() - clock


def _schedule_search(config_path: Path, config: SearchConfig, out: Path, progress: bool, log: Callable[[str], None],
                     resume: bool, overwrite: bool, started: float) -> SearchResult:
    """The static phase, then one barrier search per task state (see :mod:`legibml.search.state_search`)."""
    scene, setup, model_name = _setup(config, config_path, log)
    with FolderLock(out):
        job = _ScheduleJob(config_path, config, out, progress, log, setup, out / "checkpoint.pt",
                           _digest(config, scene, model_name))
        return job.run(scene, resume, overwrite, started)


@dataclass
class _ScheduleJob:
    """A schedule search in its locked output folder: the static phase, then each task state's barriers, with
    the checkpoint (``ckpt``, of digest ``digest``) written after the static phase and after every state."""

    config_path: Path
    config: SearchConfig
    out: Path
    progress: bool
    log: Callable[[str], None]
    setup: HumanSetup
    ckpt: Path
    digest: str

    def run(self, scene: Scene, resume: bool, overwrite: bool, started: float) -> SearchResult:
        """Both phases (resumed from the checkpoint with ``resume``), then the outputs."""
        if not resume and self.ckpt.exists() and not overwrite:
            raise ConfigError(self.ckpt, "", "a checkpoint of an earlier run is here: resume it with --resume, or "
                              "start afresh with --overwrite")
        loaded = (load_checkpoint(self.ckpt, "schedule-search", SCHEDULE_CHECKPOINT_FORMAT, self.digest, "search")
                  if resume else None)
        state = None if loaded is None else {key: loaded[key] for key in ("static_solution", "static_elites",
                                                                           "static_report", "states")}
        if state is None:
            state = self._static_phase(resume, overwrite, started)
        static_report = json.loads(state["static_report"])
        layout = self.config.layout
        static_encoding = LayoutEncoding(scene, barriers=layout.barriers, barrier_size=layout.barrier_size,
                                         move_items=layout.move_items)
        fixed = static_encoding.to_scene(state["static_solution"].numpy())
        starts = transplant(static_encoding, state["static_elites"].numpy(), fixed, layout)
        results = self._state_phase(fixed, starts, state, static_report)
        report = _write_schedule_outputs(self.config, self.config_path, fixed, self.setup, static_report, results,
                                         self.out, time.perf_counter() - started)
        self.ckpt.unlink(missing_ok=True)
        self.log(f"wrote {self.out} (schedule of {len(results)} states, objective {report['best_objective']:.3f}, "
                 f"static {report['static_objective']:.3f}, baseline {report['baseline_objective']:.3f})")
        return SearchResult(report, None, self.out)

    def _save(self, state: dict[str, Any]) -> None:
        save_checkpoint(self.ckpt, "schedule-search", SCHEDULE_CHECKPOINT_FORMAT, self.digest, **state)

    def _static_phase(self, resume: bool, overwrite: bool, started: float) -> dict[str, Any]:
        """The static search on its share of the budget, in ``static/``: the checkpoint's state after it (the
        best elite, the next best to start the states' searches from, its report)."""
        layout = self.config.layout
        static_config = self.config.model_copy(update={
            "layout": layout.model_copy(update={"barriers_per_state": False}),
            "budget": static_budget(self.config.budget, layout.state_share),
        })
        static = _static_search(self.config_path, static_config, self.out / "static", self.progress, self.log,
                                resume, overwrite, started)
        assert static.archive is not None
        best = static.archive.best_elite
        if best is None:
            raise ConfigError(self.config_path, "budget", "the static phase found no valid layout, so there are no "
                              "items to search barriers for per state (raise the budget)")
        data = static.archive.data()
        order = np.argsort(-np.asarray(data["objective"]))[1:1 + self.config.algorithm.batch_size]  # the best is x0
        state = {"static_solution": torch.as_tensor(np.asarray(best["solution"], dtype=np.float64)),
                 "static_elites": torch.as_tensor(np.asarray(data["solution"], dtype=np.float64)[order]),
                 "static_report": json.dumps(static.report), "states": []}
        self._save(state)
        return state

    def _state_phase(self, fixed: Scene, starts: np.ndarray, state: dict[str, Any],
                     static_report: dict[str, Any]) -> list[StateResult]:
        """Each searched state's barrier search with the items fixed, those in the checkpoint kept."""
        config, setup = self.config, self.setup
        whole = TaskObjective.from_scene(fixed, setup.beta)
        states = searched_states(whole)
        evaluations = state_evaluations(config.budget, static_report["evaluations"], static_report["iterations"])
        seconds = None if config.budget.seconds is None else config.budget.seconds * config.layout.state_share
        finished = {int(r["done"]): StateResult.from_state(r) for r in state["states"]}
        if finished:
            self.log(f"resuming after {len(finished)} of {len(states)} states' searches")
        self.log(f"searching the barriers of {len(states)} task states with "
                 f"{'no limit on' if evaluations is None else evaluations} evaluations")
        results: list[StateResult] = []
        static_values = static_terms(fixed, setup.model, setup.beta, states)
        gaps = [max(0.0, state_ceiling(whole.for_states([done])) - value) for done, value in zip(states, static_values)]
        with _Stop() as stop, tqdm(total=len(states), desc="barriers per state", unit="state",
                                   disable=not self.progress) as bar:
            for k, done in enumerate(states):
                if done not in finished:
                    # The state's gap's share of what is left, so what a state leaves goes to the later ones; every
                    # state's first evaluation (its static terms, scored above) is its own.
                    share = gap_share(gaps[k:])
                    free = None if evaluations is None else \
                        evaluations - sum(r.evaluations for r in results) - (len(states) - k)
                    each = None if free is None else 1 + int(share * max(free, 0))
                    time_each = None if seconds is None else (seconds - sum(r.seconds for r in results)) * share
                    try:
                        result = search_state(fixed, setup.model, setup.beta, done, config.layout, config.algorithm,
                                              each, time_each, state_seed(config.seed, done), lambda: stop.requested,
                                              config.distributed.chunk_size, static_values[k], starts)
                    except _Abort:  # the finished states are in the checkpoint; this one is redone on resume
                        raise KeyboardInterrupt(f"search stopped at once after {len(finished)} of {len(states)} "
                                                "states' searches; resume with --resume") from None
                    finished[done] = result
                    state["states"].append(result.to_state())
                    self._save(state)
                results.append(finished[done])
                bar.update(1)
                if stop.requested and len(results) < len(states):
                    raise KeyboardInterrupt(f"search stopped after {len(finished)} of {len(states)} states' "
                                            "searches; resume with --resume")
        return results


def _write_schedule_outputs(config: SearchConfig, config_path: Path, fixed: Scene, setup: HumanSetup,
                            static_report: dict[str, Any], results: list[StateResult], out: Path,
                            wall: float) -> dict[str, Any]:
    """Write ``best.toml`` (the schedule) and ``report.json`` of a schedule search; return the report."""
    scheduled = schedule_scene(fixed, config.layout, results).with_human(
        *_scored_by(config, config_path, out, setup.model))
    for stale in ("best.toml", "report.json"):
        (out / stale).unlink(missing_ok=True)
    scheduled.save(out / "best.toml")
    written = Scene.from_file(out / "best.toml")  # scored as `legibml score` scores the file
    objective, batches = ScheduleObjective.from_scene(written, setup.beta)
    with torch.no_grad():
        best = float(objective(batches, setup.model)[0])
    state_evals = sum(r.evaluations for r in results)
    report = {
        "best_objective": best,
        "ceiling": objective.objective.ceiling,
        "objective": static_report["objective"],
        "static_objective": static_report["best_objective"],
        "baseline_objective": static_report["baseline_objective"],
        "evaluations": static_report["evaluations"] + state_evals,
        "static_evaluations": static_report["evaluations"],
        "state_evaluations": state_evals,
        "search_seconds": static_report["search_seconds"] + sum(r.seconds for r in results),
        "wall_seconds": wall,
        "states": [{"done": done_names(fixed, r.done), "evaluations": r.evaluations,
                    "static_objective": r.static_objective, "objective": r.objective, "seconds": r.seconds}
                   for r in results],
        "algorithm": config.algorithm.name,
        "state_algorithm": "cma-es",
        "model": static_report["model"],
        "model_iterations": static_report["model_iterations"],
        "beta": setup.beta,
        "beta_from": setup.origin["beta"],
        "clearance": setup.clearance,
        "clearance_from": setup.origin["clearance"],
        "out_of_domain": static_report["out_of_domain"],
        "out_of_reach": static_report["out_of_reach"],
        "static": str(out / "static"),
        "scene": static_report["scene"],
        "config": str(config_path),
        "settings": config.model_dump(mode="json"),
    }
    write_text_atomically(out / "report.json", json.dumps(report, indent=2) + "\n")
    return report


def _scored_by(config: SearchConfig, config_path: Path, folder: Path, model: object) -> tuple[str, int | None]:
    """``[human] model`` and ``iterations`` for the scenes a search writes into ``folder``: the model that scored
    them, so that ``legibml score`` of such a scene reproduces its objective. A ``.pt`` path is relative to
    ``folder`` when the two share a top-level folder, else absolute."""
    name = config.model
    if name.endswith(".pt"):
        path, here = relative_to(config_path, name).resolve(), folder.resolve()
        shared = os.path.commonpath([path, here]) != path.anchor
        name = os.path.relpath(path, here) if shared else str(path)
    return name, model.iterations if isinstance(model, LearnedModel) else None


def _write_outputs(config: SearchConfig, config_path: Path, scene: Scene, setup: HumanSetup, problem: LayoutProblem,
                   archive: GridArchive, out: Path, baseline: float, iterations: int, searched: float,
                   wall: float, log: Callable[[str], None]) -> dict[str, Any]:
    """Write the archive, the elites, ``best.toml`` and ``report.json``, then the pictures; return the report.

    A picture that fails is a warning (``log``): it never costs the report.
    """
    model, encoding = setup.model, problem.encoding
    data = archive.data()
    stats = archive.stats
    names = list(config.archive.measures)
    frame = pd.DataFrame({"index": data["index"], "objective": data["objective"]})
    for j, name in enumerate(names):
        frame[name] = data["measures"][:, j]
    for j, name in enumerate(encoding.names):
        frame[name] = data["solution"][:, j]
    frame.sort_values("objective", ascending=False).to_csv(out / "archive.csv", index=False)
    elites = out / "elites"
    if elites.exists():  # a rerun into the same folder must not leave an earlier run's elites beside its own
        shutil.rmtree(elites)
    elites.mkdir()
    for stale in ("best.toml", "best.png", "heatmap.png"):
        (out / stale).unlink(missing_ok=True)
    best_objective = best_scene = None
    layouts = {"baseline": scene.to_batch()}  # the layouts whose shares outside the domain and reach are reported
    if len(frame):
        in_elites = _scored_by(config, config_path, elites, model)
        for idx, sol in zip(data["index"], data["solution"]):
            encoding.to_scene(sol).with_human(*in_elites).save(elites / f"cell-{int(idx)}.toml")
        best = archive.best_elite
        best_objective = float(best["objective"])
        best_scene = encoding.to_scene(best["solution"]).with_human(*_scored_by(config, config_path, out, model))
        best_scene.save(out / "best.toml")
        layouts["best"] = best_scene.to_batch()
        layouts["elites_max"] = encoding.decode(torch.as_tensor(data["solution"], dtype=torch.float64))
    objective = problem.objective

    def shares(share: Callable[[SceneBatch, HumanModel], torch.Tensor]) -> dict[str, float | None]:
        """The baseline's, the best layout's and the largest elite's share (``None``: no elites)."""
        with torch.no_grad():
            return {which: float(share(layouts[which], model).max()) if which in layouts else None
                    for which in ("baseline", "best", "elites_max")}

    outside, short = shares(objective.outside_domain), shares(objective.out_of_reach)
    report = {
        "qd_score": float(stats.qd_score),
        "qd_above_baseline": float(np.maximum(np.asarray(data["objective"]) - baseline, 0.0).sum()),
        "coverage": float(stats.coverage),
        "best_objective": best_objective,
        "baseline_objective": baseline,
        "ceiling": objective.ceiling,
        "objective": {"kind": "expected" if objective.expected else "exact", "draws": objective.draws,
                      "draw_seed": objective.draw_seed if objective.expected else None,
                      "spread": setup.spread, "spread_from": setup.origin["spread"]},
        "elites": int(stats.num_elites),
        "mean_elite_objective": float(stats.obj_mean) if stats.obj_mean is not None else None,  # None: no elites
        "evaluations": int(problem.evaluations),
        "best_found_at": _best_found_at(problem),
        "iterations": int(iterations),
        "search_seconds": searched,
        "wall_seconds": wall,
        "qd_score_offset": float(archive.qd_score_offset),
        "algorithm": config.algorithm.name,
        "model": repr(model),
        "model_iterations": model.iterations if isinstance(model, LearnedModel) else None,
        "beta": setup.beta,
        "beta_from": setup.origin["beta"],
        "clearance": setup.clearance,
        "clearance_from": setup.origin["clearance"],
        "out_of_domain": outside,
        "out_of_reach": short,
        "scene": scene.source,
        "config": str(config_path),
        "settings": config.model_dump(mode="json"),
    }
    write_text_atomically(out / "report.json", json.dumps(report, indent=2) + "\n")
    if best_scene is not None:
        from legibml.plot import plot_scene

        for picture, draw in (
                ("best.png", lambda path: plot_scene(best_scene, path, model, title=f"best layout: objective "
                                                     f"{best_objective:.3f} (baseline {baseline:.3f}, {model.name})")),
                ("heatmap.png", lambda path: _heatmap(archive, names, path))):
            try:
                draw(out / picture)
            except Exception as exc:  # matplotlib and pyribs fail in several ways; the results are written
                log(f"warning: {out / picture} not drawn ({type(exc).__name__}: {exc})")
    return report


def _best_found_at(problem: LayoutProblem) -> int | None:
    """The 1-based evaluation at which the best feasible objective was first reached (``None`` if none was)."""
    if not problem.log:
        return None
    objective = np.concatenate([call["objective"].numpy() for call in problem.log])
    feasible = np.concatenate([call["feasible"].numpy() for call in problem.log])
    if not feasible.any():
        return None
    return int(np.argmax(np.where(feasible, objective, -np.inf))) + 1


def _heatmap(archive: GridArchive, names: list[str], path: Path) -> None:
    import matplotlib.pyplot as plt

    fig = heatmap_figure(archive, names)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def heatmap_figure(archive: GridArchive, names: list[str]) -> Any:
    """The archive's heatmap (a matplotlib figure): each cell's elite's objective, with the colour bar labelled
    and a count measure's whole numbers at the centres of their cells."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ribs.visualize import grid_archive_heatmap

    title = "archive: objective of the elite in each cell"
    if len(names) == 1:  # as a grid of one row (pyribs' 1-D heatmap fails on an archive of one elite)
        flat = GridArchive(solution_dim=archive.solution_dim, dims=[*archive.dims, 1],
                           ranges=[(archive.lower_bounds[0], archive.upper_bounds[0]), (0.0, 1.0)])
        data = archive.data()
        if len(data["objective"]):
            flat.add(data["solution"], data["objective"], np.column_stack([data["measures"],
                                                                           np.full(len(data["objective"]), 0.5)]))
        archive = flat
    elif len(names) > 2:  # the best elite over the third measure in each cell of the first two
        flat = GridArchive(solution_dim=archive.solution_dim, dims=archive.dims[:2],
                           ranges=list(zip(archive.lower_bounds[:2], archive.upper_bounds[:2])))
        data = archive.data()
        if len(data["objective"]):
            flat.add(data["solution"], data["objective"], data["measures"][:, :2])
        archive = flat
        title = f"archive: objective of the best elite over {names[2]} in each cell"
    fig, ax = plt.subplots(figsize=(6, 4.5))
    grid_archive_heatmap(archive, ax=ax, cbar_kwargs={"label": "objective"})
    ax.set_xlabel(names[0])
    if len(names) > 1:
        ax.set_ylabel(names[1])
    else:
        ax.set_yticks([])
    for i, (axis, name) in enumerate(zip((ax.xaxis, ax.yaxis), names[:2])):
        if MEASURES[name].scale == "barriers":  # a count: each whole number at the centre of the cell it falls in
            lo, hi, cells = float(archive.lower_bounds[i]), float(archive.upper_bounds[i]), int(archive.dims[i])
            width = (hi - lo) / cells
            counts = range(math.ceil(lo), math.floor(hi) + 1)
            axis.set_ticks([lo + (min(int((k - lo) / width), cells - 1) + 0.5) * width for k in counts],
                           [str(k) for k in counts])
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
