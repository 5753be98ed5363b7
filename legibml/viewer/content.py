"""What the viewer shows: the AR message, the task states it steps through, and the model's optimal paths.

The page draws :func:`~legibml.ar.ar_message`'s message as it is (or a
message read from a file, checked by :func:`check_message`) and, beside it,
the viewer's own key ``"states"``: one entry per state at which the human
chooses a subtask (:meth:`~legibml.task.Task.states`: with turn-taking only
the human's), in order of subtasks done, each with

* ``done`` — the completed subtasks; ``last`` — the one completed last (the
  human starts from it with ``start_mode = "previous-goal"``), or ``None``;
* ``valid`` — the goals valid now, and ``start`` — where the human starts,
  ``[x, y]`` metres;
* ``barriers`` — the barriers shown in this state: the message's
  per-state entry with the same ``done`` when the message has ``"states"``
  (each ``{"done": [ids], "barriers": [...]}``; they replace the
  top-level barriers), else the top-level ``barriers``;
  ``barriers_from`` says which (``"state"`` or ``"message"``);
* ``paths`` — goal id to the human model's optimal path from ``start`` to
  it with those barriers, ``[[x, y], ...]`` (``[x, y, z]`` for a reaching
  model), metres; unreachable goals are left out.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Annotated, Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from legibml.ar import BARRIER_HEIGHT, ar_message
from legibml.configfile import validate
from legibml.errors import ConfigError
from legibml.human import HumanModel, resolve_human
from legibml.scene import Scene, SceneBatch
from legibml.task import mask_indices
from legibml.validation import Finite, Positive

#: Digits of the path coordinates sent to the page (0.1 mm).
DIGITS = 4

_Point = tuple[Finite, Finite]
_Hex = Annotated[str, Field(pattern="^#[0-9a-fA-F]{6}$")]


class _Read(BaseModel):
    """A part of the AR message: fields the viewer does not read are ignored (the message is versioned)."""

    model_config = ConfigDict(extra="ignore", frozen=True)


class _Colors(_Read):
    fill: _Hex
    edge: _Hex


class _Barrier(_Read):
    polygon: list[_Point] = Field(min_length=3)
    height: Positive
    colors: _Colors


class _Obstacle(_Read):
    polygon: list[_Point] = Field(min_length=3)
    height: Positive


class _Item(_Read):
    id: str
    position: _Point
    size: tuple[Positive, Positive]
    shape: Literal["square", "rectangle", "circle"]
    angle: float = 0.0
    color: _Hex


class _Anchor(_Read):
    points: tuple[_Point, _Point]


class _Frame(_Read):
    anchor: _Anchor


class _State(_Read):
    done: list[str]
    barriers: list[_Barrier]


class _Message(_Read):
    version: Literal[3]  # legibml.ar.AR_VERSION: "barriers", and the optional per-state "states"
    frame: _Frame
    bounds: tuple[_Point, _Point]
    items: list[_Item]
    obstacles: list[_Obstacle]
    barriers: list[_Barrier]
    states: list[_State] | None = None


def check_message(message: Any, scene: Scene, source: str) -> None:
    """Check that an AR message describes this scene and can be drawn.

    Args:
        message: The parsed message (e.g. a ``legibml export --format json`` file).
        scene: The scene it was exported from.
        source: Where the message came from, named in errors.

    Raises:
        ConfigError: A field is missing or malformed (the field is named), a
            polygon is not simple, the items are not the scene's (ids and
            positions), or a per-state entry's ``done`` is not a state at
            which the human chooses a subtask, or repeats one.
    """
    parsed = validate(_Message, message, source)
    polygons = [(f"barriers[{j}]", b.polygon) for j, b in enumerate(parsed.barriers)]
    polygons += [(f"states[{k}].barriers[{j}]", b.polygon)
                 for k, state in enumerate(parsed.states or []) for j, b in enumerate(state.barriers)]
    polygons += [(f"obstacles[{j}]", o.polygon) for j, o in enumerate(parsed.obstacles)]
    for field, polygon in polygons:
        shape = Polygon(polygon)
        if not shape.is_valid or shape.area <= 0:
            raise ConfigError(source, f"{field}.polygon", "expected a simple polygon with positive area")
    items = [(item.id, item.position) for item in parsed.items]
    mine = [(item.id, tuple(item.position)) for item in scene.spec.items]
    if [i for i, _ in items] != [i for i, _ in mine] or not np.allclose([p for _, p in items], [p for _, p in mine],
                                                                         atol=1e-6):
        raise ConfigError(source, "items", f"not the items of {scene.source} (expected its ids and positions: "
                          "export the message from that scene)")
    chooses = {state.done for state in scene.task.states(scene.spec.task.start_mode, scene.turns)}
    seen: dict[int, int] = {}
    for k, state in enumerate(parsed.states or []):
        unknown = [name for name in state.done if name not in scene.task.index]
        if unknown:
            raise ConfigError(source, f"states[{k}].done", f"unknown subtask {unknown[0]!r}")
        if len(set(state.done)) != len(state.done):
            raise ConfigError(source, f"states[{k}].done", "a subtask listed twice")
        done = sum(1 << scene.task.index[name] for name in state.done)
        if done not in chooses:
            raise ConfigError(source, f"states[{k}].done", f"{sorted(state.done)} is not a state at which the human "
                              "chooses a subtask (the precedence, or with turn-taking the robot's turn, rules it out)")
        if done in seen:
            raise ConfigError(source, f"states[{k}].done", f"the same subtasks as states[{seen[done]}]")
        seen[done] = k


def view_content(
    scene: Scene,
    message: dict[str, Any] | None = None,
    model: str | HumanModel | None = None,
    height: float = BARRIER_HEIGHT,
    source: str = "<message>",
    log: Callable[[str], None] = lambda _: None,
) -> dict[str, Any]:
    """Everything the page draws, as one JSON-compatible dict.

    Args:
        scene: The scene: its task and human model give the states and paths.
        message: An AR message of this scene (checked by :func:`check_message`);
            ``None``: the scene's own :func:`~legibml.ar.ar_message`.
        model: The human model, its name or path; ``None``: the scene's ``[human] model``.
        height: Barrier height in metres of the scene's own message.
        source: Where ``message`` came from, named in errors.
        log: Receives a line before and after planning (a learned model takes a while).

    Returns:
        ``{"message": the AR message, unchanged, "states": [...] (the module
        docstring), "model": the model's name}``.

    Raises:
        ConfigError: The message does not describe the scene.
    """
    if message is None:
        message = ar_message(scene, height)
    check_message(message, scene, source)
    setup = resolve_human(scene, model)
    task = scene.task
    schedule = {sum(1 << task.index[name] for name in entry["done"]): entry["barriers"]
                for entry in message.get("states") or []}
    positions = dict(zip(scene.item_ids, scene.item_positions))
    states = []
    for state in task.states(scene.spec.task.start_mode, scene.turns):
        start = scene.start if state.last < 0 else positions[task.subtasks[state.last]]
        own = state.done in schedule
        states.append({
            "done": [task.subtasks[i] for i in mask_indices(state.done)],
            "last": None if state.last < 0 else task.subtasks[state.last],
            "valid": [task.subtasks[i] for i in mask_indices(state.valid)],
            "start": [float(v) for v in start],
            "barriers": schedule[state.done] if own else message["barriers"],
            "barriers_from": "state" if own else "message",
        })
    log(f"planning   {setup.model.name}: paths to the valid goals of {len(states)} task states")
    began = time.perf_counter()
    _add_paths(states, scene, message, setup.model)
    log(f"planned    in {time.perf_counter() - began:.1f} s")
    return {"message": message, "states": states, "model": setup.model.name}


def _add_paths(states: list[dict[str, Any]], scene: Scene, message: dict[str, Any], model: HumanModel) -> None:
    """Set each state's ``paths``: one planning call per set of barriers, from its states' starts to every goal."""
    goals = list(scene.task.subtasks)
    positions = dict(zip(scene.item_ids, scene.item_positions.tolist()))
    targets = torch.tensor([[positions[g] for g in goals]], dtype=torch.float64)
    groups: dict[str, list[dict[str, Any]]] = {}
    for state in states:
        groups.setdefault(json.dumps(state["barriers"]), []).append(state)
    for members in groups.values():
        starts = sorted({tuple(s["start"]) for s in members})
        batch = _with_barriers(scene, [b["polygon"] for b in members[0]["barriers"]],
                               [o["polygon"] for o in message["obstacles"]])
        with torch.no_grad():
            paths = model.plan(batch, torch.tensor([starts], dtype=torch.float64), targets)
        for state in members:
            p = starts.index(tuple(state["start"]))
            state["paths"] = {goal: _polyline(paths.waypoints[0, p, goals.index(goal)].numpy())
                              for goal in state["valid"] if bool(paths.reachable[0, p, goals.index(goal)])}


def _with_barriers(scene: Scene, barriers: list[list[list[float]]], statics: list[list[list[float]]]) -> SceneBatch:
    """The scene as a batch of one layout whose obstacles are the given polygons (barriers as static ones)."""
    shapes = [np.asarray(orient(Polygon(p), 1.0).exterior.coords, float)[:-1] for p in statics + barriers]
    vmax = max((len(p) for p in shapes), default=0)
    vertices = np.zeros((1, len(shapes), vmax, 2))
    mask = np.zeros((len(shapes), vmax), dtype=bool)
    for o, poly in enumerate(shapes):
        vertices[0, o, : len(poly)] = poly
        mask[o, : len(poly)] = True
    base = scene.to_batch()
    none = base.barrier_centers.new_zeros((1, 0, 2))
    return base.replace(obstacles=torch.as_tensor(vertices), obstacle_mask=torch.as_tensor(mask), barrier_centers=none,
                        barrier_sizes=none, barrier_angles=base.barrier_angles.new_zeros((1, 0)))


def _polyline(waypoints: np.ndarray) -> list[list[float]]:
    """``(L, D)`` waypoints without repeated consecutive points, rounded to :data:`DIGITS`."""
    keep = [0] + [k for k in range(1, len(waypoints)) if np.any(waypoints[k] != waypoints[k - 1])]
    return [[round(float(v), DIGITS) for v in waypoints[k]] for k in keep]
