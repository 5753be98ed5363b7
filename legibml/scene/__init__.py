"""Scenes: workspace, items, obstacles, barriers and their schedule, task; file format and tensor view.

Each name is imported from its module on first use (PEP 562), so that
:mod:`legibml.scene.schema` (``legibml schema``) loads without torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from legibml.scene.batch import Polygons, SceneBatch, merge_barriers
    from legibml.scene.schedule import Schedule, ScheduleEntry, done_names
    from legibml.scene.scene import Scene, stack_scenes
    from legibml.scene.schema import SceneSpec, json_schema

#: Each public name's module.
_MODULES = {"Polygons": "batch", "SceneBatch": "batch", "merge_barriers": "batch", "Schedule": "schedule",
            "ScheduleEntry": "schedule", "done_names": "schedule", "Scene": "scene", "stack_scenes": "scene",
            "SceneSpec": "schema", "json_schema": "schema"}


def __getattr__(name: str) -> object:
    """A public name, imported from its module on first use (and kept here for the next)."""
    if name not in _MODULES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = globals()[name] = getattr(importlib.import_module(f"{__name__}.{_MODULES[name]}"), name)
    return value


__all__ = ["Polygons", "Scene", "SceneBatch", "SceneSpec", "Schedule", "ScheduleEntry", "done_names", "json_schema",
           "merge_barriers", "stack_scenes"]
