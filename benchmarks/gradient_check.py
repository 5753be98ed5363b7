"""Gradients the gradient emitters follow, against central differences, for the shipped models at search settings.

For the shipped tabletop job (``models/reaching.pt``, 2 barrier slots) and
the warehouse job (``models/walking.pt``), at the baseline layout and at
random feasible layouts with barriers, compares the autograd gradient of
``LayoutProblem.smooth_values`` (the smooth objective minus the constraint
penalty, what CMA-MEGA follows) with central differences of the same
function in every continuous solution variable (the barrier switches have
no gradient). The model runs at its search settings: the values at the
job's L-BFGS iterations (``model_iterations``, else the model's own), the
gradients (and so the differences of the same function) with
``HumanModel.for_gradients`` (at least 300). Prints, per layout, the relative error ``|g − d| / |d|`` and
the cosine between them at two step sizes, the relative error against each
coordinate's Theil–Sen slope of 11 values within the step (robust to an
isolated value where the optimiser settles in another local optimum), and writes
``results/gradient_check.json``.

With ``--scan N``, each layout's smooth objective is also evaluated at ``N``
points spaced by the smallest step along the coordinate with the largest
gradient, centred on the layout: the values, and the jumps among them (a
change more than 10× what the gradient predicts over one spacing, and over
1e-6). A smooth objective has none.

    python benchmarks/gradient_check.py [--layouts 6] [--steps 1e-3 1e-4] [--jobs tabletop warehouse] [--scan 41]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import torch
from scipy.stats import theilslopes

from _common import machine
from legibml.human import resolve_human
from legibml.scene import Scene
from legibml.search import LayoutEncoding, LayoutProblem, load_search_config

ROOT = Path(__file__).resolve().parents[1]


def gradient(problem: LayoutProblem, x: np.ndarray) -> np.ndarray:
    """The autograd gradient of the smooth objective at ``x``, zero in the barrier switches."""
    grad = problem._jacobian(torch.as_tensor(x[None]))[0, 0]
    grad[problem.encoding.switch_slice] = 0.0
    return grad


def check(problem: LayoutProblem, x: np.ndarray, full: np.ndarray,
          step: float) -> tuple[float | None, float | None, float | None]:
    """Relative error and cosine of the gradient ``full`` (:func:`gradient`) against central differences at ``x``,
    and the relative error against each coordinate's Theil–Sen slope (the median of the pairwise slopes) of
    the values at 11 points spaced ``step / 5`` within ``±step``: robust to the isolated values that an
    optimiser's other local optimum lifts or lowers, which a central difference takes whole.

    ``None`` for all three where both vanish (e.g. every barrier off while only barriers move).
    """
    enc = problem.encoding
    columns = [j for j in range(enc.solution_dim) if not enc.switch_slice.start <= j < enc.switch_slice.stop]
    grad = full[columns]
    offsets = np.linspace(-step, step, 11)
    trials = np.repeat(x[None], len(columns) * len(offsets), 0).reshape(len(columns), len(offsets), -1)
    for i, j in enumerate(columns):
        trials[i, :, j] += offsets
    with torch.no_grad():
        values = problem.smooth_values(torch.as_tensor(trials.reshape(-1, x.shape[0])))[:, 0].numpy()
    values = values.reshape(len(columns), len(offsets))
    diff = (values[:, -1] - values[:, 0]) / (2 * step)
    robust = np.array([theilslopes(v, offsets).slope for v in values])
    if np.allclose(values, values[:, 5:6], rtol=1e-12, atol=1e-9) and np.allclose(grad, 0.0, atol=1e-9):
        return None, None, None
    relative = float(np.linalg.norm(grad - diff) / max(np.linalg.norm(diff), 1e-12))
    cosine = float(grad @ diff / max(np.linalg.norm(grad) * np.linalg.norm(diff), 1e-12))
    return relative, cosine, float(np.linalg.norm(grad - robust) / max(np.linalg.norm(robust), 1e-12))


def scan(problem: LayoutProblem, x: np.ndarray, grad: np.ndarray, spacing: float, points: int) -> dict[str, object]:
    """The smooth objective along the continuous coordinate with the largest gradient ``grad``, and its jumps."""
    j = int(np.argmax(np.abs(grad)))
    offsets = (np.arange(points) - points // 2) * spacing
    trials = np.repeat(x[None], points, 0)
    trials[:, j] += offsets
    with torch.no_grad():
        values = problem.smooth_values(torch.as_tensor(trials))[:, 0].numpy()
    change = np.abs(np.diff(values))
    jumps = int(np.sum(change > np.maximum(10 * abs(grad[j]) * spacing, 1e-6)))
    return {"coordinate": j, "gradient": float(grad[j]), "spacing": spacing, "values": values.tolist(),
            "jumps": jumps, "range": float(values.max() - values.min())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", type=int, default=6, help="random feasible layouts per job")
    parser.add_argument("--steps", type=float, nargs="+", default=[1e-3, 1e-4])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--scan", type=int, default=0, help="points of a scan along one coordinate per layout")
    parser.add_argument("--jobs", nargs="+", choices=["tabletop", "warehouse"], default=["tabletop", "warehouse"])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "gradient_check.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"machine: {machine()}; torch threads {torch.get_num_threads()}; load {os.getloadavg()[0]:.2f}")
    rows = []
    for job in args.jobs:
        config = load_search_config(ROOT / "search" / f"{job}.toml")
        scene = Scene.from_file(ROOT / "search" / config.scene)
        model = "reaching.pt" if job == "tabletop" else "walking.pt"
        setup = resolve_human(scene, ROOT / "models" / model)
        if config.model_iterations is not None:  # the job's own iterations, as `legibml search` sets them
            setup.model.iterations = config.model_iterations
        layout = config.layout
        enc = LayoutEncoding(scene, barriers=layout.barriers, barrier_size=tuple(layout.barrier_size),
                             move_items=layout.move_items)
        problem = LayoutProblem(scene, setup.model, enc, list(config.archive.measures), config.algorithm.temperature,
                                config.algorithm.constraint_weight, beta=setup.beta)
        rng = np.random.default_rng(0)
        draws = enc.sample(20 * args.layouts, rng, p_on=1.0)
        draws = draws[enc.feasible(draws)][: args.layouts]
        for i, x in enumerate(np.concatenate([enc.encode(scene)[None], draws])):
            name = "baseline" if i == 0 else f"random {i}"
            grad = gradient(problem, x)
            for step in args.steps:
                relative, cosine, robust = check(problem, x, grad, step)
                rows.append({"job": job, "model": model, "layout": name, "step": step, "relative_error": relative,
                             "cosine": cosine, "relative_error_theil_sen": robust})
                text = "no dependence (both zero)" if relative is None else \
                    f"relative error {relative:7.3f}, cosine {cosine:6.3f}; against the Theil–Sen slopes {robust:7.3f}"
                print(f"{job:9s} {name:9s} h={step:.0e}: {text}", flush=True)
            if args.scan:
                line = scan(problem, x, grad, min(args.steps), args.scan)
                rows.append({"job": job, "model": model, "layout": name, "scan": line})
                print(f"{job:9s} {name:9s} scan of coordinate {line['coordinate']} (gradient {line['gradient']:.3g}), "
                      f"{args.scan} points {line['spacing']:.0e} apart: {line['jumps']} jumps, values spanning "
                      f"{line['range']:.3g}", flush=True)
    out = args.out
    out.write_text(json.dumps({"machine": machine(), "threads": args.threads, "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
