"""Human motion models (G_H): the interface, the shortest-path baseline, and loading by name."""

from legibml.human.model import HumanModel, Observation, Paths
from legibml.human.shortest_path import ShortestPathModel

__all__ = ["HumanModel", "Observation", "Paths", "ShortestPathModel", "load_model"]


def load_model(name: str, clearance: float = 0.0) -> HumanModel:
    """A human motion model by name.

    Args:
        name: ``"shortest-path"`` (trained models arrive with the learned
            model; their checkpoints load by path).
        clearance: Metres by which obstacles are inflated.

    Raises:
        ValueError: The name is not a known model.
    """
    if name == ShortestPathModel.name:
        return ShortestPathModel(clearance=clearance)
    raise ValueError(f"unknown human model {name!r} (expected 'shortest-path')")
