"""A slow, literal reference of the task objective, for tests and benchmarks.

:func:`enumerated_objective` reads the seed's eq. 4 literally: it loops over
scenes, enumerates every valid ordering of the task, and at every step of
every ordering asks the human model for the paths from the step's start to
the valid goals and computes Dragan's posterior and EnvLegibility with plain
Python floats. It shares nothing with :class:`~legibml.legibility.TaskObjective`
but the human model, so the two agreeing checks the state dynamic programme,
the weights and the batched posterior. Its cost grows with the number of
orderings (factorially); do not use it for search.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from legibml.human import HumanModel
from legibml.scene import Scene
from legibml.task import RobotPolicy, StartMode, mask_indices


def step_legibility(
    scene: Scene, model: HumanModel, start: Sequence[float], valid: Sequence[int]
) -> float:
    """Σ over the valid goals of Σ over fractions of EnvLegibility, for one step.

    Args:
        scene: The layout (its task, items and legibility settings).
        model: The human motion model.
        start: ``(2,)`` where the human starts this step, metres.
        valid: Subtask indices of the valid goals 𝒢.

    Returns:
        The step's contribution to the objective.
    """
    leg = scene.spec.legibility
    items = scene.item_positions[[scene.goal_indices()[g] for g in valid]]
    batch = scene.to_batch()
    goals = torch.as_tensor(items, dtype=torch.float64)[None]
    src = torch.as_tensor(start, dtype=torch.float64).reshape(1, 1, 2)
    fractions = torch.tensor(leg.fractions, dtype=torch.float64)
    with torch.no_grad():
        paths = model.plan(batch, src, goals)
        obs = model.observe(batch, paths, fractions)
        n, f = len(valid), len(leg.fractions)
        d = obs.points.shape[-1]
        heading = None if obs.heading is None else obs.heading.reshape(1, n * f, d)
        from_q = model.cost_to_go(batch, obs.points.reshape(1, n * f, d), goals, heading=heading).reshape(n, f, n)
    cost_s = paths.cost[0, 0].tolist()
    total = 0.0
    for g in range(n):
        for j in range(f):
            if not math.isfinite(cost_s[g]):
                total -= leg.penalty
                continue
            prefix = float(obs.cost[0, 0, g, j])
            logits = [
                -leg.beta * (prefix + float(from_q[g, j, h]) - cost_s[h]) if math.isfinite(cost_s[h]) else -math.inf
                for h in range(n)
            ]
            top = max(logits)
            weights = [math.exp(x - top) if x > -math.inf else 0.0 for x in logits]
            z = sum(weights)
            probs = [w / z for w in weights]
            rival = max((probs[h] for h in range(n) if h != g), default=0.0)
            total += probs[g] - rival if probs[g] > rival else -leg.penalty
    return total


def enumerated_objective(scenes: Sequence[Scene], model: HumanModel) -> list[float]:
    """The task objective of each scene by enumerating every valid ordering.

    Args:
        scenes: Layouts (each with its own task and settings).
        model: The human motion model.

    Returns:
        One objective per scene, as floats: with turn-taking, the sum over
        the human's steps of each ordering, weighted by the probability of
        the robot's choices in it.
    """
    out = []
    for scene in scenes:
        task = scene.task
        previous = scene.spec.task.start_mode is StartMode.PREVIOUS_GOAL
        positions = scene.item_positions[scene.goal_indices()]
        turns = scene.turns
        total = 0.0
        for ordering in task.orderings():
            done = 0
            start = scene.start
            weight, score = 1.0, 0.0
            for step, subtask in enumerate(ordering):
                valid = mask_indices(task.valid_goals(done))
                if turns.human_moves(step):
                    score += step_legibility(scene, model, start, valid)
                elif turns.robot_policy is RobotPolicy.UNIFORM:
                    weight /= len(valid)
                done |= 1 << subtask
                if previous:
                    start = positions[subtask]
            total += weight * score
        out.append(total)
    return out
