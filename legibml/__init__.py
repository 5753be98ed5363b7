"""legibml: legible human–robot workspaces.

Arrange a shared workspace and place augmented-reality barriers ("virtual obstacles") so
that a person's motion reveals their goal early (Tung et al., VAM-HRI 2023),
with human motion models and an online goal predictor.
"""

__version__ = "0.1.0"


from typing import TYPE_CHECKING

from legibml.lazy import lazy_names

if TYPE_CHECKING:
    from legibml.adaptation import AdaptivePredictor
    from legibml.predictor import GoalPredictor

#: ``legibml.GoalPredictor`` and ``legibml.AdaptivePredictor``, imported on first use (``import legibml`` stays
#: light).
__getattr__ = lazy_names(__name__, {"GoalPredictor": "predictor", "AdaptivePredictor": "adaptation"})


__all__ = ["AdaptivePredictor", "GoalPredictor", "__version__"]
