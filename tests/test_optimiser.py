"""The compiled learned cost and its L-BFGS: against the tensor cost, autograd, and scipy's L-BFGS-B."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize
import shapely
import torch

from legibml.geometry import resample_polyline
from legibml.human import FEATURES, LearnedModel, ShortestPathModel
from legibml.human.features import Context
from legibml.human.kernel import cost_and_gradient
from legibml.human.optimiser import minimise_trajectories, preconditioner
from legibml.scene import Scene, stack_scenes

ROOT = Path(__file__).resolve().parents[1]


def _setting(kind: str) -> tuple[LearnedModel, Scene, torch.Tensor, torch.Tensor]:
    """A shipped model, a scene with obstacles, and the box its trajectories are drawn in."""
    if kind == "reaching":
        model = LearnedModel.load(ROOT / "models" / "reaching.pt")
        scene = Scene.from_file(ROOT / "search" / "scenes" / "tabletop-barriers.toml")
        return model, scene, torch.tensor([0.0, 0.0, -0.04]), torch.tensor([0.6, 0.34, 0.2])
    model = LearnedModel.load(ROOT / "models" / "walking.pt")
    scene = Scene.from_file(ROOT / "search" / "scenes" / "warehouse.toml")
    return model, scene, torch.tensor([-0.5, -0.5]), torch.tensor([12.5, 8.5])


def _trajectories(lo: torch.Tensor, hi: torch.Tensor, rows: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Smooth random trajectories ``(1, rows, 17, D)`` in a box (some leave it, some cross obstacles), and headings."""
    gen = torch.Generator().manual_seed(seed)
    lo, hi = lo.to(torch.float64), hi.to(torch.float64)
    ends = lo + torch.rand((rows, 2, lo.shape[0]), generator=gen, dtype=torch.float64) * (hi - lo)
    frac = torch.linspace(0, 1, 17, dtype=torch.float64)[:, None]
    bend = torch.sin(torch.pi * frac) * torch.randn((rows, 1, lo.shape[0]), generator=gen, dtype=torch.float64)
    x = ends[:, :1] + frac * (ends[:, 1:] - ends[:, :1]) + 0.1 * (hi - lo) * bend
    heading = torch.nn.functional.normalize(torch.randn((1, rows, lo.shape[0]), generator=gen, dtype=torch.float64),
                                            dim=-1)
    return x[None], heading


@pytest.mark.parametrize("kind", ["reaching", "walking"])
@pytest.mark.parametrize("term", ["penalty", "spacing", *FEATURES])
def test_compiled_cost_and_gradient_equal_the_tensor_cost_and_autograd(kind: str, term: str) -> None:
    model, scene, lo, hi = _setting(kind)
    weights = torch.zeros(len(FEATURES), dtype=torch.float64)
    if term in FEATURES:
        weights[FEATURES.index(term)] = 1.0
    probe = model.with_weights(weights, torch.ones(len(FEATURES), dtype=torch.float64))
    probe.spacing = 1.0 if term == "spacing" else 0.0
    coefficients = probe.coefficients
    context = probe.context(scene.to_batch())
    x, heading = _trajectories(lo, hi, 48, seed=len(term))
    for head in (None, heading):
        xx = x.clone().requires_grad_(True)
        expected = probe.cost(xx, context, head)
        (grad,) = torch.autograd.grad(expected.sum(), xx)
        value, compiled = cost_and_gradient(x, context, coefficients, head)
        scale = expected.abs().amax().clamp(min=1e-12)
        assert (value - expected).abs().max() <= 1e-12 * scale, term
        inner = grad[..., 1:-1, :]
        assert (compiled[..., 1:-1, :] - inner).abs().max() <= 1e-9 * inner.abs().amax().clamp(min=1e-12), term
        assert (compiled[..., 0, :] == 0).all() and (compiled[..., -1, :] == 0).all()
        _, with_source = cost_and_gradient(x, context, coefficients, head, source=True)
        assert (with_source[..., 1:, :] == compiled[..., 1:, :]).all()
        first = grad[..., 0, :]
        assert (with_source[..., 0, :] - first).abs().max() <= 1e-9 * grad.abs().amax().clamp(min=1e-12), term


def test_compiled_cost_in_free_space_has_no_scene_terms() -> None:
    model, _, lo, hi = _setting("reaching")
    x, heading = _trajectories(lo, hi, 16, seed=3)
    context = model.context(None)
    value, _ = cost_and_gradient(x, context, model.coefficients, heading)
    assert torch.allclose(value, model.cost(x, context, heading), rtol=1e-12, atol=0)


def _problem(kind: str, rows: int, seed: int) -> tuple[LearnedModel, torch.Tensor, tuple[np.ndarray, np.ndarray],
                                                       Context]:
    """Optimiser inputs for ``rows`` shortest-path starts between free points of a shipped scene.

    Returns:
        The model, the initial trajectories ``(rows, L + 1, D)``, the preconditioner's metric terms and the
        scene's context.
    """
    model, scene, lo, hi = _setting(kind)
    batch = scene.to_batch()
    rng = np.random.default_rng(seed)
    planar = ShortestPathModel(model.clearance)
    blockers = scene.obstacle_shapes(model.clearance)
    points: list[list[float]] = []
    while len(points) < 2 * rows:
        p = rng.uniform(scene.bounds[0] + 0.05, scene.bounds[1] - 0.05)
        if not any(shape.buffer(0.02).contains(shapely.Point(p)) for shape in blockers):
            points.append(p.tolist())
    ends = torch.tensor(points, dtype=torch.float64).reshape(rows, 2, 2)
    paths = planar.plan(batch, ends[None, :, 0], ends[None, :, 1])
    init = resample_polyline(paths.waypoints[0, torch.arange(rows), torch.arange(rows)], model.waypoints + 1)
    if model.dim == 3:
        init = torch.cat([init, torch.zeros_like(init[..., :1])], -1)
    return model, init, model.metric_terms(model.waypoints, False), model.context(batch)


@pytest.mark.parametrize("kind", ["reaching", "walking"])
def test_optimum_matches_scipy_lbfgsb_on_the_tensor_cost(kind: str) -> None:
    model, init, metric, context = _problem(kind, 6, seed=1)
    if kind == "walking":  # among the shelves the two can settle on different sides of one; not in the open
        context = dataclasses.replace(context, polygons=None)
    coefficients = model.coefficients
    best, taken = minimise_trajectories(init, metric, torch.zeros(6, dtype=torch.int64), context, coefficients,
                                        iterations=400)
    assert (taken <= 400).all()
    for row in range(6):
        ends, start = init[row, [0, -1]], init[row, 1:-1]
        u = torch.from_numpy(preconditioner(float((ends[1] - ends[0]).norm().clamp(min=1e-3)), *metric))

        def fun(z: np.ndarray, ends: torch.Tensor = ends, start: torch.Tensor = start,
                u: torch.Tensor = u) -> tuple[float, np.ndarray]:
            y = torch.tensor(z, dtype=torch.float64).reshape(model.waypoints - 1, -1).requires_grad_(True)
            path = torch.cat([ends[:1], start + u @ y, ends[1:]])[None, None]  # the same preconditioned variables
            value = model.cost(path, context)[0, 0]
            (grad,) = torch.autograd.grad(value, y)
            return float(value.detach()), grad.reshape(-1).numpy()

        reference = scipy.optimize.minimize(fun, np.zeros(start.numel()), jac=True, method="L-BFGS-B",
                                            options={"maxiter": 5000, "gtol": 1e-10, "ftol": 1e-15})
        ours = model.cost(best[row][None, None], context)[0, 0]
        # As low as scipy's (some rows converge slowly for both: within 1e-5 at 400 iterations).
        assert float(ours) <= reference.fun + 1e-5 * abs(reference.fun), (row, float(ours), reference.fun)


@pytest.mark.parametrize("kind", ["reaching", "walking"])
def test_each_row_is_solved_as_if_alone(kind: str) -> None:
    """Bit for bit, even where the optimum is flat or unconverged: a batch never moves a row's result."""
    model, init, metric, context = _problem(kind, 8, seed=2)
    coefficients = model.coefficients
    layout = torch.zeros(8, dtype=torch.int64)
    together, taken = minimise_trajectories(init, metric, layout, context, coefficients, iterations=300)
    assert taken.max() <= 300
    for row in (0, 5):
        alone, _ = minimise_trajectories(init[row:row + 1], metric, layout[:1], context, coefficients, iterations=300)
        assert torch.equal(alone[0], together[row])


def test_preconditioner_is_the_tensor_factorisation() -> None:
    model = LearnedModel.load(ROOT / "models" / "reaching.pt")
    chord = torch.tensor([0.05, 0.3, 1.7], dtype=torch.float64)
    for heading in (False, True):
        factor = torch.linalg.cholesky(model.metric(chord, model.waypoints, heading))
        eye = torch.eye(model.waypoints - 1, dtype=torch.float64).expand_as(factor)
        expected = torch.linalg.solve_triangular(factor.transpose(-1, -2), eye, upper=True) * chord[:, None, None]
        for c, u in zip(chord.tolist(), expected):
            ours = preconditioner(c, *model.metric_terms(model.waypoints, heading))
            assert np.allclose(ours, u.numpy(), rtol=1e-9, atol=1e-12 * float(u.abs().max()))


def test_rows_see_their_own_layout() -> None:
    model, scene, _, _ = _setting("reaching")
    moved = scene.with_layout(barrier_centers=np.array([[0.3, 0.1], [0.45, 0.2]]))
    batch = stack_scenes([moved, scene])
    context = model.context(batch)
    _, init, metric, _ = _problem("reaching", 4, seed=4)
    coefficients = model.coefficients
    both, _ = minimise_trajectories(init.repeat(2, 1, 1), metric, torch.tensor([0, 0, 0, 0, 1, 1, 1, 1]), context,
                                    coefficients)
    for layout, single in enumerate((moved, scene)):
        alone, _ = minimise_trajectories(init, metric, torch.zeros(4, dtype=torch.int64),
                                         model.context(single.to_batch()), coefficients)
        assert torch.equal(both[4 * layout:4 * layout + 4], alone)


def test_compiled_loops_keep_torchs_thread_count() -> None:
    """numba's OpenMP layer resets the process's thread count when it starts; torch's must stay as set."""
    code = ("import torch; torch.set_num_threads(1)\n"
            "import numba\n"
            "from legibml.human.visibility import use_torch_threads\n"
            "use_torch_threads()\n"
            "print(torch.get_num_threads(), numba.get_num_threads())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["1", "1"]
