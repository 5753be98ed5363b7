"""Human models by name, and the one policy for the settings they run with in a scene.

:func:`load_model` turns a name (``"shortest-path"``) or a checkpoint path
into a model. :func:`resolve_human` decides, for a scene, which model runs
and with which rationality β and clearance, in one order everywhere
(``score``, ``search``, ``demo``, the predictor):

1. a value given on the command line (or by the caller);
2. a value the scene file sets explicitly (``[legibility] beta``,
   ``[human] clearance``; ``[human] shortest_path_spread`` for the
   shortest-path model only: a trained model's spread is its own);
3. a trained model's own (β fitted on its training data, the clearance it
   was trained with, the spread calibrated on its recordings);
4. the scene schema's default (the shortest-path model has no trained values).

A relative model path in a scene file is relative to the scene file.
"""

from __future__ import annotations

import copy

from dataclasses import dataclass
from pathlib import Path

from legibml.human.distribution import Spread
from legibml.human.learned import LearnedModel
from legibml.human.model import HumanModel
from legibml.human.shortest_path import ShortestPathModel
from legibml.scene import Scene


def load_model(name: str | Path, clearance: float | None = None) -> HumanModel:
    """A human motion model by name or checkpoint path.

    Args:
        name: ``"shortest-path"``, or the path of a trained model
            (``models/walking.pt``; ``.pt`` files load with
            ``weights_only=True``).
        clearance: Metres by which obstacles are inflated; ``None`` keeps a
            trained model's own (0 for the shortest-path model).

    Raises:
        ValueError: The name is neither a known model nor a ``.pt`` path,
            or the clearance is negative or not finite.
        ConfigError: The checkpoint is missing, corrupt or mismatched.
    """
    _check_clearance(clearance)
    if str(name) == ShortestPathModel.name:
        return ShortestPathModel(clearance=0.0 if clearance is None else clearance)
    if str(name).endswith(".pt"):
        model = LearnedModel.load(name)
        if clearance is not None:
            model.clearance = float(clearance)
        return model
    raise ValueError(f"unknown human model {str(name)!r} (expected 'shortest-path' or a trained model's .pt path)")


def _check_clearance(clearance: float | None) -> None:
    if clearance is not None and not (0 <= float(clearance) < float("inf")):
        raise ValueError(f"clearance must be a finite number of metres >= 0, got {clearance}")


@dataclass(frozen=True)
class HumanSetup:
    """The human model a scene is scored with, and where its settings came from.

    Attributes:
        model: The model, its clearance and spread set.
        beta: The rationality the goal posterior uses, per unit of the model's cost.
        clearance: Metres by which obstacles are inflated.
        spread: The scale ``κ`` of the model's drawn trajectories (:mod:`legibml.human.distribution`).
        origin: For ``"beta"``, ``"clearance"`` and ``"spread"``: ``"command line"``,
            ``"scene"``, ``"model"`` or ``"scene default"``.
    """

    model: HumanModel
    beta: float
    clearance: float
    origin: dict[str, str]
    spread: float = 0.0

    def describe(self) -> str:
        """One line: ``beta 17.5 (model), clearance 0.02 m (model), spread 1.66 (model)``."""
        return (f"beta {self.beta:g} ({self.origin['beta']}), clearance {self.clearance:g} m "
                f"({self.origin['clearance']}), spread {self.spread:.3g} ({self.origin['spread']})")


def scene_model_path(scene: Scene) -> str:
    """The scene's ``[human] model``, a relative ``.pt`` path taken relative to the scene file."""
    name = scene.spec.human.model
    if name.endswith(".pt") and not Path(name).is_absolute():
        return str(Path(scene.source).parent / name)
    return name


def resolve_human(
    scene: Scene, model: str | Path | HumanModel | None = None, beta: float | None = None,
    clearance: float | None = None, spread: float | None = None,
) -> HumanSetup:
    """The model and settings to score a scene with (the order in the module docstring).

    Args:
        scene: The scene.
        model: A model, its name or path; ``None`` takes the scene's ``[human] model`` (and its
            ``[human] iterations``, for a trained model). A model passed is left as it is: the setup's
            model is a copy with the chosen clearance and spread.
        beta: β from the caller (e.g. ``--beta``), or ``None``.
        clearance: Clearance from the caller (e.g. ``--clearance``), or ``None``.
        spread: The draws' scale ``κ`` from the caller, or ``None``.

    Raises:
        ValueError: ``beta`` is not a positive finite number, or ``clearance``
            or ``spread`` is negative or not finite.
    """
    if beta is not None and not (0 < float(beta) < float("inf")):
        raise ValueError(f"beta must be a positive finite number, got {beta}")
    if spread is not None and not (0 <= float(spread) < float("inf")):
        raise ValueError(f"spread must be a finite number >= 0, got {spread}")
    _check_clearance(clearance)
    from_scene = model is None
    if model is None:
        model = scene_model_path(scene)
    human = copy.copy(model) if isinstance(model, HumanModel) else load_model(model)  # the caller's stays as it is
    if from_scene and scene.spec.human.iterations is not None and isinstance(human, LearnedModel):
        human.iterations = int(scene.spec.human.iterations)
    trained = isinstance(human, LearnedModel)
    leg, spec = scene.spec.legibility, scene.spec.human

    def pick(given: float | None, field: str, in_scene: bool, scene_value: float, own: float) -> float:
        if given is not None:
            origin[field] = "command line"
            return float(given)
        if in_scene:
            origin[field] = "scene"
            return float(scene_value)
        origin[field] = "model" if trained else "scene default"
        return float(own if trained else scene_value)

    origin: dict[str, str] = {}
    chosen_beta = pick(beta, "beta", "beta" in leg.model_fields_set, leg.beta, human.beta)
    chosen_clearance = pick(clearance, "clearance", "clearance" in spec.model_fields_set, spec.clearance,
                            human.clearance)
    human.clearance = chosen_clearance
    own = human.spread.scale if human.spread is not None else 0.0
    if spread is not None:
        origin["spread"], chosen_spread = "command line", float(spread)
    elif trained:
        origin["spread"], chosen_spread = "model", own
    else:
        in_scene = "shortest_path_spread" in spec.model_fields_set
        origin["spread"] = "scene" if in_scene else "scene default"
        chosen_spread = float(spec.shortest_path_spread)
    if human.spread is not None:
        human.spread = Spread(human.spread.modes, chosen_spread)
    return HumanSetup(human, chosen_beta, chosen_clearance, origin, chosen_spread)
