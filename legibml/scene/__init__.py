"""Scenes: workspace, items, obstacles, barriers and their schedule, task; file format and tensor view."""

from legibml.scene.batch import Polygons, SceneBatch, merge_barriers
from legibml.scene.schedule import Schedule, ScheduleEntry, done_names
from legibml.scene.scene import Scene, stack_scenes
from legibml.scene.schema import SceneSpec, json_schema

__all__ = ["Polygons", "Scene", "SceneBatch", "SceneSpec", "Schedule", "ScheduleEntry", "done_names", "json_schema",
           "merge_barriers", "stack_scenes"]
