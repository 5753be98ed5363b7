"""The study kit: H1 / H3's per-reach measures from a lab's own sessions.

Two kinds of log:

* **JSON lines**, as ``legibml predict`` consumes and emits them, in order
  (a session's requests and replies interleaved, e.g. both sides of the
  stream tee'd into one file): an observation ``{"t", "position"}`` and
  the belief it got, ``{"complete": id}`` (the subtask done: the reach's
  true goal), ``{"reset": true}``, acknowledgements and errors (skipped).
* **ROS 2 bags** (``.mcap`` or ``.db3``, read with ``rosbags``, no ROS
  install): the person's poses on a topic (``geometry_msgs/PoseStamped``,
  ``PointStamped``, or ``TransformStamped`` in ``/tf``'s
  ``tf2_msgs/TFMessage`` for a named child frame), the goals completed on
  another (``std_msgs/String``, the goal's id), and optionally the robot's
  replan messages on a third (any type: each message counts). The poses are
  streamed through a :class:`~legibml.predictor.GoalPredictor` (the
  scene's goals and task, the model given), as ``legibml predict`` would.

A reach runs from its first belief that is reaching (or its first
observation after a completion) to the completion of its goal; its
measures are those of :class:`~legibml.study.reach.Reach`: the time and
fraction of its duration until the first correct commitment, a wrong first
commitment, none, and the replans (the most likely goal's changes, or the
robot's own replan messages where their topic is given).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from legibml.errors import ConfigError
from legibml.predictor import GoalPredictor
from legibml.study.statistics import bootstrap_mean
from legibml.study.reach import Reach, ReachRecorder


def reaches_from_lines(lines: Iterable[str], source: str = "<log>") -> list[Reach]:
    """The reaches of a JSON-lines session log (the module docstring).

    Raises:
        ConfigError: A line that is not a JSON object (naming the file and line).
    """
    reaches: list[Reach] = []
    current = ReachRecorder()
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            message = json.loads(line)
        except ValueError as exc:
            raise ConfigError(source, f"line {number}", f"not JSON ({exc})") from None
        if not isinstance(message, dict):
            raise ConfigError(source, f"line {number}", "expected a JSON object")
        if "probabilities" in message and "t" in message:
            current.belief(float(message["t"]), message.get("committed"), message.get("most_likely"),
                           bool(message.get("reaching", True)))
        elif "complete" in message:
            reach = current.close(str(message["complete"]))
            if reach is not None:
                reaches.append(reach)
            current = ReachRecorder()
        elif message.get("reset") is True and "goals" not in message:  # a reset request, not its acknowledgement
            current = ReachRecorder()
    return reaches


def _pose(message: Any, msgtype: str, child: str | None) -> Iterator[tuple[float, np.ndarray]]:
    """``(t, position)`` of the poses in one message."""
    if msgtype == "tf2_msgs/msg/TFMessage":
        for transform in message.transforms:
            if child is None or transform.child_frame_id == child:
                yield from _pose(transform, "geometry_msgs/msg/TransformStamped", None)
        return
    stamp = message.header.stamp
    t = stamp.sec + 1e-9 * stamp.nanosec
    if msgtype == "geometry_msgs/msg/PoseStamped":
        p = message.pose.position
    elif msgtype == "geometry_msgs/msg/PointStamped":
        p = message.point
    elif msgtype == "geometry_msgs/msg/TransformStamped":
        p = message.transform.translation
    else:
        raise ValueError(f"poses of type {msgtype} are not read (PoseStamped, PointStamped, TransformStamped, /tf)")
    yield t, np.array([p.x, p.y, p.z], dtype=np.float64)


def reaches_from_bag(path: str | Path, predictor: GoalPredictor, topic: str, goal_topic: str,
                     replan_topic: str | None = None, child_frame: str | None = None) -> list[Reach]:
    """The reaches of a ROS 2 bag's session, its poses streamed through ``predictor`` (the module docstring).

    Raises:
        ConfigError: The bag cannot be read, or a topic is not in it.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises its own errors for a missing or unreadable bag
        raise ConfigError(path, "", f"cannot read the bag ({exc})") from None
    try:
        topics = {c.topic for c in reader.connections}
        for name, wanted in (("--topic", topic), ("--goal-topic", goal_topic), ("--replan-topic", replan_topic)):
            if wanted is not None and wanted not in topics:
                raise ConfigError(path, name, f"no topic {wanted!r} in the bag (it has {', '.join(sorted(topics))})")
        connections = [c for c in reader.connections if c.topic in {topic, goal_topic, replan_topic}]
        events: list[tuple[float, int, str, Any]] = []
        for connection, timestamp, raw in reader.messages(connections=connections):
            message = reader.deserialize(raw, connection.msgtype)
            if connection.topic == topic:
                for t, position in _pose(message, connection.msgtype, child_frame):
                    events.append((t, 1, "pose", position))
            elif connection.topic == goal_topic:
                events.append((timestamp * 1e-9, 0, "goal", str(getattr(message, "data", message))))
            else:
                events.append((timestamp * 1e-9, 2, "replan", None))
    finally:
        reader.close()
    events.sort(key=lambda e: (e[0], e[1]))
    reaches: list[Reach] = []
    current = ReachRecorder()
    last = -math.inf
    for t, _, kind, value in events:
        if kind == "goal":
            reach = current.close(value, robot=replan_topic is not None)
            if reach is not None:
                reaches.append(reach)
            if value in predictor.goals:
                predictor.complete(value)
            else:  # a goal the task does not allow now (or unknown): the reach ends all the same
                predictor.reset()
            current = ReachRecorder()
        elif kind == "replan":
            current.replans += current.start is not None
        elif t > last:
            belief = predictor.update(t, value[:predictor.dim])
            current.belief(t, belief.committed, belief.most_likely, belief.reaching)
            last = t
    return reaches


def log_report(reaches: list[Reach], sessions: int, seed: int = 0) -> dict[str, Any]:
    """The measures of a lab's reaches, with 95 % bootstrap intervals over the reaches.

    Raises:
        ValueError: No reach was found.
    """
    if not reaches:
        raise ValueError("no complete reach in the logs (each needs beliefs and then its goal's completion)")
    return {
        "study": "logs", "sessions": sessions, "reaches": len(reaches),
        "time_to_correct_commit": bootstrap_mean([r.time_to_correct for r in reaches], seed).to_json(),
        "fraction_at_correct_commit": bootstrap_mean([r.fraction_at_correct for r in reaches], seed).to_json(),
        "wrong_commit_rate": float(np.mean([r.wrong_first for r in reaches])),
        "no_commit_rate": float(np.mean([not r.commitments for r in reaches])),
        "replans_per_trip": bootstrap_mean([r.changes for r in reaches], seed).to_json(),
    }
