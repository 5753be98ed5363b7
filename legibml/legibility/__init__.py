"""The legibility metric and the task objective (seed, Sec. 3.1–3.2)."""

from legibml.legibility.objective import Evaluation, StateGroup, TaskObjective
from legibml.legibility.posterior import env_legibility, goal_log_posterior, goal_posterior, margin, smooth_env_legibility
from legibml.legibility.reference import enumerated_objective, step_legibility

__all__ = [
    "Evaluation",
    "StateGroup",
    "TaskObjective",
    "enumerated_objective",
    "env_legibility",
    "goal_log_posterior",
    "goal_posterior",
    "margin",
    "smooth_env_legibility",
    "step_legibility",
]
