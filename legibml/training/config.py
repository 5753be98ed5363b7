"""Training job configs (TOML), validated with pydantic.

A config names the data, the model's settings, the prior weights (held for
features the data cannot identify), the IOC settings and where the model
goes. ``training/walking.toml`` and ``training/reaching.toml`` are the
shipped ones. Errors name the file, the field and what was expected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from legibml.configfile import load_config
from legibml.errors import ConfigError
from legibml.observation import DEFAULT_FRACTIONS
from legibml.human.features import FEATURES, NONNEGATIVE
from legibml.human.learned import LearnedSettings
from legibml.validation import Finite, Fraction, Integer, NonNegative, Positive, Seed, Switch
from legibml.validation import Strict as _Strict


class DataSpec(_Strict):
    """Where the demonstrations come from."""

    dataset: Literal["thor-magni", "kinect"] | None = Field(
        default=None, description="a known dataset by name (or give path and format)"
    )
    path: str | None = Field(default=None, description="the recordings file (or the named dataset's files)")
    format: Literal["canonical", "thor-magni", "kinect"] | None = Field(default=None, description="format of path")
    goals: str | None = Field(default=None, description="goals file for path")
    table_frame: Switch = Field(default=False, description="map 3-D camera-frame data to the table frame first")
    test_groups: list[str] | None = Field(
        default=None, description="groups held out for the card's figures (default: the dataset's own split)"
    )


class ModelSpec(LearnedSettings):
    """Settings of the learned model: its name and :class:`~legibml.human.learned.LearnedSettings`."""

    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$", description="file name stem in models/")


class IOCSpec(_Strict):
    """Settings of the sample-based max-ent IOC."""

    samples: Annotated[Integer, Field(ge=1, le=1000)] = 32
    amplitude: tuple[Positive, Positive] = (0.01, 0.3)
    rounds: Annotated[Integer, Field(ge=1, le=50)] = 3
    l2: NonNegative = 1e-3
    seed: Seed = 0
    fixed: list[str] = Field(
        default_factory=list,
        description="features held at their prior weight, not fitted (e.g. ones that depend on the person)",
    )


class EvaluationSpec(_Strict):
    """Held-out goal-prediction figures written to the model card."""

    fractions: list[Fraction] = Field(default_factory=lambda: list(DEFAULT_FRACTIONS), min_length=1)
    beta_holdout: Annotated[NonNegative, Field(lt=1.0)] = Field(
        default=0.0,
        description="share of the training trajectories, held out in blocks from IOC, on which beta is fitted "
        "(0: beta is fitted on the IOC's own demonstrations)",
    )
    beta_folds: Annotated[Integer, Field(ge=0, le=20)] = Field(
        default=0,
        description="blocks of the training trajectories for a cross-fitted beta: IOC is refitted without each "
        "block, and beta maximises the likelihood of every block under the model that did not see it "
        "(0: off; at least 2)",
    )


class TrainingConfig(_Strict):
    """A whole training config file."""

    data: DataSpec
    model: ModelSpec
    prior: dict[str, Finite] = Field(
        default_factory=dict, description="prior weight per feature name (unlisted: 0)"
    )
    ioc: IOCSpec = Field(default_factory=IOCSpec)
    evaluation: EvaluationSpec = Field(default_factory=EvaluationSpec)
    output: str = Field(default="models", description="folder for <name>.pt and <name>.json")


def load_training_config(path: str | Path) -> TrainingConfig:
    """Read and validate a training config.

    Raises:
        ConfigError: Unreadable file, bad TOML, a wrong or missing field, an
            unknown feature in ``[prior]``, or neither ``data.dataset`` nor
            ``data.path``.
    """
    path = Path(path)
    config = load_config(TrainingConfig, path)
    for name in config.prior:
        if name not in FEATURES:
            raise ConfigError(path, f"prior.{name}", f"unknown feature (expected one of: {', '.join(FEATURES)})")
        if name in NONNEGATIVE and config.prior[name] < 0:
            raise ConfigError(path, f"prior.{name}", f"expected a weight >= 0 (the {name} feature's sign is known: "
                              "a negative weight would reward it)")
    for name in config.ioc.fixed:
        if name not in FEATURES:
            raise ConfigError(path, "ioc.fixed", f"unknown feature {name!r} (expected one of: {', '.join(FEATURES)})")
    if config.evaluation.beta_folds == 1:
        raise ConfigError(path, "evaluation.beta_folds", "expected 0 (off) or at least 2 blocks, got 1")
    if config.evaluation.beta_folds and config.evaluation.beta_holdout > 0:
        raise ConfigError(path, "evaluation.beta_folds", "expected 0 when evaluation.beta_holdout > 0: beta is "
                          "chosen either on a held-out share or by cross-fitting, not both")
    if config.data.dataset is None and config.data.path is None:
        raise ConfigError(path, "data", "expected data.dataset (a known dataset) or data.path with data.format")
    if config.data.dataset is None and config.data.format is None:
        raise ConfigError(path, "data.format", "expected the format of data.path (canonical, thor-magni or kinect)")
    return config
