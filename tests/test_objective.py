"""The legibility objective: DP equals enumeration, posteriors, invariances, surrogate gradients."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from legibml.human import ShortestPathModel
from legibml.legibility import (
    TaskObjective,
    env_legibility,
    exact_env_legibility,
    goal_posterior,
    margin,
    smooth_env_legibility,
)
from legibml.scene import Scene, stack_scenes
from tests.reference import enumerated_objective
from tests.scenes import random_scene
from tests.test_task import random_dag

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("mode", ["fixed", "previous-goal"])
@pytest.mark.parametrize("m", range(1, 8))
def test_dp_equals_enumeration(mode: str, m: int) -> None:
    rng = np.random.default_rng(100 + m)
    p = 0.6 if m >= 6 else float(rng.uniform(0, 0.7))  # keep the literal enumeration affordable
    scene = random_scene(rng, m, barriers=int(rng.integers(0, 3)), precedence=random_dag(rng, m, p),
                         start_mode=mode, clearance=float(rng.uniform(0, 0.02)))
    model = ShortestPathModel(scene.clearance)
    with torch.no_grad():
        fast = float(TaskObjective.from_scene(scene)(scene.to_batch(), model)[0])
    (slow,) = enumerated_objective([scene], model)
    assert fast == pytest.approx(slow, abs=1e-9, rel=1e-12)


def test_shipped_scenes_dp_equals_enumeration(tabletop_barriers, warehouse) -> None:
    uniform = tabletop_barriers.to_dict()
    uniform["task"].update(first="robot", robot_policy="uniform")
    for scene in (tabletop_barriers, warehouse, Scene.from_dict(uniform)):
        model = ShortestPathModel(scene.clearance)
        with torch.no_grad():
            fast = float(TaskObjective.from_scene(scene).with_draws(None)(scene.to_batch(), model)[0])
        assert fast == pytest.approx(enumerated_objective([scene], model)[0], abs=1e-9)


def test_posteriors_sum_to_one(tabletop_barriers) -> None:
    obj = TaskObjective.from_scene(tabletop_barriers)
    with torch.no_grad():
        ev = obj.evaluate(tabletop_barriers.to_batch(), ShortestPathModel(0.02))
    for k, group in enumerate(ev.groups):
        for g in group.valid:
            sums = ev.posterior[0, k, g].sum(-1)
            torch.testing.assert_close(sums, torch.ones_like(sums), rtol=0, atol=1e-12)
            outside = [h for h in range(ev.posterior.shape[-1]) if h not in group.valid]
            assert torch.all(ev.posterior[0, k, g][:, outside] == 0)


def test_translation_invariance() -> None:
    rng = np.random.default_rng(7)
    scene = random_scene(rng, 5, barriers=2, precedence=[["t0", "t3"], ["t1", "t4"]])
    moved = scene.translated([3.7, -2.1])
    model = ShortestPathModel(scene.clearance)
    with torch.no_grad():
        a = TaskObjective.from_scene(scene)(scene.to_batch(), model)
        b = TaskObjective.from_scene(moved)(moved.to_batch(), model)
    assert float(a) == pytest.approx(float(b), abs=1e-9)


def test_lone_valid_goal_scores_one_per_fraction() -> None:
    rng = np.random.default_rng(3)
    scene = random_scene(rng, 4, barriers=1, precedence=[["t0", "t1", "t2", "t3"]])
    model = ShortestPathModel(scene.clearance)
    with torch.no_grad():
        value = float(TaskObjective.from_scene(scene)(scene.to_batch(), model)[0])
    assert value == pytest.approx(4 * len(scene.spec.legibility.fractions), abs=1e-12)


def test_batched_equals_single() -> None:
    rng = np.random.default_rng(11)
    base = random_scene(rng, 4, barriers=2, precedence=[["t0", "t2"]], start_mode="previous-goal")
    layouts = [base]
    while len(layouts) < 6:
        try:
            layouts.append(base.with_layout(item_positions=rng.uniform(0.05, 0.95, (4, 2)),
                                            barrier_centers=rng.uniform(0.1, 0.9, (2, 2))))
        except ValueError:
            continue
    model = ShortestPathModel(base.clearance)
    obj = TaskObjective.from_scene(base)
    with torch.no_grad():
        batched = obj(stack_scenes(layouts), model)
        single = torch.cat([obj(s.to_batch(), model) for s in layouts])
    torch.testing.assert_close(batched, single, rtol=0, atol=1e-12)


def test_posterior_by_hand() -> None:
    # Two goals; at Q the excess costs are 0 (true) and 0.3; beta 2.
    post = goal_posterior(torch.tensor(0.5, dtype=torch.float64), torch.tensor([0.5, 0.6], dtype=torch.float64),
                          torch.tensor([1.0, 0.8], dtype=torch.float64), torch.tensor([True, True]), beta=2.0)
    expected = torch.softmax(torch.tensor([0.0, -2.0 * 0.3], dtype=torch.float64), 0)
    torch.testing.assert_close(post, expected)
    valid = torch.tensor([True, True])
    assert float(margin(post, valid)) == pytest.approx(float(expected[0] - expected[1]))
    assert float(env_legibility(post, torch.tensor(0), valid, 1.5)) == pytest.approx(float(expected[0] - expected[1]))
    assert float(env_legibility(post, torch.tensor(1), valid, 1.5)) == -1.5


def test_tie_is_wrong_and_unreachable_goal_has_zero_probability() -> None:
    p = goal_posterior(torch.tensor(0.0), torch.tensor([1.0, 1.0, float("inf")]), torch.tensor([1.0, 1.0, 2.0]),
                       torch.tensor([True, True, True]), beta=5.0)
    torch.testing.assert_close(p, torch.tensor([0.5, 0.5, 0.0]))
    assert float(env_legibility(p, torch.tensor(0), torch.tensor([True, True, True]), 1.0)) == -1.0


@pytest.mark.parametrize("seed", range(3))
def test_compiled_env_legibility_equals_the_tensor_functions(seed: int) -> None:
    # Random costs with unreachable goals, infinite prefixes, lone valid goals and exact ties.
    rng = np.random.default_rng(seed)
    b, p, f, g = 40, 9, 3, 5
    from_q = rng.uniform(0, 1, (b, p, f, g))
    from_q[rng.uniform(size=from_q.shape) < 0.1] = np.inf
    from_s = rng.uniform(0.5, 1.5, (b, p, g))
    from_s[rng.uniform(size=from_s.shape) < 0.1] = np.inf
    prefix = rng.uniform(0, 0.5, (b, p, f))
    prefix[rng.uniform(size=prefix.shape) < 0.05] = np.inf
    from_q[:4, :, :, 1] = from_q[:4, :, :, 0]  # ties between goals 0 and 1 in the first layouts
    from_s[:4, :, 1] = from_s[:4, :, 0]
    valid = torch.as_tensor(rng.uniform(size=(p, g)) < 0.6)
    true = torch.as_tensor(rng.integers(0, g, p))
    valid[torch.arange(p), true] = True
    valid[0] = False
    valid[0, true[0]] = True  # a lone valid goal
    args = [torch.as_tensor(x) for x in (prefix, from_q, from_s)]
    post, leg = exact_env_legibility(*args, valid, true, 3.0, 0.7)
    full_valid = valid[None, :, None, :].expand(b, p, f, g)
    expected = goal_posterior(args[0], args[1], args[2][:, :, None, :].expand(b, p, f, g), full_valid, 3.0)
    expected_leg = env_legibility(expected, true.view(1, p, 1).expand(b, p, f), full_valid, 0.7)
    unreachable = ~torch.isfinite(args[2].gather(2, true.view(1, p, 1).expand(b, p, 1)))
    expected_leg = torch.where(unreachable, torch.full_like(expected_leg, -0.7), expected_leg)
    torch.testing.assert_close(post, expected, rtol=0, atol=1e-13)
    torch.testing.assert_close(leg, expected_leg, rtol=0, atol=1e-13)
    assert (leg[:4] == -0.7).any()  # ties count as wrong in both


def test_smooth_surrogate_limits() -> None:
    torch.manual_seed(0)
    logits = torch.randn(200, 4, dtype=torch.float64) * 3
    post = torch.softmax(logits, -1)
    valid = torch.ones_like(post, dtype=torch.bool)
    true = torch.randint(0, 4, (200,))
    exact = env_legibility(post, true, valid, 0.7)
    for tau in (1e-2, 1e-3, 1e-4):
        smooth = smooth_env_legibility(post, true, valid, 0.7, tau)
        assert torch.all(smooth >= -0.7 - 1e-12) and torch.all(smooth <= 1 + 1e-12)
    p_true = post.gather(1, true[:, None])[:, 0]
    rival = post.masked_fill(torch.nn.functional.one_hot(true, 4).bool(), 0).max(1).values
    clear = (p_true - rival).abs() > 0.05
    torch.testing.assert_close(smooth[clear], exact[clear], rtol=0, atol=1e-3)


def test_smooth_objective_gradient_matches_finite_differences(tabletop_barriers) -> None:
    scene = tabletop_barriers
    obj = TaskObjective.from_scene(scene)
    model = ShortestPathModel(scene.clearance)
    batch = scene.to_batch()

    def value(items: torch.Tensor, centers: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
        return obj(batch.replace(items=items, barrier_centers=centers, barrier_angles=angles), model, temperature=0.05)[0]

    params = [batch.items.clone().requires_grad_(True), batch.barrier_centers.clone().requires_grad_(True),
              batch.barrier_angles.clone().requires_grad_(True)]
    grads = torch.autograd.grad(value(*params), params)
    h = 1e-6
    for which, (param, grad) in enumerate(zip(params, grads)):
        flat = param.detach().reshape(-1)
        for i in range(flat.numel()):
            up, down = [p.detach().clone() for p in params], [p.detach().clone() for p in params]
            up[which].view(-1)[i] += h
            down[which].view(-1)[i] -= h
            with torch.no_grad():
                fd = (value(*up) - value(*down)) / (2 * h)
            assert float(grad.reshape(-1)[i]) == pytest.approx(float(fd), rel=1e-4, abs=1e-6), (which, i)


def test_turn_taking_scores_only_the_humans_states(tabletop) -> None:
    """Alternating turns keep each human state's score and reweight it; robot states drop out."""
    from legibml.task import TurnTaking

    model = ShortestPathModel(tabletop.clearance)
    batch = tabletop.to_batch()
    plain = TaskObjective(tabletop.task, tabletop.goal_indices(), 10.0, 1.0, [0.2, 0.4, 0.6])
    scores = {(g.start, g.valid): float(s) for g, s in zip(plain.groups, plain.evaluate(batch, model).legibility[0]
                                                            .sum((1, 2)))}
    for first in ("human", "robot"):
        turns = TurnTaking("alternate", first, "uniform")
        alt = TaskObjective(tabletop.task, tabletop.goal_indices(), 10.0, 1.0, [0.2, 0.4, 0.6], turns=turns)
        value = float(alt.evaluate(batch, model).objective[0])
        expected = sum(g.weight * scores[(g.start, g.valid)] for g in alt.groups)
        assert value == pytest.approx(expected, rel=1e-12)
        assert all(turns.human_moves(bin(d).count("1")) for g in alt.groups for d in g.done)


def test_breakdown_sums_to_the_objective(tabletop_barriers: Scene) -> None:
    objective = TaskObjective.from_scene(tabletop_barriers)
    batch = stack_scenes([tabletop_barriers, tabletop_barriers.translated([0.0, 0.0])])
    with torch.no_grad():
        evaluation = objective.evaluate(batch, ShortestPathModel(tabletop_barriers.clearance))
    names = tabletop_barriers.task.subtasks
    for layout in range(2):
        states = evaluation.breakdown(names, objective.fractions, layout)
        assert len(states) == len(objective.groups)
        total = sum(st["weight"] * st["score"] for st in states)
        assert total == pytest.approx(float(evaluation.objective[layout]), rel=1e-12)
        for st in states:
            assert st["score"] == pytest.approx(sum(goal["score"] for goal in st["goals"]))
            for goal in st["goals"]:
                for row in goal["fractions"]:
                    assert set(row["posterior"]) == set(st["valid"])
                    assert sum(row["posterior"].values()) == pytest.approx(1.0)
                    assert -1.0 <= row["margin"] <= 1.0


def test_exact_objective_is_the_same_with_and_without_gradient(tabletop_barriers) -> None:
    # Without gradient the routes' lengths come from a compiled loop; with one, from the tensor expressions
    # that autograd follows. Both must give the same evaluation (the exact EnvLegibility, a step function,
    # is values only either way).
    scene = tabletop_barriers
    obj = TaskObjective.from_scene(scene).with_draws(None)
    model = ShortestPathModel(scene.clearance)
    rng = np.random.default_rng(3)
    layouts = []
    while len(layouts) < 24:
        try:
            layouts.append(scene.with_layout(item_positions=rng.uniform([0.05, 0.1], [0.55, 0.3], (6, 2)),
                                             barrier_centers=rng.uniform([0.05, 0.05], [0.55, 0.3], (2, 2)),
                                             barrier_angles=rng.uniform(-90, 90, 2)))
        except Exception:  # an invalid draw (overlaps, unreachable goals)
            continue
    batch = stack_scenes(layouts)
    with torch.no_grad():
        fast = obj.evaluate(batch, model)
    tracked = batch.replace(items=batch.items.clone().requires_grad_(True))
    slow = obj.evaluate(tracked, model)
    assert slow.group_cost.requires_grad and not slow.objective.requires_grad
    for name in ("objective", "posterior", "legibility", "group_cost"):
        torch.testing.assert_close(getattr(fast, name), getattr(slow, name).detach(), rtol=0, atol=1e-12)
    assert torch.equal(fast.reachable, slow.reachable)


@pytest.mark.parametrize("model_name", ["shortest-path", "reaching.pt"])
def test_costs_to_go_of_chosen_pairs_and_the_objective_that_asks_only_for_them(tabletop_barriers,
                                                                               model_name: str) -> None:
    import copy

    from legibml.human import load_model

    model = load_model(model_name if model_name == "shortest-path" else ROOT / "models" / model_name, 0.02)
    batch = tabletop_barriers.to_batch()
    goals = batch.items[:, :4]
    sources = batch.items[:, 2:5] + torch.tensor([0.0, -0.08], dtype=torch.float64)
    pairs = torch.tensor([[True, False, False, True], [False, False, False, False], [False, True, True, True]])
    chosen = model.cost_to_go(batch, sources, goals, pairs=pairs)[0]
    every = model.cost_to_go(batch, sources, goals)[0]
    assert torch.equal(chosen[pairs], every[pairs]) and chosen[~pairs].isnan().all()
    objective = TaskObjective.from_scene(tabletop_barriers, beta=8.0).with_draws(None)
    everything = copy.copy(objective)
    everything._needed = torch.ones_like(objective._needed)
    assert objective._needed.sum() < objective._needed.numel()  # the precedence leaves pairs out
    with torch.no_grad():
        asked, full = objective.evaluate(batch, model), everything.evaluate(batch, model)
    assert torch.equal(asked.objective, full.objective) and torch.equal(asked.posterior, full.posterior)
