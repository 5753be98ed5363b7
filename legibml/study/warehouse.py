"""H3, the warehouse study: a worker carries parts from bins while a mobile robot checks the same bins.

An episode is one task with one simulated worker: a trip to each bin in a
valid order (each next bin chosen uniformly among the valid ones from the
episode's seeded numbers), each trip a walk from the repository to the bin
(which the robot's :class:`~legibml.predictor.GoalPredictor` watches, at
the recordings' rate), ``dwell_seconds`` at the bin, and the walk back (the
same walk reversed, not predicted: the robot knows the bin by then).

The robot (:class:`InventoryRobot`) inspects every bin once. It heads for
the first bin of its order not yet inspected that the worker is not
predicted to be heading to (during a walk out: the predictor's most likely
bin; at the bin and on the way back: the bin itself), on the shortest path
round the static obstacles inflated by its radius (AR barriers are
projected for people: the robot drives through them), at ``speed``, and
stops ``inspect_seconds`` at a bin. The robot replans whenever the
predictor's most likely bin changes during a walk out (``replans``), and
turns to another bin when its own becomes the predicted one. Measures: the
replans per trip, the robot's task time (until its last inspection ends,
the robot going on alone after the worker's last trip if it must), the
least distance between the worker and the robot, and the trips on which it
fell below :data:`NEAR` (near-collisions), every ``TICK`` seconds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from legibml.human import ShortestPathModel
from legibml.predictor import GoalPredictor
from legibml.scene import Scene
from legibml.study.people import Stream, fit_dimension
from legibml.study.reach import Reach, ReachRecorder
from legibml.task import Task

#: Metres under which the worker and the robot count as a near-collision.
NEAR = 0.5

#: Seconds between the positions at which the distance is taken and the robot moves.
TICK = 0.1

#: A robot's largest simulated time alone after the worker's last trip, seconds.
ALONE_LIMIT = 600.0


@dataclass
class RobotSettings:
    """The inventory robot.

    Attributes:
        speed: m/s.
        radius: Metres by which it keeps clear of static obstacles.
        inspect_seconds: Seconds it stops at a bin.
        dwell_seconds: Seconds the worker stays at a bin before walking back.
        start: Where it starts, metres (``None``: the centroid of the scene's ``[robot] area``).
    """

    speed: float = 0.8
    radius: float = 0.35
    inspect_seconds: float = 3.0
    dwell_seconds: float = 2.0
    start: tuple[float, float] | None = None


class InventoryRobot:
    """The robot's state and rules (the module docstring)."""

    def __init__(self, scene: Scene, settings: RobotSettings) -> None:
        self.settings = settings
        batch = scene.to_batch()
        self._batch = batch.replace(barrier_active=torch.zeros(batch.barrier_centers.shape[:2], dtype=torch.bool))
        self._planner = ShortestPathModel(settings.radius)
        self.bins = scene.item_positions.astype(np.float64)
        if settings.start is not None:
            start = np.asarray(settings.start, dtype=np.float64)
        elif scene.spec.robot is not None:
            start = np.asarray(scene.spec.robot.area, dtype=np.float64).mean(0)
        else:
            raise ValueError(f"{scene.source}: the warehouse robot needs a start: give one or a [robot] area")
        self.position = start
        self.inspected: set[int] = set()
        self.target: int | None = None
        self._path: np.ndarray | None = None
        self._inspecting_until = -np.inf
        self.finished_at: float | None = None

    def choose(self, excluded: int | None, now: float) -> None:
        """Head for the first uninspected bin other than ``excluded`` (keeping the current one if allowed)."""
        if now < self._inspecting_until:
            return
        if self.target is not None and self.target != excluded and self.target not in self.inspected:
            return
        target = next((i for i in range(len(self.bins)) if i not in self.inspected and i != excluded), None)
        if target != self.target:
            self.target = target
            self._path = None if target is None else self._plan(target)

    def _plan(self, target: int) -> np.ndarray:
        source = torch.as_tensor(self.position, dtype=torch.float64)[None, None]
        goal = torch.as_tensor(self.bins[target], dtype=torch.float64)[None, None]
        with torch.no_grad():
            paths = self._planner.plan(self._batch, source, goal)
        if not bool(paths.reachable[0, 0, 0]):
            raise ValueError(f"the robot cannot reach bin {target} from {self.position.tolist()}")
        waypoints = paths.waypoints[0, 0, 0].numpy()
        keep = np.concatenate([[True], np.linalg.norm(np.diff(waypoints, axis=0), axis=1) > 1e-12])
        return waypoints[keep][1:]  # the corners still ahead

    def advance(self, now: float, dt: float, excluded: int | None) -> None:
        """Move (or inspect) for ``dt`` seconds ending at ``now + dt``."""
        self.choose(excluded, now)
        if now < self._inspecting_until or self.target is None or self._path is None:
            return
        step = self.settings.speed * dt
        while step > 0 and len(self._path):
            offset = self._path[0] - self.position
            gap = float(np.linalg.norm(offset))
            if gap <= step:
                self.position = self._path[0].copy()
                self._path = self._path[1:]
                step -= gap
            else:
                self.position = self.position + offset * (step / gap)
                step = 0.0
        if not len(self._path):  # at the bin
            self.inspected.add(self.target)
            self._inspecting_until = now + dt + self.settings.inspect_seconds
            if len(self.inspected) == len(self.bins):
                self.finished_at = self._inspecting_until
            self.target, self._path = None, None


@dataclass
class WarehouseEpisode:
    """One task's measures.

    Attributes:
        reaches: What the robot saw of each walk out: its commitments and replans (the most likely bin's changes).
        min_distances: Per trip (out, dwell and back), the least worker–robot distance, metres.
        robot_task_time: Seconds until the robot's last inspection ends.
    """

    reaches: list[Reach] = field(default_factory=list)
    min_distances: list[float] = field(default_factory=list)
    robot_task_time: float = 0.0

    @property
    def replans(self) -> list[int]:
        """Per trip, the changes of the most likely bin during the walk out (each a replan)."""
        return [reach.changes for reach in self.reaches]

    @property
    def near_collisions(self) -> int:
        """Trips on which the distance fell below :data:`NEAR`."""
        return sum(d < NEAR for d in self.min_distances)


def _positions_at(t: np.ndarray, points: np.ndarray, times: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(times, t, points[:, j]) for j in range(2)], 1)


def run_episode(predictor: GoalPredictor, task: Task, scene: Scene, streams: Callable[[int, int], Stream],
                choices: np.ndarray, settings: RobotSettings) -> WarehouseEpisode:
    """Simulate one task's trips with the robot inspecting the bins.

    Args:
        predictor: The robot's predictor (its task is restarted, and its belief about the person).
        task: The task (subtasks in the scene's item order).
        scene: The layout (its static obstacles and bins for the robot).
        streams: ``(trip, bin index) → stream`` of the worker's walk out.
        choices: ``(trips,)`` uniform numbers in ``[0, 1)`` choosing each next bin among the valid ones.
        settings: The robot.
    """
    predictor.restart_task()
    predictor.new_person()  # each episode is another person: their β is learned afresh over their reaches
    robot = InventoryRobot(scene, settings)
    names = task.subtasks
    items = {name: i for i, name in enumerate(scene.item_ids)}
    episode = WarehouseEpisode()
    now, done, trip = 0.0, 0, 0
    while done != task.full:
        valid = [i for i in range(task.size) if (task.valid_goals(done) >> i) & 1]
        goal = valid[min(int(choices[trip] * len(valid)), len(valid) - 1)]
        bin_index = items[names[goal]]
        t, points = streams(trip, goal)
        planar = points[:, :2]
        observed = fit_dimension(points, predictor.dim)
        predictor.reset(observed[0], float(t[0]))
        recorder = ReachRecorder(start=float(t[0]))
        nearest = np.inf
        for k in range(1, len(t)):
            belief = predictor.update(float(t[k]), observed[k])
            recorder.belief(float(t[k]), belief.committed, belief.most_likely)
            predicted = items.get(belief.most_likely) if belief.most_likely is not None else None
            ticks = np.arange(t[k - 1], t[k], TICK)
            worker = _positions_at(t, planar, np.append(ticks[1:], t[k]))
            for j, at in enumerate(ticks):
                dt = (ticks[j + 1] if j + 1 < len(ticks) else t[k]) - at
                robot.advance(now + at, dt, predicted)
                nearest = min(nearest, float(np.linalg.norm(worker[j] - robot.position)))
        walked = float(t[-1] - t[0])
        back_t = (t[-1] - t[::-1]) + walked + settings.dwell_seconds
        away = np.concatenate([[walked], back_t])
        path_back = np.concatenate([planar[-1:], planar[::-1]])
        ticks = np.arange(walked, away[-1], TICK)
        worker = _positions_at(away, path_back, np.append(ticks[1:], away[-1]))
        for j, at in enumerate(ticks):
            dt = (ticks[j + 1] if j + 1 < len(ticks) else away[-1]) - at
            robot.advance(now + at, dt, bin_index)
            nearest = min(nearest, float(np.linalg.norm(worker[j] - robot.position)))
        predictor.complete(names[goal])
        done |= 1 << goal
        now += float(away[-1])
        reach = recorder.close(names[goal], float(t[-1]))
        assert reach is not None  # a stream lasts at least one sample interval
        episode.reaches.append(reach)
        episode.min_distances.append(nearest)
        trip += 1
    alone = now
    while robot.finished_at is None and alone - now < ALONE_LIMIT:
        robot.advance(alone, TICK, None)
        alone += TICK
    episode.robot_task_time = robot.finished_at if robot.finished_at is not None else float("inf")
    return episode
