"""Running a study: conditions, simulated people, the robot in closed loop, and the statistics.

:func:`run_study` resolves every condition for every model (the Baseline
as it is, a layout file, or a search from the Baseline with the search
job's settings and ``[layout]`` overridden, ``iterations`` iterations,
cached in ``<output>/conditions/``), then for every kind of simulated
people and every (condition, model) row runs ``episodes`` episodes with the
robot predicting with the row's model (:mod:`legibml.study.tabletop`,
:mod:`legibml.study.warehouse`). Episode ``e`` of every row is the same
simulated person (the same speed and spread factors, choices, draws'
numbers or recordings), so rows compare paired. Each (row, kind)'s
per-episode measures are written to ``<output>/episodes/`` as they are
done (atomically, with a digest of what they depend on): a rerun reuses
what is there and still matches, so an interrupted study resumes.
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from legibml.atomic import write_text_atomically
from legibml.checkpoint import file_digest
from legibml.configfile import relative_to
from legibml.datasets import TrajectoryDataset, load_dataset
from legibml.errors import ConfigError
from legibml.human import HumanModel, LearnedModel, load_model, resolve_human
from legibml.lock import FolderLock
from legibml.predictor import GoalPredictor
from legibml.scene import Scene
from legibml.search import load_search_config, run_search
from legibml.study import tabletop, warehouse
from legibml.study.config import StudyConfig, load_study_config
from legibml.study.people import ModelPeople, RecordedPeople, person_factors, recording_choice
from legibml.study.statistics import bootstrap_mean, paired_difference
from legibml.study.reach import Reach
from legibml.study.timing import PersonVariation, Timing

#: Measures reported as intervals (per kind and row), and as paired differences against the Baseline.
INTERVALS = {
    "tabletop": ("time_to_correct_commit", "fraction_at_correct_commit", "task_time", "robot_idle", "both_moving"),
    "warehouse": ("time_to_correct_commit", "fraction_at_correct_commit", "replans_per_trip", "robot_task_time",
                  "min_distance"),
}

#: Measures reported as plain means (rates over reaches or trips), with paired differences too.
RATES = {
    "tabletop": ("wrong_commit_rate", "no_commit_rate"),
    "warehouse": ("wrong_commit_rate", "no_commit_rate", "near_collisions_per_trip"),
}


@dataclass(frozen=True)
class Row:
    """A layout the study runs: a condition searched with (and predicted by) one model.

    Attributes:
        condition: One of the four condition names.
        model: ``"shortest-path"`` or the learned model's file, as the config gives it.
        layout: The scene file of the layout.
        scene: The layout.
    """

    condition: str
    model: str
    layout: Path
    scene: Scene

    @property
    def slug(self) -> str:
        """A file name for the row."""
        name = re.sub(r"[^a-z0-9]+", "-", f"{self.condition}-{Path(self.model).stem}".lower()).strip("-")
        return name


@dataclass
class StudyResult:
    """A study's results: per kind of people, the report object of ``legibml study --json``.

    Attributes:
        reports: Kind → ``{"study", "humans", "episodes", "conditions", "differences"}``.
        output: The output folder.
    """

    reports: dict[str, dict[str, Any]]
    output: Path


def _digest(*parts: object) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


def _condition_rows(config: StudyConfig, path: Path, output: Path, log: Callable[[str], None]) -> list[Row]:
    """Every (condition, model) the study runs, searching (or reusing) the searched layouts."""
    search_path = relative_to(path, config.search)
    search = load_search_config(search_path)
    baseline_path = relative_to(search_path, search.scene)
    baseline = Scene.from_file(baseline_path)
    rows = []
    for i, condition in enumerate(config.conditions):
        models = config.models if condition.model is None else [condition.model]
        for model in models:
            if condition.name == "Baseline":
                rows.append(Row(condition.name, model, baseline_path, baseline))
                continue
            if condition.layout is not None:
                layout = relative_to(path, condition.layout)
                rows.append(Row(condition.name, model, layout, Scene.from_file(layout)))
                continue
            overrides = {f: getattr(condition, f) for f in ("move_items", "barriers", "barriers_per_state")
                         if getattr(condition, f) is not None}
            model_path = model if model == "shortest-path" else str(relative_to(path, model).resolve())
            searched = search.model_copy(update={
                "model": model_path, "seed": config.seed,
                "budget": search.budget.model_copy(update={"iterations": config.iterations, "evaluations": None,
                                                           "seconds": None}),
                "layout": search.layout.model_copy(update=overrides)})
            row = Row(condition.name, model, Path(), baseline)
            folder = output / "conditions" / row.slug
            digest = _digest(searched.model_dump(), file_digest(baseline_path),
                             None if model == "shortest-path" else file_digest(model_path))
            marker = folder / "study-condition.json"
            best = folder / "best.toml"
            if not (marker.is_file() and best.is_file() and json.loads(marker.read_text()).get("digest") == digest):
                log(f"search     {condition.name} with {model}: {config.iterations} iterations into {folder}")
                result = run_search(search_path, output=folder, progress=False, config=searched, log=lambda _: None,
                                    overwrite=True)
                if result.report["best_objective"] is None:
                    raise ConfigError(path, f"conditions[{i}]", f"the search for {condition.name} found no valid "
                                      f"layout in {config.iterations} iterations")
                write_text_atomically(marker, json.dumps({"digest": digest}) + "\n")
            rows.append(Row(condition.name, model, best, Scene.from_file(best)))
    return rows


def _reach_measures(reaches: Sequence[Reach]) -> dict[str, float]:
    return {
        "time_to_correct_commit": float(np.mean([r.time_to_correct for r in reaches])),
        "fraction_at_correct_commit": float(np.mean([r.fraction_at_correct for r in reaches])),
        "wrong_commit_rate": float(np.mean([r.wrong_first for r in reaches])),
        "no_commit_rate": float(np.mean([not r.commitments for r in reaches])),
    }


def _measures(study: str, episode: tabletop.TabletopEpisode | warehouse.WarehouseEpisode) -> dict[str, float]:
    """One episode's measures (its reaches' means, and the task's)."""
    out = _reach_measures(episode.reaches)
    if isinstance(episode, tabletop.TabletopEpisode):
        out |= {"task_time": episode.task_time, "robot_idle": episode.robot_idle, "both_moving": episode.both_moving}
    else:
        out |= {"replans_per_trip": float(np.mean(episode.replans)), "robot_task_time": episode.robot_task_time,
                "min_distance": float(min(episode.min_distances)),
                "near_collisions_per_trip": episode.near_collisions / len(episode.min_distances)}
    return out


def run_study(
    config_path: str | Path,
    output: str | Path | None = None,
    humans: Sequence[str] | None = None,
    recorded: TrajectoryDataset | None = None,
    episodes: int | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> StudyResult:
    """Run a study and write its outputs (``report.json``, ``study.md``, plots) into the output folder.

    Args:
        config_path: The study config.
        output: Overrides the config's output folder.
        humans: Overrides the config's kinds of people.
        recorded: Recordings to use as the ``recorded`` people instead of the config's held-out split (in the
            learned model's frame, or one it maps from).
        episodes: Overrides the config's episodes.
        progress: Show a progress bar.
        log: Where stage messages go.

    Raises:
        ConfigError: A bad config, search job, scene, model or recordings; an output folder another job is
            writing into.
    """
    path = Path(config_path)
    config = load_study_config(path)
    kinds = list(config.humans if humans is None else humans)
    count = int(config.episodes if episodes is None else episodes)
    out = Path(output) if output is not None else relative_to(path, config.output)
    with FolderLock(out):
        return _run(config, path, out, kinds, count, recorded, progress, log)


def _run(config: StudyConfig, path: Path, out: Path, kinds: list[str], count: int,
         recorded: TrajectoryDataset | None, progress: bool, log: Callable[[str], None]) -> StudyResult:
    """:func:`run_study` inside its output folder's lock."""
    torch.manual_seed(config.seed)
    rows = _condition_rows(config, path, out, log)
    models: dict[str, HumanModel] = {
        m: load_model(m if m == "shortest-path" else relative_to(path, m)) for m in config.models}
    learned = next((m for m in config.models if isinstance(models[m], LearnedModel)), None)
    timing = Timing.from_dataset(load_dataset(config.people.timing, split="train"))
    variation = PersonVariation.from_dataset(load_dataset(config.people.variation, split="train"))
    speed, spread = person_factors(count, variation.speed_sd, variation.spread_sd, config.seed + 2)
    steps = rows[0].scene.task.size
    choices = np.random.default_rng(config.seed + 1).random((count, steps))
    recordings = None
    if "recorded" in kinds:
        recordings = recorded if recorded is not None else load_dataset(config.people.recorded,
                                                                       split=config.people.split)
        frame = models[learned].frame if learned is not None else None
        if frame is not None:
            recordings = frame.map(recordings, config.people.recorded)
        if len(recordings) == 0:
            raise ConfigError(path, "people.recorded", "no recordings in the split")
    total = sum(1 for _ in rows) * len(kinds) * count
    bar = _progress(total, progress)
    episodes_dir = out / "episodes"
    episodes_dir.mkdir(exist_ok=True)
    results: dict[str, dict[str, dict[str, list[float]]]] = {kind: {} for kind in kinds}
    predictors: dict[str, GoalPredictor] = {}
    betas = {row.slug: _predictor_beta(row, config, path) for row in rows}
    drawn: dict[tuple[str, str], dict[str, list[float]]] = {}  # (row, model drawn) → measures: cross may equal model
    for kind in kinds:
        for row in rows:
            source = _source_digest(kind, row, config, count, recordings, betas[row.slug])
            cache = episodes_dir / f"{row.slug}-{kind}.json"
            if cache.is_file():
                stored = json.loads(cache.read_text())
                if stored.get("digest") == source:
                    results[kind][row.slug] = stored["measures"]
                    bar.update(count)
                    continue
            people = _drawn_model(kind, row, config, learned)
            if people is not None and (row.slug, people) in drawn:
                measures = drawn[row.slug, people]
                bar.update(count)
            else:
                if row.slug not in predictors:
                    predictors[row.slug] = _predictor(row, models[row.model], config, betas[row.slug])
                streams = _streams(kind, row, models, people, config, timing, speed, spread, steps, recordings)
                measures = {}
                for e in range(count):
                    episode = _episode(config, predictors[row.slug], row, functools.partial(streams, e), choices[e])
                    for key, value in _measures(config.study, episode).items():
                        measures.setdefault(key, []).append(value)
                    bar.update(1)
                if people is not None:
                    drawn[row.slug, people] = measures
            results[kind][row.slug] = measures
            write_text_atomically(cache, json.dumps({"digest": source, "measures": measures}) + "\n")
    bar.close()
    reports = {kind: _report(config, kind, rows, results[kind], count, timing, variation) for kind in kinds}
    write_text_atomically(out / "report.json", json.dumps(list(reports.values()), indent=2) + "\n")
    from legibml.study.report import write_outputs

    write_outputs(out, config.study, reports)
    return StudyResult(reports, out)


def _progress(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc="study episodes", disable=not enabled, unit="episode")


def _source_digest(kind: str, row: Row, config: StudyConfig, count: int,
                   recordings: TrajectoryDataset | None, beta: float | None) -> str:
    """What a (row, kind)'s episodes depend on: the config, the layout, the predictor's β, the recordings."""
    parts: list[object] = [kind, row.condition, row.model, file_digest(row.layout), count,
                           config.model_dump(exclude={"output": True, "humans": True, "episodes": True,
                                                      "predictor": {"shortest_path_beta"}})]
    if kind == "recorded" and recordings is not None:
        parts.append([(r.id, r.positions.tolist()[:: max(1, len(r) // 8)]) for r in recordings])
    if beta is not None:
        parts.append(beta)
    return _digest(*parts)


def _predictor_beta(row: Row, config: StudyConfig, path: Path) -> float | None:
    """The β of a row's predictor: ``None`` (the model's own) for a learned row; for a shortest-path row the
    config's, else the one fitted on the training recordings (the learned model's card), else the scene's."""
    if row.model != "shortest-path":
        return None
    if config.predictor.shortest_path_beta is not None:
        return float(config.predictor.shortest_path_beta)
    for model in config.models:
        card = relative_to(path, model).with_suffix(".json") if model != "shortest-path" else None
        if card is not None and card.is_file():
            fitted = json.loads(card.read_text()).get("evaluation", {}).get("shortest_path_beta")
            if fitted is not None:
                return float(fitted)
    return None


def _predictor(row: Row, model: HumanModel, config: StudyConfig, beta: float | None) -> GoalPredictor:
    options: dict[str, Any] = {} if beta is None else {"beta": beta}
    return GoalPredictor.load(model, row.scene, commit_threshold=config.predictor.commit_threshold,
                              release_threshold=min(config.predictor.release_threshold,
                                                    config.predictor.commit_threshold), detect_end=False, **options)


def _drawn_model(kind: str, row: Row, config: StudyConfig, learned: str | None) -> str | None:
    """The model whose draws a kind of people are (``None`` for recorded people)."""
    if kind == "recorded":
        return None
    if kind == "model":
        return learned
    return next(m for m in config.models if m != row.model)  # cross: the other model than the row's


def _streams(kind: str, row: Row, models: dict[str, HumanModel], drawn: str | None, config: StudyConfig,
             timing: Timing, speed: np.ndarray, spread: np.ndarray, steps: int,
             recordings: TrajectoryDataset | None) -> Callable[[int, int, int], Any]:
    """``(episode, step, subtask) → stream`` of one kind of people in a row's layout (``drawn``: the model
    whose draws they are, from :func:`_drawn_model`)."""
    learned = next((m for m in config.models if isinstance(models[m], LearnedModel)), None)
    scene = row.scene
    subtask_item = [scene.item_ids.index(name) for name in scene.task.subtasks]
    goal_column = {item: j for j, item in enumerate(scene.goal_indices())}
    if kind == "recorded":
        assert recordings is not None
        people = RecordedPeople(list(recordings), recording_choice(len(speed), steps, len(recordings),
                                                                   config.seed + 3),
                                scene.clearance, models[learned] if learned is not None else None)
        bases = people.bases(scene)
        return lambda e, s, g: people.stream(scene, bases, goal_column[subtask_item[g]], e, s)
    assert drawn is not None
    setup = resolve_human(scene, models[drawn])
    draws_seed = config.seed + 10 + config.models.index(drawn)
    model_people = ModelPeople(setup.model, timing, speed, spread, steps, draws_seed)
    draws = model_people.draws(scene)
    return lambda e, s, g: model_people.stream(draws, goal_column[subtask_item[g]], e, s)


def _episode(config: StudyConfig, predictor: GoalPredictor, row: Row, streams: Callable[[int, int], Any],
             choices: np.ndarray) -> tabletop.TabletopEpisode | warehouse.WarehouseEpisode:
    task = row.scene.task
    if config.study == "tabletop":
        robot = tabletop.TurnTaking(config.tabletop.pick_seconds, config.tabletop.place_seconds)
        return tabletop.run_episode(predictor, task, streams, choices, robot)
    spec = config.warehouse
    settings = warehouse.RobotSettings(spec.speed, spec.radius, spec.inspect_seconds, spec.dwell_seconds,
                                       spec.start)
    return warehouse.run_episode(predictor, task, row.scene, streams, choices, settings)


def _report(config: StudyConfig, kind: str, rows: list[Row], results: dict[str, dict[str, list[float]]],
            count: int, timing: Timing, variation: PersonVariation) -> dict[str, Any]:
    """The ``--json`` object of one kind of people: every row's measures, each row's paired difference against
    the Baseline of its model, and each condition's learned row against its shortest-path row."""
    conditions, differences = [], []
    baseline = {row.model: row for row in rows if row.condition == "Baseline"}
    for row in rows:
        measures = results[row.slug]
        entry: dict[str, Any] = {"name": row.condition, "model": row.model, "layout": str(row.layout)}
        for key in INTERVALS[config.study]:
            entry[key] = bootstrap_mean(measures[key], seed=config.seed).to_json()
        for key in RATES[config.study]:
            entry[key] = float(np.mean(measures[key]))
        conditions.append(entry)
        base = baseline.get(row.model)
        if row.condition == "Baseline" or base is None:
            continue
        for key in INTERVALS[config.study] + RATES[config.study]:
            diff = paired_difference(measures[key], results[base.slug][key], seed=config.seed)
            differences.append({"condition": row.condition, "model": row.model, "against": "Baseline",
                                "metric": key, "mean": diff.mean, "low": diff.low, "high": diff.high})
    # The design's claim: a layout searched against learned motion (and predicted with it) against one searched
    # against the shortest path (and predicted with it), in the same condition, by the same people.
    by_condition: dict[str, dict[str, Row]] = {}
    for row in rows:
        by_condition.setdefault(row.condition, {})[row.model] = row
    for condition, pair in by_condition.items():
        learned = [m for m in pair if m != "shortest-path"]
        if not learned or "shortest-path" not in pair:
            continue
        mine, theirs = results[pair[learned[0]].slug], results[pair["shortest-path"].slug]
        for key in INTERVALS[config.study] + RATES[config.study]:
            diff = paired_difference(mine[key], theirs[key], seed=config.seed)
            differences.append({"condition": condition, "model": learned[0], "against": "shortest-path",
                                "metric": key, "mean": diff.mean, "low": diff.low, "high": diff.high})
    return {"study": config.study, "humans": kind, "episodes": count, "conditions": conditions,
            "differences": differences, "timing": timing.to_json(), "variation": variation.to_json()}
