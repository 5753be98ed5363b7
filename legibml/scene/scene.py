"""Scenes: a validated workspace, its items, obstacles, barriers and task.

:class:`Scene` is built from a scene file (TOML or JSON, see
:mod:`legibml.scene.schema`) or a dict, checks the geometry exactly with
shapely, and gives the tensor view (:class:`~legibml.scene.batch.SceneBatch`)
used for batched computation. Every error is a
:class:`~legibml.errors.ConfigError` naming the file, the field and what was
expected.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import torch
from shapely.geometry import Point as ShapelyPoint
from shapely.geometry import Polygon, box

from legibml.atomic import write_text_atomically
from legibml.configfile import read_config_file, validate
from legibml.errors import ConfigError
from legibml.scene.batch import SceneBatch, merge_barriers
from legibml.scene.schedule import Schedule
from legibml.scene.schema import SceneSpec
from legibml.task import MAX_STATES, STATE_MEGABYTES, STATE_SECONDS, RobotPolicy, StartMode, Task, Turns, TurnTaking


class Scene:
    """One workspace layout with its task and legibility settings.

    Args:
        spec: The parsed scene file.
        source: Where it came from (a path or a description), named in errors.

    Raises:
        ConfigError: The task or the geometry is invalid: an unknown item in
            the task, a precedence cycle, items outside the bounds or
            overlapping, an item overlapping an obstacle, the start inside an
            obstacle, or a goal that no path from the start reaches; or a
            bad ``[[schedule]]`` entry (:class:`~legibml.scene.schedule.Schedule`).

    Attributes:
        spec: The parsed file.
        source: Its path or description.
        task: The task over the item ids.
        item_ids: Item ids, in file order (``M`` of them).
        schedule: The barriers by task state (empty: the top-level
            ones in every state).
    """

    def __init__(self, spec: SceneSpec, source: str | Path = "<scene>") -> None:
        self.spec = spec
        self.source = str(source)
        self.item_ids: tuple[str, ...] = tuple(item.id for item in spec.items)
        self._check_items_and_task()
        self.task = Task(spec.task.subtasks, spec.task.precedence, source=self.source, field="task")
        self._check_state_count()
        self.turns = TurnTaking(Turns(spec.task.turns), spec.task.first, RobotPolicy(spec.task.robot_policy))
        self._check_geometry()
        self.schedule = Schedule(self)

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_file(cls, path: str | Path) -> Scene:
        """Read a scene from a ``.toml`` or ``.json`` file."""
        return cls.from_dict(read_config_file(path), source=Path(path))

    @classmethod
    def from_dict(cls, data: Any, source: str | Path = "<dict>") -> Scene:
        """Build a scene from the parsed contents of a scene file."""
        return cls(validate(SceneSpec, data, source), source)

    def to_dict(self) -> dict[str, Any]:
        """The scene as the contents of a scene file (JSON-compatible): the fields it sets, not the defaults.

        Settings left to their defaults stay unset, so that a saved scene (a search's ``best.toml``) leaves β
        and the clearance to the human model as the scene it came from did.
        """
        return self.spec.model_dump(mode="json", exclude_none=True, exclude_unset=True)

    def save(self, path: str | Path) -> None:
        """Write the scene as a JSON or TOML file (by suffix), atomically."""
        path = Path(path)
        data = self.to_dict()
        if path.suffix.lower() == ".toml":
            import tomli_w

            text = tomli_w.dumps(data)
        else:
            text = json.dumps(data, indent=2) + "\n"
        write_text_atomically(path, text)

    def with_human(self, model: str, iterations: int | None = None) -> Scene:
        """This scene scored by another human model: ``[human] model`` (a name or a ``.pt`` path, as a scene
        file holds it) and, for a trained model, ``[human] iterations``; every other setting kept."""
        data = self.to_dict()
        human = dict(data.get("human", {}))
        human["model"] = model
        if iterations is not None:
            human["iterations"] = int(iterations)
        data["human"] = human
        return Scene.from_dict(data, source=self.source)

    def with_layout(
        self,
        item_positions: np.ndarray | None = None,
        barrier_centers: np.ndarray | None = None,
        barrier_angles: np.ndarray | None = None,
        start: Sequence[float] | None = None,
        bounds: np.ndarray | None = None,
        obstacles: Sequence[np.ndarray] | None = None,
    ) -> Scene:
        """A validated copy with some positions replaced.

        Args:
            item_positions: ``(M, 2)`` item centres, metres.
            barrier_centers: ``(K, 2)`` barrier centres, metres.
            barrier_angles: ``(K,)`` barrier angles, degrees.
            start: The human's start, metres.
            bounds: ``(2, 2)`` workspace bounds, metres.
            obstacles: One ``(n, 2)`` vertex array per static obstacle.
        """
        data = self.to_dict()
        if item_positions is not None:
            for item, pos in zip(data["items"], np.asarray(item_positions, float)):
                item["position"] = [float(pos[0]), float(pos[1])]
        if barrier_centers is not None:
            for vo, c in zip(data.get("barriers", []), np.asarray(barrier_centers, float)):
                vo["center"] = [float(c[0]), float(c[1])]
        if barrier_angles is not None:
            for vo, a in zip(data.get("barriers", []), np.asarray(barrier_angles, float)):
                vo["angle"] = float(a)
        if start is not None:
            data["workspace"]["start"] = [float(start[0]), float(start[1])]
        if bounds is not None:
            data["workspace"]["bounds"] = np.asarray(bounds, float).tolist()
        if obstacles is not None:
            for ob, poly in zip(data.get("obstacles", []), obstacles):
                ob["polygon"] = np.asarray(poly, float).tolist()
        return Scene.from_dict(data, source=self.source)

    def translated(self, offset: Sequence[float]) -> Scene:
        """The whole scene moved by ``offset`` metres.

        Bounds, start, items, obstacles, barriers (the schedule's
        too) and the robot's area all move.
        """
        d = np.asarray(offset, float)
        data = self.to_dict()
        data["workspace"]["bounds"] = (np.asarray(data["workspace"]["bounds"]) + d).tolist()
        data["workspace"]["start"] = (np.asarray(data["workspace"]["start"]) + d).tolist()
        for item in data["items"]:
            item["position"] = (np.asarray(item["position"]) + d).tolist()
        for ob in data.get("obstacles", []):
            ob["polygon"] = (np.asarray(ob["polygon"]) + d).tolist()
        for entry in [data, *data.get("schedule", [])]:
            for vo in entry.get("barriers", []):
                vo["center"] = (np.asarray(vo["center"]) + d).tolist()
        if "robot" in data:
            data["robot"]["area"] = (np.asarray(data["robot"]["area"]) + d).tolist()
        return Scene.from_dict(data, source=self.source)

    # --------------------------------------------------------------- geometry
    @property
    def bounds(self) -> np.ndarray:
        """``(2, 2)`` workspace bounds ``[[xmin, ymin], [xmax, ymax]]``, metres."""
        return np.asarray(self.spec.workspace.bounds, float)

    @property
    def start(self) -> np.ndarray:
        """``(2,)`` the human's start, metres."""
        return np.asarray(self.spec.workspace.start, float)

    @property
    def item_positions(self) -> np.ndarray:
        """``(M, 2)`` item centres, metres."""
        return np.array([item.position for item in self.spec.items], float)

    @property
    def clearance(self) -> float:
        """Metres by which obstacles are inflated for the human's path (``[human] clearance``)."""
        return float(self.spec.human.clearance)

    def goal_indices(self) -> list[int]:
        """For each subtask, the index of its item in :attr:`item_ids`."""
        position = {name: i for i, name in enumerate(self.item_ids)}
        return [position[name] for name in self.task.subtasks]

    def item_footprint(self, i: int) -> Polygon:
        """The footprint of item ``i`` (rotated rectangle or circle), metres."""
        item = self.spec.items[i]
        if item.shape == "circle":
            return ShapelyPoint(item.position).buffer(item.size[0] / 2, quad_segs=16)
        w, h = item.size
        corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
        a = math.radians(item.angle)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        return Polygon(corners @ rot.T + np.asarray(item.position))

    def static_polygons(self) -> list[np.ndarray]:
        """Static obstacles as counter-clockwise ``(n, 2)`` vertex arrays, metres."""
        out = []
        for ob in self.spec.obstacles:
            poly = shapely.geometry.polygon.orient(Polygon(ob.polygon), 1.0)
            out.append(np.asarray(poly.exterior.coords, float)[:-1])
        return out

    def barrier_groups(self) -> list[list[int]]:
        """Which barriers merge together (indices into ``barriers``)."""
        corners = self.to_batch().barrier_corners()[0].numpy()
        return [sorted(members) for members, _ in merge_barriers(corners)]

    def to_batch(self, dtype: torch.dtype = torch.float64) -> SceneBatch:
        """This scene as a batch of one layout."""
        return stack_scenes([self], dtype)

    def obstacle_shapes(self, clearance: float | None = None) -> list[Polygon]:
        """Static and merged barriers as shapely polygons, inflated by ``clearance``.

        Args:
            clearance: Metres; defaults to :attr:`clearance`.
        """
        c = self.clearance if clearance is None else clearance
        return [Polygon(v) for v in self.to_batch().polygons(c).to_numpy(0)]

    # ------------------------------------------------------------- validation
    def _check_items_and_task(self) -> None:
        seen: dict[str, int] = {}
        for i, item in enumerate(self.spec.items):
            if item.id in seen:
                raise ConfigError(self.source, f"items[{i}].id", f"duplicate item id {item.id!r} (also items[{seen[item.id]}])")
            seen[item.id] = i
        expected = ", ".join(map(repr, self.item_ids))
        for j, name in enumerate(self.spec.task.subtasks):
            if name not in seen:
                raise ConfigError(
                    self.source, f"task.subtasks[{j}]", f"unknown item {name!r} (expected one of: {expected})"
                )
        subtasks = set(self.spec.task.subtasks)
        for k, chain in enumerate(self.spec.task.precedence):
            for j, name in enumerate(chain):
                if name not in seen:
                    raise ConfigError(
                        self.source, f"task.precedence[{k}][{j}]", f"unknown item {name!r} (expected one of: {expected})"
                    )
                if name not in subtasks:
                    raise ConfigError(
                        self.source,
                        f"task.precedence[{k}][{j}]",
                        f"item {name!r} is not one of task.subtasks (expected a subtask)",
                    )

    def _check_state_count(self) -> None:
        """At most :data:`~legibml.task.MAX_STATES` task states, with the time and memory they would take."""
        mode = self.spec.task.start_mode
        count = self.task.state_count(mode)
        if count > MAX_STATES:
            raise ConfigError(self.source, "task.start_mode", f"with start_mode = {StartMode(mode).value!r} the task "
                              f"has {count:,} states (sets of completed subtasks and the last one; limit "
                              f"{MAX_STATES:,}): scoring one layout would take about {count * STATE_SECONDS:.0f} s and "
                              f"{count * STATE_MEGABYTES:,.0f} MB; add precedence, split the task, or start every "
                              "subtask at workspace.start (start_mode = 'fixed')")

    def _check_geometry(self) -> None:
        src = self.source
        area = box(*self.bounds.ravel())
        start = ShapelyPoint(self.start)
        if not area.covers(start):
            raise ConfigError(src, "workspace.start", f"{self.start.tolist()} lies outside workspace.bounds")
        statics = []
        for k, ob in enumerate(self.spec.obstacles):
            poly = Polygon(ob.polygon)
            if not poly.is_valid or poly.area <= 0:
                raise ConfigError(
                    src, f"obstacles[{k}].polygon", "expected a simple polygon with positive area (no self-crossing)"
                )
            if poly.intersection(area).area <= 0:
                raise ConfigError(src, f"obstacles[{k}].polygon", "lies wholly outside workspace.bounds")
            statics.append(poly)
        corners = self.to_batch().barrier_corners()[0].numpy()
        for k, rect in enumerate(corners):
            if Polygon(rect).intersection(area).area <= 0:
                raise ConfigError(src, f"barriers[{k}]", "lies wholly outside workspace.bounds")
        footprints = [self.item_footprint(i) for i in range(len(self.item_ids))]
        for i, fp in enumerate(footprints):
            field = f"items[{i}]"
            name = self.item_ids[i]
            if not area.covers(fp):
                raise ConfigError(src, field, f"item {name!r} lies (partly) outside workspace.bounds")
            if fp.distance(start) < self.clearance:
                raise ConfigError(src, field, f"item {name!r} lies within human.clearance = {self.clearance:g} m of "
                                  "workspace.start (expected the start clear of every item)")
            for j in range(i):
                if fp.intersection(footprints[j]).area > 0:
                    raise ConfigError(
                        src, field, f"item {name!r} overlaps item {self.item_ids[j]!r} (expected disjoint footprints)"
                    )
            for k, poly in enumerate(statics):
                if fp.intersection(poly).area > 0:
                    raise ConfigError(src, field, f"item {name!r} lies inside obstacles[{k}] (expected free space)")
        barriers = self.obstacle_shapes(0.0)[len(statics):]
        groups = self.barrier_groups() if barriers else []
        for i, fp in enumerate(footprints):
            for poly, members in zip(barriers, groups):
                if fp.intersection(poly).area > 0:
                    raise ConfigError(
                        src,
                        f"items[{i}]",
                        f"item {self.item_ids[i]!r} lies under barriers{members} (expected free space)",
                    )
        if self.spec.robot is not None:
            robot = Polygon(self.spec.robot.area)
            if not robot.is_valid or robot.area <= 0:
                raise ConfigError(src, "robot.area", "expected a simple polygon with positive area")
        self._check_reachable(area, statics, groups)

    def _check_reachable(self, area: Polygon, statics: list[Polygon], groups: list[list[int]]) -> None:
        src = self.source
        c = self.clearance
        grown = self.obstacle_shapes(c)
        names = [f"obstacles[{k}]" for k in range(len(statics))] + [f"barriers{g}" for g in groups]
        how = f" inflated by human.clearance = {c:g} m" if c > 0 else ""
        start = ShapelyPoint(self.start)
        for name, poly in zip(names, grown):
            if poly.contains(start):
                raise ConfigError(src, "workspace.start", f"{self.start.tolist()} lies inside {name}{how} (expected free space)")
        free = area.difference(shapely.union_all(grown)) if grown else area
        parts = list(getattr(free, "geoms", [free]))
        home = next((p for p in parts if p.covers(start)), None)
        for i, item in enumerate(self.spec.items):
            goal = ShapelyPoint(item.position)
            if home is not None and home.covers(goal):
                continue
            inside = [name for name, poly in zip(names, grown) if poly.contains(goal)]
            why = f"its centre lies inside {inside[0]}{how}" if inside else "obstacles enclose it"
            raise ConfigError(
                src, f"items[{i}]", f"no path from workspace.start reaches item {item.id!r}: {why} (expected a reachable goal)"
            )

    def __repr__(self) -> str:
        return f"Scene({self.source!r}, items={list(self.item_ids)}, task={self.task!r})"


def stack_scenes(scenes: Iterable[Scene], dtype: torch.dtype = torch.float64) -> SceneBatch:
    """Stack scenes of one structure into a :class:`SceneBatch`.

    Args:
        scenes: Scenes with the same item ids, the same number of virtual
            obstacles and the same static obstacle vertex counts.
        dtype: Floating dtype of the tensors.

    Raises:
        ValueError: The scenes differ in structure.
    """
    scenes = list(scenes)
    if not scenes:
        raise ValueError("stack_scenes needs at least one scene")
    first = scenes[0]
    statics0 = first.static_polygons()
    counts = [len(p) for p in statics0]
    vmax = max(counts, default=0)
    k = len(first.spec.barriers)
    bounds, starts, items, obstacles, centers, sizes, angles = [], [], [], [], [], [], []
    for sc in scenes:
        statics = sc.static_polygons()
        if sc.item_ids != first.item_ids or [len(p) for p in statics] != counts or len(sc.spec.barriers) != k:
            raise ValueError(f"scene {sc.source} differs in structure from {first.source}")
        bounds.append(sc.bounds)
        starts.append(sc.start)
        items.append(sc.item_positions)
        padded = np.zeros((len(statics), vmax, 2))
        for o, poly in enumerate(statics):
            padded[o, : len(poly)] = poly
        obstacles.append(padded)
        vos = sc.spec.barriers
        centers.append(np.array([v.center for v in vos], float).reshape(k, 2))
        sizes.append(np.array([v.size for v in vos], float).reshape(k, 2))
        angles.append(np.radians(np.array([v.angle for v in vos], float)).reshape(k))
    mask = np.zeros((len(counts), vmax), dtype=bool)
    for o, n in enumerate(counts):
        mask[o, :n] = True

    def t(x: list[np.ndarray]) -> torch.Tensor:
        return torch.as_tensor(np.stack(x), dtype=dtype)

    return SceneBatch(
        bounds=t(bounds),
        start=t(starts),
        items=t(items),
        obstacles=t(obstacles),
        obstacle_mask=torch.as_tensor(mask),
        barrier_centers=t(centers),
        barrier_sizes=t(sizes),
        barrier_angles=t(angles),
    )
