"""Fit models/predictor-prior.json: the prior over (learned model, straight line) by leaving people out.

For each shipped model, its training config is trained again on its
training split less one block of people (THÖR-MAGNI: each training helmet;
Kinect reaching, one actor: four blocks of consecutive segments), and the
straight line gets β fitted on the same part; the prior is the one under
which the adaptive predictor (:func:`legibml.adaptation.fit_model_prior`)
best predicts the held-out blocks, each from its own earlier trajectories.
The β recorded with each model is the shipped model's and the straight
line's fitted on the whole training split.

    PYTHONPATH=. python scripts/fit_predictor_prior.py          # writes models/predictor-prior.json
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from legibml.adaptation import PRIOR_VERSION, fit_model_prior, leave_out_costs
from legibml.datasets import load_dataset, to_table_frame
from legibml.evaluation import fit_beta, goal_costs
from legibml.observation import DEFAULT_FRACTIONS
from legibml.human import LearnedModel, ShortestPathModel

ROOT = Path(__file__).resolve().parents[1]
KINECT_BLOCKS = 4


def entry(name: str, dataset_name: str) -> dict:
    shipped = LearnedModel.load(ROOT / "models" / f"{name}.pt")
    data = load_dataset(dataset_name)
    if dataset_name == "kinect":
        data = to_table_frame(data)
    train_split = data.split("train")
    groups = list(dict.fromkeys(t.group for t in train_split))
    if dataset_name == "kinect":
        folds = [list(block) for block in np.array_split(groups, KINECT_BLOCKS)]
        how = f"{KINECT_BLOCKS} blocks of consecutive segments of the one actor"
    else:
        folds = [[g] for g in groups]
        how = "each helmet (person)"
    costs, fold_betas, labels = leave_out_costs(ROOT / "training" / f"{name}.toml", train_split, folds)
    names = [name, "shortest-path"]
    learn = list(range(len(DEFAULT_FRACTIONS)))
    prior, grids, score = fit_model_prior(costs, fold_betas, data.dim, labels, names, learn)
    *_, uniform = fit_model_prior(costs, fold_betas, data.dim, labels, names, learn, weights=(0.5,), masses=(0.25,))
    straight = ShortestPathModel()
    straight_beta = fit_beta(goal_costs(train_split, straight, list(DEFAULT_FRACTIONS)))
    print(f"{name}: prior {prior}, beta priors {grids} (mean log P {score:.4f}; uniform and flat {uniform:.4f}); "
          f"{len(labels)} held-out trajectories in {len(folds)} folds", flush=True)
    return {
        "models": [{"model": key, "prior": round(weight, 10), "beta": beta, "beta_prior": [round(q, 10) for q in grid]}
                   for key, weight, beta, grid in zip(names, prior, [shipped.beta, straight_beta], grids)],
        "fitted": {
            "method": "empirical Bayes: the prior (the learned model's weight 0.01-0.99 on the grid PRIOR_WEIGHTS), "
                      "and each model's new-person beta prior (mass 0.25 (flat), 0.5, 0.75, 0.9, 0.97 or 0.99 on "
                      "its own beta), maximising the adaptive predictor's "
                      "mean log P of the true goal at the learning fractions on held-out blocks, each from its own "
                      "earlier trajectories; the models of each fold trained without the block",
            "data": f"{dataset_name} training split, {len(train_split)} trajectories; held out: {how}",
            "folds": len(folds),
            "held_out_trajectories": len(labels),
            "mean_log_prob": score,
            "mean_log_prob_uniform_flat": uniform,
            "fold_beta_mean": dict(zip(names, fold_betas)),
        },
    }


def main() -> None:
    torch.set_num_threads(1)
    sets = [entry("walking", "thor-magni"), entry("reaching", "kinect")]
    out = ROOT / "models" / "predictor-prior.json"
    out.write_text(json.dumps({"version": PRIOR_VERSION, "sets": sets}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
