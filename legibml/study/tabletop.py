"""H1, the tabletop study: a person and a Sawyer take turns placing cubes while the robot watches the reaches.

An episode is one task with one simulated person. On each of the person's
turns they choose their next cube among those valid now (uniformly, from
the episode's seeded numbers) and reach for it; the robot runs the
:class:`~legibml.predictor.GoalPredictor` on the reach's samples as they
arrive (:func:`watch`). The robot's next pick must be valid once the
person's cube is done, so it needs the person's goal:

* once the belief commits to a cube ``c``, the robot starts picking the
  first cube of the task's order valid after ``c`` (and not ``c``);
* if the commitment switches, or the reach ends at another cube than the
  robot assumed, a pick that is no longer valid is undone: the arm returns
  (as long as it had moved) and starts the right pick;
* with no commitment, it starts when the reach ends.

The person places their cube (``place_seconds``) and waits for the robot's
step (``pick_seconds``) before their next turn. Per reach: the time and
fraction of the reach's duration until the first correct commitment (the
whole reach if none), whether the first commitment was wrong, the
commitments to a wrong cube, and whether the belief never committed. Per
task: the robot's idle time (the task's duration less the robot's motion)
and the time both move at once (the person's reach and placement while the
robot moves), the objective halves of H1 and H2.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from legibml.predictor import GoalPredictor
from legibml.study.people import Stream, fit_dimension
from legibml.study.reach import Reach, ReachRecorder
from legibml.task import Task


def watch(predictor: GoalPredictor, stream: Stream, goal: str) -> Reach:
    """Feed a reach's samples to the predictor as they arrive and record its commitments.

    The reach begins at its first sample (:meth:`GoalPredictor.reset` with the start); the predictor is told
    nothing else until the reach ends.
    """
    t, points = stream
    points = fit_dimension(points, predictor.dim)
    predictor.reset(points[0], float(t[0]))
    recorder = ReachRecorder(start=float(t[0]))
    for k in range(1, len(t)):
        belief = predictor.update(float(t[k]), points[k])
        recorder.belief(float(t[k]), belief.committed, belief.most_likely)
    reach = recorder.close(goal, float(t[-1]))
    assert reach is not None  # a stream lasts at least one sample interval
    return reach


@dataclass
class TurnTaking:
    """The robot's side of the tabletop task.

    Attributes:
        pick_seconds: The robot's pick and place of one cube.
        place_seconds: The person's placing of the cube they reached for, after the reach.
    """

    pick_seconds: float = 4.0
    place_seconds: float = 1.0


@dataclass
class TabletopEpisode:
    """One task's measures.

    Attributes:
        reaches: The person's reaches, in order.
        task_time: From the first reach's start to the last step's end, seconds.
        robot_idle: The task's duration less the robot's motion (picks and undone picks), seconds.
        both_moving: Time the person (reaching or placing) and the robot move at once, seconds.
        undone: Robot picks undone because the person's goal was not the one assumed.
    """

    reaches: list[Reach] = field(default_factory=list)
    task_time: float = 0.0
    robot_idle: float = 0.0
    both_moving: float = 0.0
    undone: int = 0


def _first_valid(task: Task, done: int, exclude: int | None = None) -> int | None:
    valid = task.valid_goals(done)
    for i in range(task.size):
        if (valid >> i) & 1 and i != exclude:
            return i
    return None


def _overlap(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> float:
    return sum(max(0.0, min(a1, b1) - max(a0, b0)) for a0, a1 in a for b0, b1 in b)


def run_episode(predictor: GoalPredictor, task: Task, streams: Callable[[int, int], Stream],
                choices: np.ndarray, robot: TurnTaking) -> TabletopEpisode:
    """Simulate one task, the person first, turns alternating.

    Args:
        predictor: The robot's predictor (its task is restarted, and its belief about the person).
        task: The task (subtasks in the predictor's goal order).
        streams: ``(step, goal index) → stream`` of the person's ``step``-th reach to that subtask.
        choices: ``(steps,)`` uniform numbers in ``[0, 1)`` choosing the person's cube among the valid ones.
        robot: The robot's timing.
    """
    predictor.restart_task()
    predictor.new_person()  # each episode is another person: their β is learned afresh over their reaches
    names = task.subtasks
    index = {name: i for i, name in enumerate(names)}
    done = 0
    clock = 0.0  # when the person may begin the next reach
    human: list[tuple[float, float]] = []
    motion: list[tuple[float, float]] = []
    episode = TabletopEpisode()
    step = 0
    while done != task.full:
        valid = [i for i in range(task.size) if (task.valid_goals(done) >> i) & 1]
        goal = valid[min(int(choices[step] * len(valid)), len(valid) - 1)]
        start = clock
        reach = watch(predictor, streams(step, goal), names[goal])
        episode.reaches.append(reach)
        end = start + reach.duration
        human.append((start, end + robot.place_seconds))
        done |= 1 << goal
        predictor.complete(names[goal])
        clock = end + robot.place_seconds
        if done == task.full:
            episode.task_time = clock
            break
        # The robot's step: follow the commitments during the reach, then the truth at its end.
        before = done & ~(1 << goal)
        pick: int | None = None
        since = 0.0  # when the robot began its current pick (or is free to begin one)
        for at, believed in [(start + t, index[g]) for t, g in reach.commitments] + [(end, goal)]:
            if pick is not None and _still_valid(task, before, believed, pick):
                continue
            if pick is not None:  # undo the pick: the arm returns as long as it had moved
                moved = max(0.0, at - since)
                motion.append((since, at + moved))
                episode.undone += 1
                since = at + moved
            pick = _first_valid(task, before | (1 << believed), exclude=believed)
            since = max(since, at)
        assert pick is not None  # the task is not full, so some subtask is valid after the person's
        finish = since + robot.pick_seconds
        motion.append((since, finish))
        done |= 1 << pick
        predictor.complete(names[pick])
        clock = max(clock, finish)
        step += 1
        episode.task_time = clock
    moved = sum(b - a for a, b in _union(motion))
    episode.robot_idle = episode.task_time - moved
    episode.both_moving = _overlap(human, _union(motion))
    return episode


def _still_valid(task: Task, before: int, human_goal: int, pick: int) -> bool:
    """Whether the robot's ``pick`` is valid once ``human_goal`` is done after the subtasks in ``before``."""
    after = before | (1 << human_goal)
    return pick != human_goal and bool((task.valid_goals(after) >> pick) & 1)


def _union(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    for a, b in sorted(i for i in intervals if i[1] > i[0]):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out
