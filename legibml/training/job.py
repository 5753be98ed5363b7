"""The training job behind ``legibml train CONFIG``: data, IOC, calibration, held-out figures, model card.

1. Load the demonstrations the config names and split them (training part
   only for fitting; the held-out part only for the model card's figures).
2. Resample each demonstration to ``L + 1`` waypoints at equal steps of arc
   length, as the posterior resamples observed trajectories
   (:meth:`LearnedModel.trajectory_cost`) and as the generator's optima are
   spaced: features of recorded speed profiles (equal times) would compare
   the demonstrations' bell-shaped speed with the optima's even spacing.
   Perturbations and optima are resampled by arc length before their
   features are taken, for the same reason.
3. Fit the cost's weights by sample-based max-ent IOC
   (:func:`legibml.training.ioc.fit_ioc`), checkpointing atomically after
   every round so that ``--resume`` continues to the same result.
4. Fit the goal posterior's β on the training part, then evaluate goal
   prediction on the held-out part against the shortest-path baseline (its
   β fitted on the same training part). β is chosen by held-out likelihood
   when the config asks: with ``evaluation.beta_holdout > 0`` on a block of
   the training trajectories held out from IOC; with
   ``evaluation.beta_folds = K`` by cross-fitting, where IOC is refitted
   without each of ``K`` blocks (:func:`cross_fit_blocks`) and every training
   trajectory is scored by the model that did not see its block, so IOC
   still uses every training trajectory.
5. Calibrate the spread of the model's drawn trajectories, and the shortest
   path's, on every recording, each block checked against draws calibrated
   without it (:func:`legibml.variability.calibrate_spread`).
6. Write ``<output>/<name>.pt`` (tensors and JSON only) and
   ``<output>/<name>.json``, the model card.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from legibml import __version__
from legibml.datasets import Trajectory, TrajectoryDataset, fit_table_frame, load_dataset, load_recordings, to_table_frame
from legibml.checkpoint import config_digest, file_digest, load_checkpoint, save_checkpoint
from legibml.configfile import relative_to
from legibml.atomic import write_text_atomically
from legibml.errors import ConfigError
from legibml.geometry import resample_polyline
from legibml.evaluation import fit_beta, FractionResult, goal_costs, GoalCosts, results_to_json, score_costs
from legibml.observation import data_scene, recorded_heading
from legibml.human import ShortestPathModel
from legibml.human.distribution import Spread
from legibml.human.domain import ModelDomain
from legibml.human.features import FEATURES, trajectory_features
from legibml.human.frame import ModelFrame
from legibml.human.learned import LearnedModel, LearnedSettings
from legibml.lock import FolderLock
from legibml.scene import SceneBatch
from legibml.training.config import TrainingConfig, load_training_config
from legibml.human import smooth_perturbations
from legibml.training.ioc import IOCFit, fit_ioc
from legibml.variability import SpreadCalibration, calibrate_spread, planar

#: Version of the resumable training checkpoint.
CHECKPOINT_FORMAT = 2


@dataclass(frozen=True)
class TrainingResult:
    """What a training job produced.

    Attributes:
        model: The trained model.
        card: The model card (also written as JSON).
        model_path: Where the checkpoint was written.
        card_path: Where the card was written.
    """

    model: LearnedModel
    card: dict[str, Any]
    model_path: Path
    card_path: Path


def load_training_data(
    config: TrainingConfig, source: Path, data: str | Path | None = None
) -> tuple[TrajectoryDataset, list[Path], ModelFrame]:
    """The dataset a config names, the files it was read from, and the frame a model trained on it works in.

    With ``data.table_frame`` the table frame is fitted on the training
    split (:func:`~legibml.datasets.fit_table_frame`) and recorded in the
    frame, so that the model maps camera-frame data itself.

    Args:
        config: The training config.
        source: The config file (relative paths in it are relative to it).
        data: Overrides ``data.path`` (the command line's ``--data``).

    Raises:
        ConfigError: Neither ``data.dataset`` nor ``data.path`` with ``data.format``,
            ``data.test_groups`` not in the data, or ``data.table_frame`` with 2-D data.
    """
    spec = config.data
    path = Path(data) if data is not None else (None if spec.path is None else relative_to(source, spec.path))
    if spec.dataset is not None:
        dataset = load_dataset(spec.dataset, root=path)
        files = [Path(dataset.source)]
    else:
        if path is None or spec.format is None:
            raise ConfigError(source, "data", "expected data.dataset (a known dataset) or data.path with data.format")
        goals = None if spec.goals is None else relative_to(source, spec.goals)
        dataset, _ = load_recordings(path, spec.format, goals)
        files = [path] + ([goals] if goals is not None else [])
    if spec.test_groups is not None:
        unknown = sorted(set(spec.test_groups) - {t.group for t in dataset})
        if unknown:
            raise ConfigError(source, "data.test_groups", f"groups {unknown} are not in the data")
        dataset = TrajectoryDataset(dataset.name, dataset.trajectories, dataset.goals, dataset.frame,
                                    dataset.source, frozenset(spec.test_groups))
    if not spec.table_frame:
        return dataset, files, ModelFrame.of_training_data(dataset)
    if dataset.dim != 3:
        raise ConfigError(source, "data.table_frame", f"needs 3-D data, got {dataset.dim}-D")
    transform = fit_table_frame(dataset)
    mapped = to_table_frame(dataset, transform)
    return mapped, files, ModelFrame.of_training_data(mapped, dataset, transform)


def demonstrations(dataset: TrajectoryDataset, model: LearnedModel) -> tuple[torch.Tensor, torch.Tensor]:
    """Demonstrations as waypoints and their incoming headings.

    Returns:
        ``(N, L + 1, D)`` waypoints at equal steps of arc length (as
        :meth:`LearnedModel.trajectory_cost` resamples observed paths) and
        ``(N, D)`` unit headings at the start (zero where the person starts
        at rest).
    """
    demos = torch.stack([resample_polyline(torch.tensor(t.positions, dtype=torch.float64), model.waypoints + 1)
                         for t in dataset])
    heads = np.stack([recorded_heading(t.t, t.positions, 2, model.heading_window, model.rest_speed) for t in dataset])
    return demos, torch.as_tensor(heads)


def holdout_split(dataset: TrajectoryDataset, share: float) -> tuple[TrajectoryDataset, TrajectoryDataset]:
    """``(fit, validation)``: a deterministic block of about ``share`` of the trajectories held out.

    Blocks are the dataset's groups when it has at least 10 of them (whole
    recordings are held out), else single trajectories (never samples of
    one trajectory). Membership is decided by a hash of the block's name,
    so it does not depend on the order of the data.
    """
    key = _block_key(dataset, 10)
    held = [int(_digest(key(t))[:8], 16) / 0x100000000 < share for t in dataset]
    fit = tuple(t for t, h in zip(dataset, held) if not h)
    val = tuple(t for t, h in zip(dataset, held) if h)
    if not fit or not val:
        raise ValueError(f"a beta_holdout of {share} leaves an empty block of {len(dataset)} trajectories")
    return (TrajectoryDataset(dataset.name, fit, dataset.goals, dataset.frame, dataset.source),
            TrajectoryDataset(dataset.name, val, dataset.goals, dataset.frame, dataset.source))


def _block_key(dataset: TrajectoryDataset, groups_needed: int) -> Callable[[Trajectory], str]:
    """A trajectory's block: its group when the dataset has at least ``groups_needed`` groups, else its id."""
    if len({t.group for t in dataset}) >= groups_needed:
        return lambda t: t.group
    return lambda t: t.id


def _digest(key: str) -> str:
    """The hash that orders and draws blocks, so that they do not depend on the order of the data."""
    return hashlib.sha256(key.encode()).hexdigest()


def cross_fit_blocks(dataset: TrajectoryDataset, folds: int) -> list[tuple[TrajectoryDataset, TrajectoryDataset]]:
    """``folds`` pairs ``(fit, held)``: each block of the trajectories held out once, the rest to fit on.

    Blocks are whole groups (recordings, people) when the dataset has at
    least ``folds`` of them, else single trajectories (never samples of
    one trajectory). The keys are dealt to the blocks in the order of
    their hashes, so the blocks do not depend on the order of the data.

    Raises:
        ValueError: Fewer than ``folds`` trajectories, or ``folds < 2``.
    """
    if folds < 2:
        raise ValueError(f"cross-fitting needs at least 2 blocks, got {folds}")
    key = _block_key(dataset, folds)
    keys = {key(t) for t in dataset}
    if len(keys) < folds:
        raise ValueError(f"cannot deal {len(dataset)} trajectories into {folds} blocks")
    block = {k: i % folds for i, k in enumerate(sorted(keys, key=_digest))}
    of = [block[key(t)] for t in dataset]
    pairs = []
    for k in range(folds):
        held = tuple(t for t, b in zip(dataset, of) if b == k)
        rest = tuple(t for t, b in zip(dataset, of) if b != k)
        pairs.append((TrajectoryDataset(dataset.name, rest, dataset.goals, dataset.frame, dataset.source),
                      TrajectoryDataset(dataset.name, held, dataset.goals, dataset.frame, dataset.source)))
    return pairs


def train(
    config_path: str | Path,
    data: str | Path | None = None,
    output: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
    log: Callable[[str], None] = print,
    dataset: TrajectoryDataset | None = None,
) -> TrainingResult:
    """Run a training job: the stages of the module docstring.

    Args:
        config_path: The TOML config.
        data: Overrides the config's ``data.path``.
        output: Overrides the config's ``output`` folder.
        dataset: Use these trajectories instead of loading the config's data
            (for experiments such as holding out a goal); the card then
            names no data files.
        resume: Continue from ``<output>/<name>.ckpt`` if it exists.
        progress: Show a progress bar.
        log: Where stage messages go.

    Returns:
        The model, its card and where both were written.
    """
    started = time.perf_counter()
    config_path = Path(config_path)
    config = load_training_config(config_path)
    if dataset is None:
        dataset, files, frame = load_training_data(config, config_path, data)
    else:
        files, frame = [], ModelFrame.of_training_data(dataset)
    train_set, test_set = dataset.split("train"), dataset.split("test")
    if len(train_set) == 0 or len(test_set) == 0:
        raise ConfigError(config_path, "data", f"expected both a training and a held-out split, got "
                          f"{len(train_set)} and {len(test_set)} trajectories")
    out = Path(output) if output is not None else relative_to(config_path, config.output)
    with FolderLock(out, f".{config.model.name}.lock"):  # one training of this model at a time
        template = _template(config, dataset, train_set, frame)
        holdout = config.evaluation.beta_holdout
        fit_set, beta_set = holdout_split(train_set, holdout) if holdout > 0 else (train_set, train_set)
        log(f"data: {dataset.name}, {len(train_set)} training and {len(test_set)} held-out trajectories, {dataset.dim}-D"
            + (f"; IOC on {len(fit_set)}, beta on {len(beta_set)} held out from it" if holdout > 0 else ""))
        scene = data_scene(dataset)
        problem = _Demonstrations(template, fit_set, scene, config)
        ckpt = out / f"{config.model.name}.ckpt"
        # The data files are part of the digest: a changed file, like a changed config, refuses the resume.
        fit, resumed_after = _fit_weights(problem, config, ckpt, config_digest(config, files), resume, progress, log)
        model = template.with_weights(fit.weights, problem.scales)
        fit_seconds = time.perf_counter() - started

        fractions = list(config.evaluation.fractions)
        if config.evaluation.beta_folds:
            beta_costs = _cross_fitted_costs(template, train_set, scene, config, progress, log)
        else:
            beta_costs = goal_costs(beta_set, model, fractions)
        log("calibrating beta and evaluating the held-out split")
        evaluation = _calibrate_and_evaluate(model, beta_costs, train_set, test_set, fractions)
        log("calibrating the spread of drawn trajectories on every recording, checked by blocks")
        spread = calibrate_spread(dataset, model)
        model.spread = Spread(model.spread.modes, spread.scale)
        baseline_spread = calibrate_spread(planar(dataset), ShortestPathModel())
        seconds = time.perf_counter() - started
        sources = [{"path": str(p), "sha256": file_digest(p)} for p in files]
        model.metadata = {"data": dataset.name, "files": sources, "frame": dataset.frame,
                          "trained": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        card = _model_card(config, model, dataset, train_set, test_set, fit, problem, evaluation,
                          (spread, baseline_spread), training={"ioc_seconds": fit_seconds, "total_seconds": seconds, "rounds": config.ioc.rounds,
                                    "samples_per_demonstration": config.ioc.samples, "log_likelihood": fit.history,
                                    "resumed_after_round": resumed_after})
        model_path = out / f"{config.model.name}.pt"
        card_path = out / f"{config.model.name}.json"
        model.save(model_path)
        write_text_atomically(card_path, json.dumps(card, indent=2) + "\n")
        ckpt.unlink(missing_ok=True)
        log(f"wrote {model_path} and {card_path} in {seconds:.1f} s")
        return TrainingResult(model, card, model_path, card_path)


def _template(config: TrainingConfig, dataset: TrajectoryDataset, train_set: TrajectoryDataset,
              frame: ModelFrame) -> LearnedModel:
    """The model being trained, with the config's settings, its prior weights and unit scales."""
    spec = config.model
    prior = torch.tensor([float(config.prior.get(name, 0.0)) for name in FEATURES], dtype=torch.float64)
    return LearnedModel(prior, torch.ones(len(FEATURES), dtype=torch.float64), dim=dataset.dim, name=spec.name,
                        frame=frame, domain=ModelDomain.of(train_set, spec.shoulder_offset if dataset.dim == 3 else None),
                        **spec.model_dump(include=set(LearnedSettings.model_fields)))


class _Demonstrations:
    """The demonstrations IOC fits, with their features, the feature scales and the generator.

    The scales are the features' spread over a probe of smooth
    perturbations of the demonstrations (one fixed seed), so that every
    scaled feature varies by about 1 among the alternatives IOC weighs.
    """

    def __init__(self, template: LearnedModel, fit_set: TrajectoryDataset, scene: SceneBatch,
                 config: TrainingConfig) -> None:
        self.template = template
        self.context = template.context(scene)
        self.demos, self.heads = demonstrations(fit_set, template)
        self.waypoints = config.model.waypoints
        ioc = config.ioc
        probe = smooth_perturbations(self.demos, ioc.samples, ioc.amplitude, torch.Generator().manual_seed(ioc.seed))
        spread = self.raw_features(probe).reshape(-1, len(FEATURES)).std(0)
        self.scales = torch.where(spread > 1e-9, spread, torch.ones_like(spread))

    def raw_features(self, paths: torch.Tensor) -> torch.Tensor:
        """``(N, K, len(FEATURES))`` unscaled features of ``K`` paths per demonstration ``(N, K, L', D)``."""
        n, k, dim = paths.shape[0], paths.shape[1], self.demos.shape[-1]
        head = self.heads[:, None].expand(n, k, dim).reshape(1, n * k, dim)
        paths = resample_polyline(paths, paths.shape[-2])  # equal arc-length steps, as the posterior sees paths
        return trajectory_features(paths.reshape(1, n * k, *paths.shape[2:]), self.context, head).reshape(n, k, -1)

    def features(self, paths: torch.Tensor) -> torch.Tensor:
        """Scaled features (what the weights multiply)."""
        return self.raw_features(paths) / self.scales

    def optimise(self, weights: torch.Tensor, ends: torch.Tensor) -> torch.Tensor:
        """The generator's optima ``(N, L + 1, D)`` under ``weights`` between the demonstrations' ends ``(N, 2, D)``."""
        model = self.template.with_weights(weights, self.scales)
        frac = torch.linspace(0.0, 1.0, self.waypoints + 1, dtype=ends.dtype)[None, :, None]
        init = ends[:, :1] + frac * (ends[:, -1:] - ends[:, :1])
        return model.optimise(init[None], self.context, self.heads[None])[0]


def _fit_weights(problem: _Demonstrations, config: TrainingConfig, ckpt: Path, digest: str, resume: bool,
                 progress: bool, log: Callable[[str], None]) -> tuple[IOCFit, int]:
    """IOC with a checkpoint after every round; returns the fit and the rounds a resume took from the checkpoint."""
    ioc = config.ioc
    state = load_checkpoint(ckpt, "training", CHECKPOINT_FORMAT, digest, "train") if resume else None
    completed = [] if state is None else list(state["completed"])
    history = [] if state is None else [float(v) for v in state["history"]]
    resumed_after = len(completed)
    if completed:
        log(f"resuming from {ckpt} after round {len(completed)} of {ioc.rounds}")
    bar = tqdm(total=ioc.rounds, initial=min(len(completed), ioc.rounds - 1), desc=f"IOC {config.model.name}",
               unit="round", disable=not progress)

    def on_round(r: int, fit: IOCFit) -> None:
        del completed[r:], history[r:]
        completed.append(fit.weights.clone())
        history.append(fit.log_likelihood)
        save_checkpoint(ckpt, "training", CHECKPOINT_FORMAT, digest, completed=list(completed),
                        history=torch.tensor(history, dtype=torch.float64))
        bar.set_postfix(log_likelihood=f"{fit.log_likelihood:.3f}")
        bar.update(1)

    fit = _ioc(problem, config, on_round=on_round, completed=list(completed), history=list(history))
    bar.close()
    return fit, resumed_after


def _ioc(problem: _Demonstrations, config: TrainingConfig, **resume: Any) -> IOCFit:
    """:func:`fit_ioc` on ``problem`` with the config's IOC settings (``resume``: its round callback and state)."""
    ioc = config.ioc
    fixed = torch.tensor([name in ioc.fixed for name in FEATURES])
    return fit_ioc(problem.demos, problem.features, problem.optimise, problem.template.weights, samples=ioc.samples,
                   amplitude=ioc.amplitude, rounds=ioc.rounds, l2=ioc.l2, seed=ioc.seed, fixed=fixed, **resume)


@dataclass(frozen=True)
class _Evaluation:
    """Held-out goal prediction of the trained model and of the shortest-path baseline."""

    learned: list[FractionResult]
    baseline: list[FractionResult]
    baseline_beta: float
    beta_trajectories: int


def _cross_fitted_costs(template: LearnedModel, train_set: TrajectoryDataset, scene: SceneBatch,
                        config: TrainingConfig, progress: bool, log: Callable[[str], None]) -> GoalCosts:
    """Every training trajectory's goal costs under the model IOC fits without its block (the config's IOC)."""
    folds = config.evaluation.beta_folds
    blocks = cross_fit_blocks(train_set, folds)
    log(f"cross-fitting beta: IOC refitted without each of {folds} blocks of "
        f"{', '.join(str(len(held)) for _, held in blocks)} training trajectories")
    parts = []
    for fit_set, held in tqdm(blocks, desc=f"beta folds {config.model.name}", unit="fold", disable=not progress):
        problem = _Demonstrations(template, fit_set, scene, config)
        fit = _ioc(problem, config)
        parts.append(goal_costs(held, template.with_weights(fit.weights, problem.scales),
                                list(config.evaluation.fractions)))
    return GoalCosts.concatenate(parts)


def _calibrate_and_evaluate(model: LearnedModel, beta_costs: GoalCosts, train_set: TrajectoryDataset,
                            test_set: TrajectoryDataset, fractions: list[float]) -> _Evaluation:
    """Fit the model's β on ``beta_costs`` (sets ``model.beta``), the baseline's on the training split; score both."""
    model.beta = fit_beta(beta_costs)
    baseline = ShortestPathModel()
    baseline.beta = fit_beta(goal_costs(train_set, baseline, fractions))
    return _Evaluation(score_costs(goal_costs(test_set, model, fractions), fractions, model.beta),
                       score_costs(goal_costs(test_set, baseline, fractions), fractions, baseline.beta),
                       baseline.beta, len(beta_costs.truth))


def _model_card(config: TrainingConfig, model: LearnedModel, dataset: TrajectoryDataset,
               train_set: TrajectoryDataset, test_set: TrajectoryDataset, fit: IOCFit, problem: _Demonstrations,
               evaluation: _Evaluation, spreads: tuple[SpreadCalibration, SpreadCalibration],
               training: dict[str, Any]) -> dict[str, Any]:
    """The model card: data, features and weights, β, the spreads, frame, domain, training facts and
    held-out figures."""
    ioc = config.ioc
    assert model.frame is not None and model.domain is not None  # given to the template, kept by with_weights
    return {
        "name": config.model.name,
        "legibml_version": __version__,
        "created": model.metadata["trained"],
        "data": {
            "dataset": dataset.name,
            "files": model.metadata["files"],
            "frame": dataset.frame,
            "train_trajectories": len(train_set),
            "test_trajectories": len(test_set),
            "test_groups": sorted(dataset.test_groups),
        },
        "features": [
            {
                "name": name,
                "weight": float(w),
                "scale": float(sc),
                "weight_per_unit": float(w / sc),
                "identified": bool(ok),
                "prior": float(p),
                "note": "fitted by IOC" if ok else ("held at the prior (ioc.fixed)" if name in ioc.fixed
                                                    else "not identifiable from these data: held at the prior"),
            }
            for name, w, sc, ok, p in zip(FEATURES, fit.weights, problem.scales, fit.identifiable.tolist(),
                                          problem.template.weights)
        ],
        "beta": model.beta,
        "spread": spreads[0].to_json(),
        "shortest_path_spread": {**spreads[1].to_json(), "note": "the shortest path's spread, on the recordings "
                                 "seen from above (as it plans in a scene's plane)"},
        "clearance": model.clearance,
        "frame": model.frame.to_json(),
        "domain": model.domain.to_json(),
        "training": training,
        "evaluation": {
            "split": "test",
            "trajectories": len(test_set),
            "learned": results_to_json(evaluation.learned),
            "shortest_path": results_to_json(evaluation.baseline),
            "shortest_path_beta": evaluation.baseline_beta,
            "note": _beta_note(config, evaluation),
        },
        "config": config.model_dump(mode="json"),
    }


def _beta_note(config: TrainingConfig, evaluation: _Evaluation) -> str:
    """How the card's β values were chosen."""
    baseline = "the shortest path's on the whole training split"
    if config.evaluation.beta_folds:
        return (f"beta of the learned model fitted by maximum likelihood on the {evaluation.beta_trajectories} "
                f"training trajectories, each scored by the model IOC fitted without its block "
                f"({config.evaluation.beta_folds} blocks); {baseline}")
    if config.evaluation.beta_holdout > 0:
        return (f"beta of the learned model fitted by maximum likelihood on {evaluation.beta_trajectories} "
                f"training trajectories held out from IOC; {baseline}")
    return "beta of each model fitted on the training split by maximum likelihood"
