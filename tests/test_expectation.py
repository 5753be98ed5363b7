"""The cost-to-go's second-order expansion and the expected legibility objective built on it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from legibml.human import ShortestPathModel, load_model
from legibml.human.distribution import Spread
from legibml.human.expansion import couplings, learned_expansion
from legibml.legibility import TaskObjective, prediction_accuracy
from legibml.scene import Scene
from legibml.scene.scene import stack_scenes

from scenes import random_scene

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "search" / "scenes"


def _reaching(spread: float = 1.6) -> object:
    model = load_model(ROOT / "models" / "reaching.pt", clearance=0.02)
    model.iterations = 200
    model.spread = Spread(2, spread)
    return model


def test_learned_expansion_matches_the_envelope_gradient_and_resolved_costs() -> None:
    """``V(Q* + ΔQ, h* + Δh)`` from re-solved optima against the expansion: errors of third order."""
    model = _reaching()
    batch = Scene.from_file(SCENES / "tabletop-barriers.toml").to_batch()
    q = torch.tensor([[[0.25, 0.12, 0.04], [0.36, 0.1, 0.03]]], dtype=torch.float64)
    h = torch.nn.functional.normalize(torch.tensor([[[0.2, 1.0, 0.3], [-0.4, 1.0, 0.2]]], dtype=torch.float64), dim=-1)
    goals = batch.items[:, :4]
    found = model.cost_to_go_expansion(batch, q, goals, heading=h)
    with torch.no_grad():
        assert torch.allclose(found.total, model.cost_to_go(batch, q, goals, heading=h), rtol=1e-12)
    # The envelope gradient, by autograd through the tensor cost at the optimum.
    qq, hh = q.clone().requires_grad_(True), h.clone().requires_grad_(True)
    v = model.cost_to_go(batch, qq, goals, heading=hh)
    for g in range(goals.shape[1]):
        gq, gh = torch.autograd.grad(v[..., g].sum(), [qq, hh], retain_graph=True)
        cone = found.slope[..., g, None] * found.offset[..., g, :] / found.offset[..., g, :].norm(dim=-1, keepdim=True)
        assert torch.allclose(found.gradient[..., g, :3] + cone, gq, atol=1e-8)
        assert torch.allclose(found.gradient[..., g, 3:], gh, atol=1e-8)
    gen = torch.Generator().manual_seed(0)
    for size in (0.004, 0.008):
        move = torch.randn((1, 2, 6, 6), generator=gen, dtype=torch.float64)
        move = move / move.norm(dim=-1, keepdim=True) * size  # (B, P, K, E): 6 moves of each source
        with torch.no_grad():
            moved_q = (q[:, :, None] + move[..., :3]).reshape(1, 12, 3)
            moved_h = (h[:, :, None] + move[..., 3:]).reshape(1, 12, 3)
            solved = model.cost_to_go(batch, moved_q, goals, heading=moved_h).reshape(1, 2, 6, 4).permute(0, 1, 3, 2)
        error = (found.at(move) - solved).abs()
        first = (found.total.unsqueeze(-1) + torch.einsum("bpte,bpke->bptk", found.gradient, move)
                 + found.slope.unsqueeze(-1) * (found.offset.unsqueeze(-2) + move[:, :, None, :, :3]).norm(dim=-1)
                 - found.slope.unsqueeze(-1) * found.offset.norm(dim=-1).unsqueeze(-1) - solved).abs()
        # A re-solve among barriers now and then stops at another local optimum: judge 9 in 10 of the 48 moves.
        assert error.median() < 0.1 * first.median(), (size, error, first)
        assert (error < 1e-3).float().mean() >= 0.9, (size, error)


def test_the_hessian_colouring_follows_the_cost_couplings() -> None:
    coef = np.zeros(13)
    assert couplings(coef, 16) == 1
    coef[2] = 1e-3  # acceleration
    assert couplings(coef, 16) == 2
    coef[3] = 1e-6  # jerk
    assert couplings(coef, 16) == 3
    coef[12] = 0.1  # spacing: every segment against their mean
    assert couplings(coef, 16) == 16


@pytest.mark.parametrize("kind", ["walking", "reaching"])
def test_compiled_hessians_equal_autograd(kind: str) -> None:
    """The finite-difference Hessian in (x_0, h, interior) of the compiled gradient against autograd's, with the
    colouring a cost without spacing allows (reaching) and one coordinate at a time (walking: spacing)."""
    model = load_model(ROOT / "models" / f"{kind}.pt")
    scene = SCENES / ("warehouse.toml" if kind == "walking" else "tabletop-barriers.toml")
    batch = Scene.from_file(scene).to_batch()
    d = model.dim
    q = torch.tensor([[[6.0, 4.0]]] if kind == "walking" else [[[0.25, 0.12, 0.04]]], dtype=torch.float64)
    h = torch.nn.functional.normalize(torch.ones((1, 1, d), dtype=torch.float64), dim=-1)
    goals = batch.items[:, :1]
    with torch.no_grad():
        path = model._plan(batch, q, goals, h, trajectories=False).waypoints.reshape(1, model.waypoints + 1, d)
    context = model.context(batch)
    found = learned_expansion(path, torch.zeros(1, dtype=torch.long), context, model.coefficients, h.reshape(1, d))
    x0, hh, y = (t.clone().requires_grad_(True) for t in (path[:, :1], h.reshape(1, 1, d), path[:, 1:-1]))
    cost = model.cost(torch.cat([x0, y, path[:, -1:]], 1)[None], context, hh).sum()
    grads = torch.autograd.grad(cost, [x0, hh, y], create_graph=True)
    flat = torch.cat([g.reshape(-1) for g in grads])
    rows = []
    for i in range(flat.shape[0]):
        parts = torch.autograd.grad(flat[i], [x0, hh, y], retain_graph=True, allow_unused=True)
        rows.append(torch.cat([(torch.zeros_like(v) if g is None else g).reshape(-1) for g, v in zip(parts, [x0, hh, y])]))
    full = torch.stack(rows).detach()
    e = 2 * d
    schur = full[:e, :e] - full[:e, e:] @ torch.linalg.solve(full[e:, e:], full[e:, :e])
    assert torch.allclose(found.gradient[0], flat[:e].detach(), atol=1e-9)
    assert torch.allclose(found.hessian[0], schur, rtol=1e-4, atol=1e-5 * float(full.abs().max()))


def _random_layouts(count: int, seed: int) -> list[Scene]:
    base = Scene.from_file(SCENES / "tabletop-barriers.toml")
    rng = np.random.default_rng(seed)
    out: list[Scene] = []
    while len(out) < count:
        try:
            out.append(base.with_layout(item_positions=rng.uniform([0.06, 0.18], [0.54, 0.3], (6, 2)),
                                        barrier_centers=rng.uniform([0.06, 0.06], [0.54, 0.28], (2, 2)),
                                        barrier_angles=rng.uniform(-90, 90, 2)))
        except Exception:  # an invalid draw (overlap, unreachable): draw again
            continue
    return out


@pytest.mark.parametrize("kind", ["learned", "shortest-path", "shortest-path, no barriers"])
def test_the_expansion_estimate_agrees_with_solving_every_draw(kind: str) -> None:
    """Within 1 % of the ceiling on random layouts with barriers; the shortest path's exactly without barriers,
    and within 5 % among them, where a draw that sees past a barrier's corner changes its route."""
    layouts = _random_layouts(4, 1)
    if kind.endswith("no barriers"):
        layouts = [Scene.from_file(SCENES / "tabletop.toml").with_layout(item_positions=s.item_positions)
                   for s in layouts]
    scene = layouts[0]
    batch = stack_scenes(layouts)
    if kind == "learned":
        model = _reaching()
        model.iterations = 80
        objective = TaskObjective.from_scene(scene, model.beta).with_draws(8, 3)
    else:
        model = ShortestPathModel(clearance=0.02, spread=0.15)
        objective = TaskObjective.from_scene(scene).with_draws(16, 3)
    estimate = objective.evaluate(batch, model)
    reference = objective.evaluate(batch, model, method="optimiser")
    error = (estimate.objective - reference.objective).abs() / objective.ceiling
    bound = {"learned": 0.01, "shortest-path": 0.05, "shortest-path, no barriers": 1e-12}[kind]
    assert error.max() < bound, (estimate.objective, reference.objective)
    again = objective.evaluate(batch, model)
    assert torch.equal(again.objective, estimate.objective)  # common random numbers: deterministic
    alone = objective.evaluate(stack_scenes(layouts[1:2]), model)
    assert alone.objective[0] == pytest.approx(float(estimate.objective[1]), abs=1e-9)  # whatever the batch


def test_without_spread_the_expected_objective_is_the_exact_one() -> None:
    rng = np.random.default_rng(5)
    scene = random_scene(rng, 4, barriers=1)
    model = ShortestPathModel(clearance=scene.clearance, spread=0.0)
    exact = TaskObjective.from_scene(scene)
    batch = scene.to_batch()
    expected = exact.with_draws(4, 0).evaluate(batch, model)
    assert expected.objective[0] == pytest.approx(float(exact(batch, model)[0]), abs=1e-9)
    assert torch.allclose(prediction_accuracy(expected, exact.task).accuracy,
                          prediction_accuracy(exact.evaluate(batch, model), exact.task).accuracy)


def test_another_draw_seed_gives_another_estimate_of_the_same_value() -> None:
    layouts = _random_layouts(3, 2)
    batch = stack_scenes(layouts)
    model = ShortestPathModel(clearance=0.02, spread=0.15)
    objective = TaskObjective.from_scene(layouts[0]).with_draws(256, 0)
    first = objective(batch, model)
    second = objective.with_draws(256, 1)(batch, model)
    assert not torch.equal(first, second)
    assert ((first - second).abs() / objective.ceiling).max() < 0.02


def test_expected_objective_settings_are_checked() -> None:
    scene = Scene.from_file(SCENES / "tabletop.toml")
    objective = TaskObjective.from_scene(scene)
    with pytest.raises(ValueError, match="draws"):
        objective.with_draws(0)
    with pytest.raises(ValueError, match="draw_seed"):
        objective.with_draws(4, -1)
    model = ShortestPathModel(spread=0.1)
    with pytest.raises(ValueError, match="surrogate"):
        objective.with_draws(4).evaluate(scene.to_batch(), model, temperature=0.05, method="optimiser")
    with pytest.raises(ValueError, match="observed"):
        objective.with_draws(4).evaluate(scene.to_batch(), model, observed=lambda p: p)


@pytest.mark.parametrize("kind", ["shortest-path", "learned"])
def test_expected_surrogate_gradient_matches_central_differences(kind: str) -> None:
    """The smooth expected objective (by the expansions, through the optima, the reparameterised draws and the
    envelope gradients) against central differences of the same function, in the items' and barriers' poses."""
    from legibml.search import LayoutEncoding, LayoutProblem

    scene = Scene.from_file(SCENES / ("tabletop-barriers.toml" if kind == "shortest-path" else "tabletop.toml"))
    if kind == "learned":
        model = _reaching(1.66)
        model.iterations = 80
        objective = TaskObjective.from_scene(scene, model.beta).with_draws(16, 0)
    else:
        model = ShortestPathModel(clearance=scene.clearance, spread=0.15)
        objective = TaskObjective.from_scene(scene).with_draws(16, 0)
    encoding = LayoutEncoding(scene, barriers=2, barrier_size=(0.1, 0.02))
    problem = LayoutProblem(scene, model, encoding, ["min_item_distance"], temperature=0.05, objective=objective)
    x0 = torch.as_tensor(encoding.encode(scene), dtype=torch.float64)
    x = x0.clone().requires_grad_(True)
    value = problem.smooth_values(x[None])[0, 0]
    (grad,) = torch.autograd.grad(value, x)
    rng = np.random.default_rng(0)
    direction = torch.as_tensor(rng.normal(size=x0.shape))
    direction[encoding.switch_slice] = 0.0
    direction = direction / direction.norm()
    step = 1e-4
    with torch.no_grad():
        plus = problem.smooth_values((x0 + step * direction)[None])[0, 0]
        minus = problem.smooth_values((x0 - step * direction)[None])[0, 0]
    numeric = float((plus - minus) / (2 * step))
    analytic = float(grad @ direction)
    assert analytic == pytest.approx(numeric, rel=0.1, abs=1e-3)


def test_autograd_schur_complement_matches_the_compiled_expansion() -> None:
    """The recorded curvature the surrogate differentiates (``LearnedModel.schur_complement``) and the compiled
    expansion's, by finite differences of the compiled gradient, are the same matrices, with and without a
    heading."""
    model = _reaching()
    batch = Scene.from_file(SCENES / "tabletop-barriers.toml").to_batch()
    q = torch.tensor([[[0.25, 0.12, 0.04], [0.36, 0.1, 0.03]]], dtype=torch.float64)
    h = torch.nn.functional.normalize(torch.tensor([[[0.2, 1.0, 0.3], [-0.4, 1.0, 0.2]]], dtype=torch.float64), dim=-1)
    goals = batch.items[:, :4]
    context = model.context(batch)
    for heading in (h, None):
        with torch.no_grad():
            paths = model.plan(batch, q, goals, heading=heading)
        rows = paths.waypoints.reshape(8, *paths.waypoints.shape[-2:])
        head = None if heading is None else heading[:, :, None, :].expand(1, 2, 4, 3).reshape(8, 3)
        compiled = learned_expansion(rows, torch.zeros(8, dtype=torch.int64), context, model.coefficients, head)
        recorded = model.schur_complement(rows[None], context, None if head is None else head[None])[0]
        assert recorded.shape == compiled.hessian.shape
        scale = compiled.hessian.abs().amax((-1, -2), keepdim=True)
        assert ((recorded.detach() - compiled.hessian).abs() / scale).max() < 1e-3  # the compiled step: ~1e-4


def test_walking_surrogate_gradient_follows_the_curvature() -> None:
    """A walking model's costs-to-go depend on the heading, and the curvature of their expansions moves with the
    layout (the cost's third derivatives): the warehouse job's smooth objective at a random layout with barriers
    against central differences, within 2 %."""
    from legibml.human import resolve_human
    from legibml.search import LayoutEncoding, LayoutProblem, load_search_config

    config = load_search_config(ROOT / "search" / "warehouse.toml")
    scene = Scene.from_file(ROOT / "search" / config.scene)
    setup = resolve_human(scene, ROOT / "models" / "walking.pt")
    setup.model.iterations = config.model_iterations or setup.model.iterations
    layout = config.layout
    encoding = LayoutEncoding(scene, barriers=layout.barriers, barrier_size=tuple(layout.barrier_size),
                              move_items=layout.move_items)
    objective = TaskObjective.from_scene(scene, setup.beta).with_draws(16, 0)
    problem = LayoutProblem(scene, setup.model, encoding, list(config.archive.measures),
                            config.algorithm.temperature, config.algorithm.constraint_weight, objective=objective,
                            beta=setup.beta)
    draws = encoding.sample(120, np.random.default_rng(0), p_on=1.0)
    x0 = torch.as_tensor(draws[encoding.feasible(draws)][0], dtype=torch.float64)
    x = x0.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(problem.smooth_values(x[None])[0, 0], x)
    direction = grad.detach().clone()
    direction[encoding.switch_slice] = 0.0
    direction = direction / direction.norm()
    step = 1e-3
    with torch.no_grad():
        plus, minus = problem.smooth_values(torch.stack([x0 + step * direction, x0 - step * direction]))[:, 0]
    numeric = float((plus - minus) / (2 * step))
    assert numeric > 1.0  # the objective depends on the layout here
    assert float(grad @ direction) == pytest.approx(numeric, rel=0.02)
