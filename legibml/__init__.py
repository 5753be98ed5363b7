"""legibml: legible human–robot workspaces.

Arrange a shared workspace and place augmented-reality barriers ("virtual obstacles") so
that a person's motion reveals their goal early (Tung et al., VAM-HRI 2023),
with human motion models and an online goal predictor.
"""

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    """``legibml.GoalPredictor`` and ``legibml.AdaptivePredictor``, imported on first use (``import legibml`` stays light)."""
    if name == "GoalPredictor":
        from legibml.predictor import GoalPredictor

        return GoalPredictor
    if name == "AdaptivePredictor":
        from legibml.adaptation import AdaptivePredictor

        return AdaptivePredictor
    raise AttributeError(f"module 'legibml' has no attribute {name!r}")


__all__ = ["AdaptivePredictor", "GoalPredictor", "__version__"]
