"""Study configs (TOML), validated with pydantic: which conditions, which people, which robot.

A study config names the search job whose scene is the Baseline and whose
settings the searched conditions start from (``search``), the human models
the conditions are searched with and the robot predicts with (``models``:
the learned model and ``"shortest-path"``), the conditions, the simulated
people and the robot. ``studies/tabletop.toml`` and
``studies/warehouse.toml`` are the shipped ones. Relative paths are
relative to the config file; errors name the file, the field and what was
expected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from legibml.configfile import load_config
from legibml.errors import ConfigError
from legibml.validation import Fraction, Integer, Positive, Seed, Switch
from legibml.validation import Strict as _Strict

#: Tung et al.'s four conditions (the HRI follow-up's names).
CONDITIONS = ("Baseline", "Placement Optimized", "Virtual Obstacle Optimized", "Both Optimized")

#: The kinds of simulated people (:mod:`legibml.study.people`).
KINDS: tuple[Literal["model", "cross", "recorded"], ...] = ("model", "cross", "recorded")


class ConditionSpec(_Strict):
    """One condition: the Baseline as it is, a layout file, or a search from the Baseline."""

    name: Literal["Baseline", "Placement Optimized", "Virtual Obstacle Optimized", "Both Optimized"]
    layout: str | None = Field(default=None, description="a scene file to use as it is (relative to this config)")
    model: str | None = Field(default=None, description="with layout: the model it was searched with (default: "
                              "every model of the study)")
    move_items: Switch | None = Field(default=None, description="searched: whether the items move")
    barriers: Annotated[Integer, Field(ge=0, le=16)] | None = Field(default=None, description="searched: barrier slots")
    barriers_per_state: Switch | None = Field(default=None, description="searched: one barrier set per task state")

    @property
    def searched(self) -> bool:
        """Whether the study searches this condition's layout."""
        return self.layout is None and self.name != "Baseline"


class PeopleSpec(_Strict):
    """Where simulated people's timing and variation come from (the datasets' training splits)."""

    timing: Literal["kinect", "thor-magni"] = Field(description="dataset whose speed, progress and rate they move at")
    variation: Literal["kinect", "thor-magni"] = Field(
        default="thor-magni", description="dataset whose people give the variation of speed and spread across people")
    recorded: Literal["kinect", "thor-magni"] = Field(description="dataset whose held-out people are 'recorded'")
    split: Literal["train", "test", "all"] = Field(default="test", description="the recorded people's split")


class PredictorSpec(_Strict):
    """The robot's goal predictor (:class:`~legibml.predictor.GoalPredictor`)."""

    commit_threshold: Fraction = 0.85
    release_threshold: Fraction = 0.6
    shortest_path_beta: Positive | None = Field(
        default=None, description="β of the shortest-path rows' predictor, per metre (default: the one fitted on "
        "the training recordings, the learned model's card's evaluation.shortest_path_beta; else the scene's)")


class TabletopSpec(_Strict):
    """The Sawyer's side of the tabletop task (:class:`~legibml.study.tabletop.TurnTaking`)."""

    pick_seconds: Positive = Field(default=4.0, description="the robot's pick and place of a cube")
    place_seconds: Positive = Field(default=1.0, description="the person's placing after a reach")


class WarehouseSpec(_Strict):
    """The inventory robot (:class:`~legibml.study.warehouse.RobotSettings`)."""

    speed: Positive = Field(default=0.8, description="m/s")
    radius: Positive = Field(default=0.35, description="metres it keeps clear of static obstacles")
    inspect_seconds: Positive = Field(default=3.0, description="its stop at a bin")
    dwell_seconds: Positive = Field(default=2.0, description="the worker's stop at a bin")
    start: tuple[float, float] | None = Field(default=None, description="metres (default: the [robot] area's centroid)")


class StudyConfig(_Strict):
    """A whole study config file."""

    study: Literal["tabletop", "warehouse"]
    search: str = Field(description="the search job (relative to this config): its scene is the Baseline")
    models: list[str] = Field(min_length=1, max_length=2, description="the learned model's .pt and/or "
                              "'shortest-path' (relative to this config)")
    iterations: Annotated[Integer, Field(ge=1)] = Field(default=30, description="each searched condition's budget")
    episodes: Annotated[Integer, Field(ge=2, le=100000)] = Field(default=200, description="simulated people per "
                                                                 "condition and kind")
    seed: Seed = 0
    output: str = Field(default="../out/study", description="output folder, relative to this config")
    humans: list[Literal["model", "cross", "recorded"]] = Field(default=list(KINDS), min_length=1)
    conditions: list[ConditionSpec] = Field(min_length=1)
    people: PeopleSpec
    predictor: PredictorSpec = Field(default_factory=PredictorSpec)
    tabletop: TabletopSpec = Field(default_factory=TabletopSpec)
    warehouse: WarehouseSpec = Field(default_factory=WarehouseSpec)


def load_study_config(path: str | Path) -> StudyConfig:
    """Read and validate a study config.

    Raises:
        ConfigError: Unreadable file, bad TOML, a wrong or missing field, no Baseline, a condition named twice,
            a layout file with search fields, or models that are not one learned model and/or the shortest path.
    """
    path = Path(path)
    config = load_config(StudyConfig, path)
    names = [c.name for c in config.conditions]
    if "Baseline" not in names:
        raise ConfigError(path, "conditions", "expected a Baseline condition (the differences are against it)")
    for i, condition in enumerate(config.conditions):
        if names.index(condition.name) != i:
            raise ConfigError(path, f"conditions[{i}].name", f"{condition.name!r} is named twice")
        search_fields = [f for f in ("move_items", "barriers", "barriers_per_state") if getattr(condition, f) is not None]
        if condition.layout is not None and search_fields:
            raise ConfigError(path, f"conditions[{i}]", f"a layout file is used as it is: drop {', '.join(search_fields)}")
        if condition.name == "Baseline" and (search_fields or condition.layout is not None):
            raise ConfigError(path, f"conditions[{i}]", "the Baseline is the search job's scene as it is")
        if condition.model is not None and condition.layout is None:
            raise ConfigError(path, f"conditions[{i}].model", "only a layout file names its model")
    learned = [m for m in config.models if m != "shortest-path"]
    if len(learned) > 1 or len(set(config.models)) != len(config.models):
        raise ConfigError(path, "models", "expected one learned model's .pt and/or 'shortest-path', each once")
    if "cross" in config.humans and len(config.models) < 2:
        raise ConfigError(path, "humans", "'cross' people need both models (a learned model and 'shortest-path')")
    if "model" in config.humans and not learned:
        raise ConfigError(path, "humans", "'model' people are draws of the learned model: name one in models")
    return config
