"""Human motion models (G_H): the interface, the shortest-path baseline, and loading by name."""

from pathlib import Path

from legibml.human.arm import ArmChain
from legibml.human.features import FEATURES, Context
from legibml.human.learned import LearnedModel
from legibml.human.model import HumanModel, Observation, Paths
from legibml.human.shortest_path import ShortestPathModel

__all__ = [
    "FEATURES",
    "ArmChain",
    "Context",
    "HumanModel",
    "LearnedModel",
    "Observation",
    "Paths",
    "ShortestPathModel",
    "load_model",
]


def load_model(name: str | Path, clearance: float | None = None) -> HumanModel:
    """A human motion model by name or checkpoint path.

    Args:
        name: ``"shortest-path"``, or the path of a trained model
            (``models/walking.pt``; ``.pt`` files load with
            ``weights_only=True``).
        clearance: Metres by which obstacles are inflated; ``None`` keeps a
            trained model's own (0 for the shortest-path model).

    Raises:
        ValueError: The name is neither a known model nor a ``.pt`` path.
        ConfigError: The checkpoint is missing, corrupt or mismatched.
    """
    if str(name) == ShortestPathModel.name:
        return ShortestPathModel(clearance=0.0 if clearance is None else clearance)
    if str(name).endswith(".pt"):
        model = LearnedModel.load(name)
        if clearance is not None:
            model.clearance = float(clearance)
        return model
    raise ValueError(f"unknown human model {str(name)!r} (expected 'shortest-path' or a trained model's .pt path)")
