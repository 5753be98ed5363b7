"""The belief over models that adapts per person, against the learned model and the straight line, by held-out blocks.

Every figure comes from ``legibml evaluate --adapt --json`` as a user runs
it, on people the models never saw (the block schemes of
``benchmarks/block_validation.py``):

- ``thor-helmets`` / ``kinect-valid``: the shipped models and
  ``models/predictor-prior.json`` (fitted by leaving people out of the
  training split) on the shipped held-out split; THÖR-MAGNI adapts per
  helmet (``--adapt-by group``), Kinect (one actor) over the file.
- ``thor-person``, ``thor-logo``, ``kinect-logo``: for each fold the
  training config is trained on the fold's training part, the straight
  line's β fitted there, and the held-out part written as canonical CSV
  (with its people as groups) for the CLI; the prior's weights and new-person
  β priors are the shipped ones (fitted on the shipped training split, which
  holds some of these folds' test people: only those few numbers can carry
  that), centred on the fold's β.

For each scheme it prints accuracy and mean log P at 10–40 % for the
learned model, the straight line and the adaptive predictor, overall and
after 3 earlier trajectories of the same person, whether the issue's
figures are met (never more than 1 point of accuracy or 0.02 of mean
log P below the better model; 80 % of the learned model's gain kept after 3
trajectories where it wins), and the paired bootstrap intervals of
adaptive − each model. On the shipped schemes it also replays the
recordings through the online predictor (``legibml predict --model A
--model B --dataset ... --json``) and reports its largest accuracy gap to
``evaluate --adapt``.

    PYTHONPATH=. python benchmarks/adaptive_prediction.py --json benchmarks/results/adaptive_prediction.json
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import torch

from legibml.cli import main as cli
from block_validation import folds
from legibml.adaptation import adaptive_log_posteriors, fraction_indices, load_prior
from legibml.datasets import TrajectoryDataset, write_canonical
from legibml.bootstrap import paired_bootstrap
from legibml.evaluation import fit_beta, goal_costs
from legibml.observation import DEFAULT_FRACTIONS
from legibml.human import ShortestPathModel
from legibml.training import train

ROOT = Path(__file__).resolve().parents[1]
FRACTIONS = "0.1,0.2,0.3,0.4"
SHIPPED = {"thor-helmets": ("walking", "thor-magni", "group"), "kinect-valid": ("reaching", "kinect", "file")}
TRAINED = ("thor-person", "thor-logo", "kinect-logo")


def run_cli(args: list[str]) -> dict:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        code = cli(args)
    if code != 0:
        raise SystemExit(f"legibml {' '.join(args)} failed ({code})")
    return json.loads(out.getvalue())


def shipped_scheme(scheme: str) -> dict:
    name, dataset, by = SHIPPED[scheme]
    common = ["--dataset", dataset, "--split", "test", "--model", str(ROOT / "models" / f"{name}.pt"),
              "--model", "shortest-path", "--fractions", FRACTIONS, "--json", "--adapt-by", by]
    report = run_cli(["evaluate", *common, "--adapt"])
    replayed = run_cli(["predict", *common])
    report["replay"] = replayed
    return report


def trained_scheme(scheme: str) -> dict:
    """Each fold (:func:`block_validation.folds`) through ``legibml evaluate --adapt``; figures pooled over folds."""
    config = "reaching" if scheme.startswith("kinect") else "walking"
    shipped = json.loads((ROOT / "models" / "predictor-prior.json").read_text())
    weights = next(s for s in shipped["sets"] if s["models"][0]["model"] == config)["models"]
    pooled: dict[str, list] = {f"{who}{after}": [] for after in ("", "_after_3", "_after_10")
                               for who in ("learned", "straight", "adaptive")}
    posteriors = []
    for k, fold in enumerate(folds(scheme)):
        train_part, test_part = fold.split("train"), fold.split("test")
        with tempfile.TemporaryDirectory() as tmp:
            model = train(ROOT / "training" / f"{config}.toml", output=tmp, dataset=fold, progress=False,
                          log=lambda _: None).model
            straight = ShortestPathModel()
            straight.beta = fit_beta(goal_costs(train_part, straight, list(DEFAULT_FRACTIONS)))
            prior = Path(tmp) / "prior.json"
            prior.write_text(json.dumps({"version": 1, "sets": [{"models": [
                {**weights[0], "model": config, "beta": model.beta},
                {**weights[1], "model": "shortest-path", "beta": straight.beta}]}]}))
            csv, goals = Path(tmp) / "test.csv", Path(tmp) / "goals.csv"
            write_canonical(test_part, csv, goals)
            report = run_cli(["evaluate", "--trajectories", str(csv), "--goals", str(goals), "--in-model-frame",
                              "--model", str(Path(tmp) / f"{config}.pt"), "--model", "shortest-path", "--adapt",
                              "--adapt-by", "group" if scheme.startswith("thor") else "file", "--prior", str(prior),
                              "--fractions", FRACTIONS, "--json", "--resamples", "0"])
            posteriors.append(fold_posteriors(test_part, [model, straight], config, prior, scheme))
        n, n3 = report["n"], report["adaptive"]["after_n"]["3"]
        pooled["learned"].append((n, report["models"][0]["results"]))
        pooled["straight"].append((n, report["models"][1]["results"]))
        pooled["adaptive"].append((n, report["adaptive"]["results"]))
        for k in ("3", "10"):
            count, after = report["adaptive"]["after_n"][k], report["adaptive"]["models_after"][k]
            pooled[f"adaptive_after_{k}"].append((count, report["adaptive"]["after"][k]))
            pooled[f"learned_after_{k}"].append((count, list(after.values())[0]))
            pooled[f"straight_after_{k}"].append((count, list(after.values())[1]))
        print(f"  {scheme} fold {k}: {n} test trajectories ({n3} after 3), beta learned {model.beta:.3g}, "
              f"straight {straight.beta:.3g}", flush=True)
    out = {key: weighted(rows) for key, rows in pooled.items()}
    out["difference"] = pooled_differences(posteriors, scheme)
    return out


def fold_posteriors(test: TrajectoryDataset, models: list, config: str, prior_path: Path, scheme: str) -> dict:
    """The per-trajectory log posteriors the CLI's figures come from, by the same library calls, for pooling."""
    every, report, learn = fraction_indices([float(f) for f in FRACTIONS.split(",")])
    keys = [config, "shortest-path"]
    prior = load_prior(keys, prior_path)
    costs = [goal_costs(test, m, every) for m in models]
    groups = [t.group if scheme.startswith("thor") else "all" for t in test]
    run = adaptive_log_posteriors(costs, [m.beta for m in models], test.dim, groups, keys,
                                  [prior.weights[k] for k in keys], report, learn, [prior.beta_priors.get(k) for k in keys])
    return {"adaptive": run.log_posterior, "learned": costs[0].at(report).log_posterior(models[0].beta).numpy(),
            "straight": costs[1].at(report).log_posterior(models[1].beta).numpy(), "truth": costs[0].truth.numpy(),
            "people": np.array([t.group.split("|")[-1] for t in test]), "earlier": run.earlier}


def pooled_differences(parts: list[dict], scheme: str) -> dict:
    """95 % paired bootstrap intervals of adaptive − learned and adaptive − straight line, pooled over folds."""
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    out = {}
    for against in ("learned", "straight"):
        for units, blocks in (("walks", None), ("people", cat["people"])):
            if units == "people" and not scheme.startswith("thor"):
                continue
            d = paired_bootstrap(cat[against], cat["adaptive"], cat["truth"], blocks=blocks)
            out[f"{against}_by_{units}"] = {"accuracy": [list(v) for v in d.accuracy],
                                            "log_p": [list(v) for v in d.mean_log_prob]}
    return out


def weighted(rows: list[tuple[int, list[dict]]]) -> dict:
    """Accuracy and mean log P per fraction, pooled over folds by their trajectory counts."""
    rows = [(n, r) for n, r in rows if n and r]
    total = sum(n for n, _ in rows)
    if not total:
        return {"n": 0, "accuracy": [], "log_p": []}
    fractions = len(rows[0][1])
    return {"n": total,
            "accuracy": [sum(n * r[j]["accuracy"] for n, r in rows) / total for j in range(fractions)],
            "log_p": [sum(n * r[j]["mean_log_prob"] for n, r in rows) / total for j in range(fractions)]}


def summarise_shipped(report: dict) -> dict:
    def fig(results: list[dict], n: int) -> dict:
        return {"n": n, "accuracy": [r["accuracy"] for r in results], "log_p": [r["mean_log_prob"] for r in results]}

    a = report["adaptive"]
    out = {"learned": fig(report["models"][0]["results"], report["n"]),
           "straight": fig(report["models"][1]["results"], report["n"]),
           "adaptive": fig(a["results"], report["n"])}
    for k in ("3", "10"):
        after = list(a["models_after"][k].values())
        out[f"adaptive_after_{k}"] = fig(a["after"][k], a["after_n"][k])
        out[f"learned_after_{k}"] = fig(after[0], a["after_n"][k])
        out[f"straight_after_{k}"] = fig(after[1], a["after_n"][k])
    out |= {"model_belief": a["model_belief"], "prior": a["prior"],
           "difference": {f"{('learned', 'straight')[i]}_by_walks": {
               "accuracy": [f["accuracy"] for f in d["fractions"]], "log_p": [f["mean_log_prob"] for f in d["fractions"]]}
               for i, d in enumerate(a["difference"])}}
    replay = report["replay"]["results"]
    out["replay_accuracy"] = [r["accuracy"] for r in replay]
    out["replay_log_p"] = [r["mean_log_prob"] for r in replay]
    out["replay_gap"] = max(abs(r["accuracy"] - s["accuracy"]) for r, s in zip(replay, a["results"]))
    return out


def verdict(s: dict) -> dict:
    """Whether the issue's figures hold on a scheme."""
    checks = {}
    for label, (ad, le, st) in {"overall": ("adaptive", "learned", "straight"),
                                "after_3": ("adaptive_after_3", "learned_after_3", "straight_after_3"),
                                "after_10": ("adaptive_after_10", "learned_after_10", "straight_after_10")}.items():
        if not s[ad]["accuracy"]:
            continue
        acc_gap = [a - max(x, y) for a, x, y in zip(s[ad]["accuracy"], s[le]["accuracy"], s[st]["accuracy"])]
        logp_gap = [a - max(x, y) for a, x, y in zip(s[ad]["log_p"], s[le]["log_p"], s[st]["log_p"])]
        checks[label] = {"accuracy_minus_better": acc_gap, "log_p_minus_better": logp_gap,
                         "met": all(g >= -0.01 - 1e-9 for g in acc_gap) and all(g >= -0.02 for g in logp_gap)}
    if s["adaptive_after_3"]["accuracy"]:
        kept = []
        for a, x, y in zip(s["adaptive_after_3"]["accuracy"], s["learned_after_3"]["accuracy"],
                           s["straight_after_3"]["accuracy"]):
            kept.append(None if x <= y else (a - y) / (x - y))
        checks["gain_kept_after_3"] = kept
    return checks


def print_table(results: dict) -> None:
    fr = FRACTIONS.split(",")
    print(f"| scheme | predictor | n | {' | '.join(f'acc {f}' for f in fr)} | {' | '.join(f'logP {f}' for f in fr)} |")
    print("|---" * (3 + 2 * len(fr)) + "|")
    for scheme, s in results.items():
        for key in [f"{who}{after}" for after in ("", "_after_3", "_after_10") for who in ("straight", "learned", "adaptive")]:
            r = s[key]
            if not r["accuracy"]:
                continue
            cells = " | ".join(f"{a:.3f}" for a in r["accuracy"]) + " | " + " | ".join(f"{v:.3f}" for v in r["log_p"])
            print(f"| {scheme} | {key.replace('_', ' ')} | {r['n']} | {cells} |")
    print()
    for scheme, s in results.items():
        v = s["verdict"]
        line = ", ".join(f"{k}: {'met' if c['met'] else 'NOT met'} (accuracy - better "
                         f"{' '.join(f'{100 * g:+.1f}' for g in c['accuracy_minus_better'])} points; log P - better "
                         f"{' '.join(f'{g:+.3f}' for g in c['log_p_minus_better'])})"
                         for k, c in v.items() if isinstance(c, dict))
        kept = v.get("gain_kept_after_3")
        gain = "" if kept is None else "; learned's gain kept after 3: " + " ".join(
            "—" if g is None else f"{100 * g:.0f} %" for g in kept)
        replay = f"; replay - evaluate --adapt accuracy at most {s['replay_gap']:.3f}" if "replay_gap" in s else ""
        print(f"{scheme}: {line}{gain}{replay}")
    print("\nadaptive - each model, 95 % paired bootstrap intervals (accuracy in points):")
    for scheme, s in results.items():
        for key, d in s["difference"].items():
            acc = " | ".join(f"{100 * lo:+.1f} to {100 * hi:+.1f}" for lo, hi in d["accuracy"])
            logp = " | ".join(f"{lo:+.3f} to {hi:+.3f}" for lo, hi in d["log_p"])
            print(f"| {scheme} | {key.replace('_', ' ')} | {acc} | {logp} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--schemes", default=",".join([*SHIPPED, *TRAINED]))
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {}
    for scheme in args.schemes.split(","):
        print(f"{scheme} ...", flush=True)
        results[scheme] = summarise_shipped(shipped_scheme(scheme)) if scheme in SHIPPED else trained_scheme(scheme)
        results[scheme]["verdict"] = verdict(results[scheme])
    print(f"\ntorch threads {torch.get_num_threads()}, load average {os.getloadavg()[0]:.2f}")
    print_table(results)
    if args.json:
        args.json.write_text(json.dumps({"threads": torch.get_num_threads(), "load": os.getloadavg()[0],
                                         "results": results}, indent=2, default=float))


if __name__ == "__main__":
    np.seterr(divide="ignore")
    main()
