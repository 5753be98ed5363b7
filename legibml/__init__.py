"""legibml: legible human–robot workspaces.

Arrange a shared workspace and place augmented-reality virtual obstacles so
that a person's motion reveals their goal early (Tung et al., VAM-HRI 2023),
with human motion models and an online goal predictor.
"""

__version__ = "0.1.0"
