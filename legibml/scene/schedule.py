"""Schedules: the barriers shown in each task state (a scene file's ``[[schedule]]`` table).

AR barriers can be reconfigured as the task progresses (Tung et al. 2023, Sec. 4.2:
"dynamic barriers"). What a display knows of the task's progress
is the set of completed subtasks, so a schedule maps such sets to barrier
sets: entry ``k`` of ``[[schedule]]`` lists the completed subtasks
``done`` (item ids) and the ``barriers`` shown from the moment
exactly those are completed until the next one is. A state without an entry
shows the scene's top-level ``barriers``, so a scene without a
schedule is the static case.

Each entry must name a reachable task state (a down-set of the precedence
order, e.g. not ``{C}`` when ``A`` precedes ``C``), once; its barriers obey
the rules of a scene's own (inside the workspace, off every item and the
start, every goal reachable), checked by building the scene that shows
them. Errors name the file and the entry's field.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from legibml.errors import ConfigError
from legibml.task import mask_indices

if TYPE_CHECKING:
    from legibml.scene.scene import Scene


@dataclass(frozen=True)
class ScheduleEntry:
    """One task state's barriers.

    Attributes:
        done: Bitmask of the completed subtasks (bit ``i``: ``task.subtasks[i]``).
        scene: The scene as it looks in this state: its
            ``barriers`` are the entry's, and it has no schedule.
    """

    done: int
    scene: Scene


class Schedule:
    """A scene's barriers by task state, validated.

    Args:
        scene: The scene whose ``spec.schedule`` is read (its task, items and
            geometry already validated).

    Raises:
        ConfigError: An unknown or repeated subtask in a ``done`` list, a
            ``done`` set that no valid ordering passes through, two entries
            for one set, or barriers that break a scene's rules in that
            state (outside the workspace, on an item or the start, cutting
            a goal off).

    Attributes:
        entries: One per ``[[schedule]]`` entry, in file order.
    """

    def __init__(self, scene: Scene) -> None:
        self._scene = scene
        entries: list[ScheduleEntry] = []
        seen: dict[int, int] = {}
        reachable = set(scene.task.down_sets())
        for k, spec in enumerate(scene.spec.schedule or []):
            done = self._done(k, spec.done)
            if done not in reachable:
                raise ConfigError(scene.source, f"schedule[{k}].done",
                                  f"{_names(scene, done)} is not a reachable task state (it breaks "
                                  f"task.precedence: every subtask's predecessors must be done too)")
            if done in seen:
                raise ConfigError(scene.source, f"schedule[{k}].done",
                                  f"{_names(scene, done)} already has an entry, schedule[{seen[done]}] "
                                  "(expected one entry per task state)")
            seen[done] = k
            entries.append(ScheduleEntry(done, self._state_scene(k, [v.model_dump(mode="json")
                                                                      for v in spec.barriers])))
        self.entries: tuple[ScheduleEntry, ...] = tuple(entries)

    def _done(self, k: int, names: list[str]) -> int:
        """The bitmask of entry ``k``'s ``done`` list."""
        scene = self._scene
        index = scene.task.index
        mask = 0
        for j, name in enumerate(names):
            field = f"schedule[{k}].done[{j}]"
            if name not in index:
                raise ConfigError(scene.source, field, f"unknown subtask {name!r} "
                                  f"(expected one of: {', '.join(map(repr, scene.task.subtasks))})")
            if (mask >> index[name]) & 1:
                raise ConfigError(scene.source, field, f"subtask {name!r} is listed twice")
            mask |= 1 << index[name]
        return mask

    def _state_scene(self, k: int, barriers: list[dict[str, Any]]) -> Scene:
        """The scene showing entry ``k``'s barriers, its errors renamed to the entry's fields."""
        scene = self._scene
        data = scene.to_dict()
        data.pop("schedule", None)
        data["barriers"] = barriers
        try:
            return type(scene).from_dict(data, source=scene.source)
        except ConfigError as exc:
            if exc.field.startswith("barriers"):
                raise ConfigError(scene.source, f"schedule[{k}].{exc.field}", exc.message) from None
            raise ConfigError(scene.source, f"schedule[{k}].barriers",
                              f"in this state, {exc.field}: {exc.message}") from None

    def __len__(self) -> int:
        return len(self.entries)

    def scene_for(self, done: int) -> Scene:
        """The scene as shown once exactly the subtasks in bitmask ``done`` are completed."""
        for entry in self.entries:
            if entry.done == done:
                return entry.scene
        return self._scene

    def classes(self) -> list[tuple[frozenset[int], Scene]]:
        """The reachable task states grouped by the barriers they show.

        Returns:
            ``(done sets, scene)`` pairs that partition the task's reachable
            sets of completed subtasks (bitmasks): first the sets showing the
            top-level barriers (those without an entry, and entries
            with the same barriers), then one pair per other distinct barrier
            set in file order. Each scene shows that pair's barriers. A
            schedule whose every entry repeats the top-level barriers is one
            pair holding every set.
        """
        scene = self._scene
        keys: dict[tuple[Any, ...], int] = {_barrier_key(scene): 0}
        members: list[set[int]] = [set()]
        scenes: list[Scene] = [scene]
        scheduled = {entry.done: entry for entry in self.entries}
        for done in scene.task.down_sets():
            entry = scheduled.get(done)
            key = _barrier_key(scene if entry is None else entry.scene)
            if key not in keys:
                assert entry is not None
                keys[key] = len(scenes)
                members.append(set())
                scenes.append(entry.scene)
            members[keys[key]].add(done)
        return [(frozenset(m), s) for m, s in zip(members, scenes) if m]


def done_names(scene: Scene, done: int) -> list[str]:
    """The item ids of the subtasks in bitmask ``done``, in the task's order."""
    return [scene.task.subtasks[i] for i in mask_indices(done)]


def _names(scene: Scene, done: int) -> str:
    return "{" + ", ".join(done_names(scene, done)) + "}"


def _barrier_key(scene: Scene) -> tuple[Any, ...]:
    """The barriers of a scene as a hashable value (equal exactly when the barriers are)."""
    return tuple((tuple(v.center), tuple(v.size), v.angle) for v in scene.spec.barriers)
