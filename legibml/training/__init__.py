"""Training human motion models by inverse optimal control."""

from legibml.training.config import TrainingConfig, load_training_config
from legibml.training.ioc import IOCFit, IOCProblem, fit_ioc, fit_weights
from legibml.training.job import TrainingResult, train

__all__ = [
    "IOCFit",
    "IOCProblem",
    "TrainingConfig",
    "TrainingResult",
    "fit_ioc",
    "fit_weights",
    "load_training_config",
    "train",
]
