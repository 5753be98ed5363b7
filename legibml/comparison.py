"""Human models compared on recorded trajectories: what ``legibml evaluate`` reports.

:func:`compare_models` scores each model's goal prediction at the
fractions observed (:mod:`legibml.evaluation`), gives each later model's
paired bootstrap intervals against the first (:mod:`legibml.bootstrap`),
and with ``adapt`` the adaptive predictor's figures: the belief over the
models updated trajectory by trajectory, each group in recorded order
(:func:`~legibml.adaptation.adaptive_log_posteriors`), counted overall and
over trajectories with at least :data:`ADAPT_AFTER` earlier ones of their
group.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, Literal

import numpy as np
import torch

from legibml.adaptation import ModelPrior, adaptive_log_posteriors, fraction_indices
from legibml.bootstrap import BOOTSTRAP_RESAMPLES, paired_bootstrap
from legibml.datasets import TrajectoryDataset
from legibml.errors import ConfigError
from legibml.evaluation import (
    FractionResult,
    GoalCosts,
    goal_costs,
    outside_domain,
    results_to_json,
    score_costs,
    score_log_posteriors,
)
from legibml.scene import SceneBatch

#: Adaptive figures are also counted over trajectories with at least this many earlier ones of their group.
ADAPT_AFTER = (3, 10)

#: The fields of each ``"adaptive"`` result.
ADAPT_FIELDS = ("fraction", "accuracy", "mean_log_prob", "brier", "ece")


@dataclasses.dataclass(frozen=True)
class ModelComparison:
    """The models' figures on a dataset.

    Attributes:
        report: The ``evaluate --json`` output: ``n``, ``results`` (the first model's), ``data``, ``goals``,
            ``beta``, ``models`` (each model's ``beta``, ``outside_domain``, ``results`` and, for each later
            one, its ``difference`` from the first) and, with ``adapt``, ``adaptive``
            (:func:`adaptive_report`).
        curves: Each model's results per fraction (what :func:`~legibml.plot.plot_accuracy` draws).
    """

    report: dict[str, Any]
    curves: dict[str, list[FractionResult]]


def compare_models(
    dataset: TrajectoryDataset, models: Sequence[str], fractions: Sequence[float], *,
    betas: Sequence[float | None] | None = None, clearance: float | None = None, scene: SceneBatch | None = None,
    in_model_frame: bool = False, source: str = "the recordings", origin: str = "", goals_note: str = "",
    prior: ModelPrior | None = None, keys: Sequence[str] | None = None, adapt_by: Literal["group", "file"] | None = None,
    resamples: int = BOOTSTRAP_RESAMPLES, resample_by: Literal["trajectory", "group"] = "trajectory",
    warn: Callable[[str], None] = lambda _: None,
) -> ModelComparison:
    """Score each model's goal prediction on ``dataset``; with a ``prior``, the adaptive predictor's too.

    Args:
        dataset: The recordings.
        models: Model names or ``.pt`` paths (:func:`~legibml.human.load_model`); the first is the one the
            others' differences are against.
        fractions: Fractions of each trajectory observed.
        betas: One β for every model, or one per model; ``None`` entries (or ``None``): the prior's β for the
            model, else the model's own.
        clearance: Clearance of every model instead of its own.
        scene: A planar scene whose obstacles the models plan around (``None``: the recordings' goals only).
        in_model_frame: The recordings are in the models' frame already (no mapping by a model's frame).
        source: What the recordings are called in errors (a command line option, a file).
        origin: Where the recordings came from, for the report's ``data``.
        goals_note: Where their goals came from, for the report's ``goals``.
        prior: The belief over models to start each group from: the adaptive predictor is scored.
        keys: Each model's key in ``prior`` (with a prior).
        adapt_by: ``"group"``: each group of the recordings has its own belief; ``"file"`` or ``None``: one for
            the whole dataset.
        resamples: Paired bootstrap resamples of the differences; 0: none.
        resample_by: Resample trajectories, or groups of them (blocks).
        warn: Where warnings go (trajectories outside a model's domain, points moved into it).

    Raises:
        ConfigError: A model's dimension is not the recordings'.
        ValueError: ``betas`` has neither one nor one per model; a prior without ``keys``.
    """
    from legibml.human import load_model

    betas = list(betas) if betas else [None]
    if len(betas) not in (1, len(models)):
        raise ValueError(f"betas: expected one value, or one per model ({len(models)}), got {len(betas)}")
    if prior is not None and (keys is None or len(keys) != len(models)):
        raise ValueError("an adaptive comparison needs each model's key in the prior")
    every, report_at, learn_at = fraction_indices(fractions) if prior is not None else (list(fractions), [], [])
    curves: dict[str, list[FractionResult]] = {}
    posteriors: dict[str, torch.Tensor] = {}
    every_costs: list[GoalCosts] = []
    notes: dict[str, dict[str, Any]] = {}
    for i, (name, given) in enumerate(zip(models, betas * len(models) if len(betas) == 1 else betas)):
        model = load_model(name, clearance)
        if given is None and prior is not None and keys is not None:
            given = prior.betas.get(keys[i])
        data = dataset
        if model.frame is not None and not in_model_frame:
            data = model.frame.map(dataset, source)
        model_dim = getattr(model, "dim", data.dim)
        if data.dim != model_dim:
            raise ConfigError(name, "dim", f"a {model_dim}-D model cannot predict {data.dim}-D trajectories")
        outside = outside_domain(data, model)
        if outside.any():
            warn(f"{name}: {int(outside.sum())} of {len(data)} trajectories lie outside the model's training domain")
        costs = goal_costs(data, model, every, scene)
        every_costs.append(costs)
        if prior is not None:
            costs = costs.at(report_at)
        beta = model.beta if given is None else given
        curves[name] = score_costs(costs, fractions, beta)
        posteriors[name] = costs.log_posterior(beta)
        moved = sum(r.moved for r in curves[name])
        if moved:
            warn(f"{name}: {moved} observed points broke a hard constraint of the model (sensor noise) "
                 f"and were moved into its admissible region")
        notes[name] = {"beta": beta, "outside_domain": int(outside.sum())}
    names = list(curves)
    truth = torch.tensor([dataset.goal_ids.index(t.goal) for t in dataset])
    blocks = [t.group for t in dataset] if resample_by == "group" else None
    for name in names[1:] if resamples else []:
        d = paired_bootstrap(posteriors[names[0]], posteriors[name], truth, blocks, resamples=resamples)
        notes[name]["difference"] = {"against": names[0], "by": resample_by, **d.to_json(fractions)}
    report: dict[str, Any] = {
        "n": len(dataset),
        "results": results_to_json(curves[names[0]]),
        "data": origin,
        "goals": goals_note or f"goal positions of dataset {dataset.name}",
        "beta": betas[0] if len(betas) == 1 else None,
        "models": [{"model": name, **notes[name], "results": results_to_json(res)} for name, res in curves.items()],
    }
    if prior is not None and keys is not None:
        report["adaptive"] = adaptive_report(dataset, every_costs, [notes[n]["beta"] for n in names], list(keys),
                                             prior, fractions, report_at, learn_at, posteriors, truth, blocks,
                                             adapt_by, resamples, resample_by)
    return ModelComparison(report, curves)


def adaptive_report(dataset: TrajectoryDataset, costs: Sequence[GoalCosts], betas: Sequence[float],
                    keys: Sequence[str], prior: ModelPrior, fractions: Sequence[float], report_at: Sequence[int],
                    learn_at: Sequence[int], posteriors: dict[str, torch.Tensor], truth: torch.Tensor,
                    blocks: Sequence[str] | None, adapt_by: Literal["group", "file"] | None, resamples: int,
                    resample_by: Literal["trajectory", "group"]) -> dict[str, Any]:
    """The ``"adaptive"`` block of ``evaluate --adapt``: the belief over models, each group in recorded order.

    Args:
        dataset: The recordings, in recorded order.
        costs: Each model's goal costs at every fraction observed (``fraction_indices``' first list).
        betas: Each model's β.
        keys: Each model's key in ``prior``.
        prior: The belief to start each group from.
        fractions: The fractions reported.
        report_at: Their indices among the fractions observed.
        learn_at: The indices the belief learns from a completed trajectory at.
        posteriors: Each model's own log posteriors ``(N, F, G)`` at the reported fractions.
        truth: ``(N,)`` each trajectory's goal index.
        blocks: The bootstrap's blocks (``None``: trajectories).
        adapt_by: ``"group"``: one belief per group; else one for the file.
        resamples: Paired bootstrap resamples against each model alone; 0: none.
        resample_by: How the bootstrap resamples (for the report).
    """
    groups = [t.group if adapt_by == "group" else "all" for t in dataset]
    truth_array = np.asarray(truth)
    run = adaptive_log_posteriors(costs, betas, dataset.dim, groups, keys, [prior.weights[k] for k in keys],
                                  report_at, learn_at, [prior.beta_priors.get(k) for k in keys])

    def figures(mask: np.ndarray, logp: Any = run.log_posterior) -> list[dict[str, Any]]:
        if not mask.any():
            return []
        rows = results_to_json(score_log_posteriors(np.asarray(logp)[mask], truth_array[mask], fractions))
        return [{k: row[k] for k in ADAPT_FIELDS} for row in rows]

    block: dict[str, Any] = {
        "adapt_by": adapt_by or "file",
        "prior": {"weights": prior.weights, "beta_priors": prior.beta_priors, "from": prior.source},
        "betas": dict(zip(keys, betas)),
        "results": figures(run.earlier >= 0),
        "after": {str(k): figures(run.earlier >= k) for k in ADAPT_AFTER},
        "after_n": {str(k): int((run.earlier >= k).sum()) for k in ADAPT_AFTER},
        "models_after": {str(k): {name: figures(run.earlier >= k, logp) for name, logp in posteriors.items()}
                         for k in ADAPT_AFTER},
        "model_belief": run.model_belief,
    }
    if resamples:
        block["difference"] = []
        for name, logp in posteriors.items():
            d = paired_bootstrap(logp, run.log_posterior, truth_array, blocks, resamples=resamples)
            block["difference"].append({"against": name, "by": resample_by, **d.to_json(fractions)})
    return block


__all__ = ["ADAPT_AFTER", "ADAPT_FIELDS", "ModelComparison", "adaptive_report", "compare_models"]
