"""Human motion models (G_H): the interface, the shortest-path baseline, and loading by name."""

from legibml.human.arm import REACH_TOLERANCE, ArmChain, reach_shortfall
from legibml.human.features import FEATURES, Context
from legibml.human.learned import LearnedModel
from legibml.human.domain import ModelDomain
from legibml.human.frame import ModelFrame
from legibml.human.model import HumanModel, Observation, PlannedTrajectories
from legibml.human.perturbations import (
    densify,
    leaves_free_space,
    noisy_paths,
    perturbation_amplitude,
    perturbation_spread,
    smooth_perturbations,
)
from legibml.human.registry import HumanSetup, load_model, resolve_human
from legibml.human.shortest_path import ShortestPathModel

__all__ = [
    "FEATURES",
    "REACH_TOLERANCE",
    "ArmChain",
    "Context",
    "HumanModel",
    "HumanSetup",
    "LearnedModel",
    "ModelDomain",
    "ModelFrame",
    "Observation",
    "PlannedTrajectories",
    "ShortestPathModel",
    "densify",
    "leaves_free_space",
    "load_model",
    "noisy_paths",
    "perturbation_amplitude",
    "perturbation_spread",
    "reach_shortfall",
    "resolve_human",
    "smooth_perturbations",
]
