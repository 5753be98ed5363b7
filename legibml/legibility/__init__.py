"""The legibility metric, the task objective (Tung et al. 2023, Sec. 3.1–3.2) and goal-prediction accuracy."""

from legibml.legibility.accuracy import (
    PredictionAccuracy,
    prediction_accuracy,
    sampled_prediction_accuracy,
    true_goal_weights,
)
from legibml.legibility.objective import Evaluation, StateGroup, TaskObjective
from legibml.legibility.schedule_objective import ScheduleObjective
from legibml.legibility.score import SceneScore, score_scene
from legibml.legibility.posterior import (
    env_legibility,
    exact_env_legibility,
    goal_log_posterior,
    goal_posterior,
    margin,
    smooth_env_legibility,
)

__all__ = [
    "Evaluation",
    "PredictionAccuracy",
    "SceneScore",
    "ScheduleObjective",
    "StateGroup",
    "TaskObjective",
    "env_legibility",
    "exact_env_legibility",
    "goal_log_posterior",
    "goal_posterior",
    "margin",
    "prediction_accuracy",
    "sampled_prediction_accuracy",
    "score_scene",
    "smooth_env_legibility",
    "true_goal_weights",
]
