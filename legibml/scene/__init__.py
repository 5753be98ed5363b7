"""Scenes: workspace, items, obstacles, barriers and their schedule, task; file format and tensor view.

Each name is imported from its module on first use (PEP 562), so that
:mod:`legibml.scene.schema` (``legibml schema``) loads without torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from legibml.lazy import lazy_names

if TYPE_CHECKING:
    from legibml.scene.batch import Polygons, SceneBatch, merge_barriers
    from legibml.scene.schedule import Schedule, ScheduleEntry, done_names
    from legibml.scene.scene import Scene, stack_scenes
    from legibml.scene.schema import SceneSpec, json_schema

#: Each public name's module.
_MODULES = {"Polygons": "batch", "SceneBatch": "batch", "merge_barriers": "batch", "Schedule": "schedule",
            "ScheduleEntry": "schedule", "done_names": "schedule", "Scene": "scene", "stack_scenes": "scene",
            "SceneSpec": "schema", "json_schema": "schema"}


__getattr__ = lazy_names(__name__, _MODULES)


__all__ = ["Polygons", "Scene", "SceneBatch", "SceneSpec", "Schedule", "ScheduleEntry", "done_names", "json_schema",
           "merge_barriers", "stack_scenes"]
