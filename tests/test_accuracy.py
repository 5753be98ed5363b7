"""Goal-prediction accuracy: equals a loop over valid orderings, a hand-made posterior; noisy observations."""

from __future__ import annotations

import math
import subprocess
import sys
from functools import cache

import numpy as np
import pytest
import torch

from legibml.datasets import Trajectory, TrajectoryDataset
from legibml.evaluation import trajectory_spread
from legibml.observation import data_scene
from legibml.geometry import resample_polyline
from legibml.human import (
    HumanModel,
    LearnedModel,
    Observation,
    PlannedTrajectories,
    ShortestPathModel,
    densify,
    leaves_free_space,
    noisy_paths,
    smooth_perturbations,
)
from legibml.human.features import FEATURES
from legibml.legibility import (
    Evaluation,
    TaskObjective,
    prediction_accuracy,
    sampled_prediction_accuracy,
    true_goal_weights,
)
from legibml.scene import Scene, SceneBatch
from legibml.task import StartMode, Task, mask_indices
from tests.scenes import random_scene
from tests.test_task import random_dag

FRACTIONS = [0.1, 0.2, 0.3]


class DriftingModel(ShortestPathModel):
    """Shortest paths observed off the path (by a fixed function of the point), so that predictions can miss."""

    def observe(self, scene: SceneBatch | None, paths: PlannedTrajectories, fractions: torch.Tensor) -> Observation:
        obs = super().observe(scene, paths, fractions)
        x, y = obs.points[..., 0], obs.points[..., 1]
        drift = 0.15 * torch.stack([torch.sin(9 * y), torch.cos(7 * x)], -1)
        return Observation(obs.points + drift, obs.cost, obs.heading)


def step_predictions(scene: Scene, model: HumanModel, start: tuple[float, float], valid: tuple[int, ...],
                     true: int) -> list[tuple[bool, float]]:
    """(true goal is the strict argmax, P(true goal)) at each fraction, for one step, in plain floats."""
    leg = scene.spec.legibility
    batch = scene.to_batch()
    goals = torch.as_tensor(scene.item_positions[[scene.goal_indices()[g] for g in valid]], dtype=torch.float64)[None]
    src = torch.as_tensor(start, dtype=torch.float64).reshape(1, 1, 2)
    t = valid.index(true)
    with torch.no_grad():
        paths = model.plan(batch, src, goals)
        obs = model.observe(batch, paths, torch.tensor(FRACTIONS, dtype=torch.float64))
        n, d = len(valid), obs.points.shape[-1]
        heading = None if obs.heading is None else obs.heading[0, 0, t].reshape(1, -1, d)
        from_q = model.cost_to_go(batch, obs.points[0, 0, t].reshape(1, -1, d), goals, heading=heading)[0]  # (F, n)
    cost_s = paths.cost[0, 0].tolist()
    out = []
    for j in range(len(FRACTIONS)):
        excess = [float(obs.cost[0, 0, t, j]) + float(from_q[j, h]) - cost_s[h] for h in range(n)]
        logits = [-leg.beta * e for e in excess if math.isfinite(e)]
        top = max(logits, default=0.0)
        z = sum(math.exp(x - top) for x in logits)
        probs = [math.exp(-leg.beta * e - top) / z if math.isfinite(e) else 0.0 for e in excess]
        out.append((probs[t] > max((probs[h] for h in range(n) if h != t), default=0.0), probs[t]))
    return out


def enumerated_accuracy(scene: Scene, model: HumanModel) -> tuple[list[float], list[float]]:
    """Accuracy and mean P(true) per fraction by looping over every step of every valid ordering."""
    task = scene.task
    previous = scene.spec.task.start_mode is StartMode.PREVIOUS_GOAL
    positions = scene.item_positions[scene.goal_indices()]
    step = cache(lambda start, valid, true: step_predictions(scene, model, start, valid, true))
    hits = [0.0] * len(FRACTIONS)
    p_true = [0.0] * len(FRACTIONS)
    steps = 0
    for ordering in task.orderings():
        done = 0
        start = tuple(float(v) for v in scene.start)
        for subtask in ordering:
            for j, (hit, p) in enumerate(step(start, tuple(mask_indices(task.valid_goals(done))), subtask)):
                hits[j] += hit
                p_true[j] += p
            steps += 1
            done |= 1 << subtask
            if previous:
                start = tuple(float(v) for v in positions[subtask])
    return [h / steps for h in hits], [p / steps for p in p_true]


def scene_objective(scene: Scene) -> TaskObjective:
    leg = scene.spec.legibility
    return TaskObjective(scene.task, scene.goal_indices(), leg.beta, leg.penalty, FRACTIONS,
                         scene.spec.task.start_mode)


@pytest.mark.parametrize("mode", ["fixed", "previous-goal"])
@pytest.mark.parametrize("m", [2, 4, 5])
def test_accuracy_equals_enumeration(mode: str, m: int) -> None:
    rng = np.random.default_rng(200 + m)
    scene = random_scene(rng, m, barriers=int(rng.integers(0, 3)), precedence=random_dag(rng, m, 0.4),
                         start_mode=mode, clearance=float(rng.uniform(0, 0.02)))
    model = DriftingModel(scene.clearance)
    with torch.no_grad():
        result = prediction_accuracy(scene_objective(scene).evaluate(scene.to_batch(), model), scene.task)
    accuracy, p_true = enumerated_accuracy(scene, model)
    torch.testing.assert_close(result.accuracy[0], torch.tensor(accuracy, dtype=torch.float64), rtol=0, atol=1e-12)
    torch.testing.assert_close(result.p_true[0], torch.tensor(p_true, dtype=torch.float64), rtol=0, atol=1e-9)


@pytest.mark.parametrize("mode", ["fixed", "previous-goal"])
def test_true_goal_weights_count_every_step_once(mode: str) -> None:
    rng = np.random.default_rng(5)
    task = Task([f"t{i}" for i in range(6)], random_dag(rng, 6, 0.3))
    groups = TaskObjective(task, list(range(6)), 1.0, 1.0, [0.5], mode).groups
    weights = true_goal_weights(task, groups)
    torch.testing.assert_close(weights.sum(1), torch.tensor([float(g.weight) for g in groups], dtype=torch.float64))
    assert float(weights.sum()) == 6 * task.count_orderings()
    for k, group in enumerate(groups):
        assert all((weights[k, g] > 0) == (g in group.valid) for g in range(6))


def test_hand_made_posterior() -> None:
    # a before c, b free: orderings abc, bac, acb (9 steps). Fixed start; the posterior is certain and
    # right except for a from the start (wrong, then tied) and c after a (right but unsure).
    task = Task(["a", "b", "c"], [["a", "c"]])
    objective = TaskObjective(task, [0, 1, 2], 1.0, 1.0, [0.5, 1.0])
    groups = objective.groups
    by_valid = {g.valid: k for k, g in enumerate(groups)}
    assert set(by_valid) == {(0, 1), (1, 2), (0,), (2,), (1,)}
    weights = true_goal_weights(task, groups)
    # From {}: a is done in abc and acb, b in bac.
    assert weights[by_valid[(0, 1)]].tolist() == [2.0, 1.0, 0.0]
    # From {a}: b in abc, c in acb.
    assert weights[by_valid[(1, 2)]].tolist() == [0.0, 1.0, 1.0]
    post = torch.zeros((1, len(groups), 3, 2, 3), dtype=torch.float64)
    for k, group in enumerate(groups):
        for g in group.valid:
            post[0, k, g, :, g] = 1.0  # right, with certainty, unless changed below
    k = by_valid[(0, 1)]
    post[0, k, 0] = torch.tensor([[0.3, 0.7, 0.0], [0.5, 0.5, 0.0]])  # a: wrong, then a tie (wrong)
    k = by_valid[(1, 2)]
    post[0, k, 2] = torch.tensor([[0.0, 0.4, 0.6], [0.0, 0.0, 1.0]])  # c: right at both fractions
    cost = torch.ones((1, 1, 3), dtype=torch.float64)
    evaluation = Evaluation(torch.zeros(1), groups, post, torch.zeros(1), cost, torch.ones(1, dtype=torch.bool))
    result = prediction_accuracy(evaluation, task)
    # 9 (ordering, step) pairs; a from {} (2 pairs) is wrong at both fractions.
    torch.testing.assert_close(result.accuracy, torch.tensor([[7 / 9, 7 / 9]], dtype=torch.float64))
    torch.testing.assert_close(result.p_true, torch.tensor([[(2 * 0.3 + 0.6 + 6) / 9, (2 * 0.5 + 1 + 6) / 9]],
                                                           dtype=torch.float64))
    # c unreachable from the start: its 3 steps (one per ordering) count as wrong with P = 0.
    unreachable = Evaluation(evaluation.objective, groups, post, evaluation.legibility,
                             cost.index_fill(2, torch.tensor([2]), math.inf), evaluation.reachable)
    result = prediction_accuracy(unreachable, task)
    torch.testing.assert_close(result.accuracy, torch.tensor([[4 / 9, 4 / 9]], dtype=torch.float64))
    torch.testing.assert_close(result.p_true, torch.tensor([[(2 * 0.3 + 4) / 9, (2 * 0.5 + 4) / 9]],
                                                           dtype=torch.float64))


# --------------------------------------------------------------- noisy observations


def noisy_scene() -> Scene:
    rng = np.random.default_rng(3)
    return random_scene(rng, 4, barriers=2)


def test_observed_hook_identity_leaves_evaluation_unchanged() -> None:
    scene = noisy_scene()
    objective, batch, model = scene_objective(scene), scene.to_batch(), ShortestPathModel(scene.clearance)
    with torch.no_grad():
        plain = objective.evaluate(batch, model)
        hooked = objective.evaluate(batch, model, observed=lambda paths: paths)
    for name in ("objective", "posterior", "legibility", "group_cost", "reachable"):
        assert torch.equal(getattr(plain, name), getattr(hooked, name))


def test_densify_keeps_the_curve() -> None:
    scene = noisy_scene()
    batch = scene.to_batch()
    paths = ShortestPathModel(scene.clearance).plan(batch, batch.start[:, None], batch.items)
    dense, tau = densify(paths.waypoints, 32)
    assert dense.shape[-2] == paths.waypoints.shape[-2] + 32
    def length(w: torch.Tensor) -> torch.Tensor:
        return (w[..., 1:, :] - w[..., :-1, :]).norm(dim=-1).sum(-1)

    torch.testing.assert_close(length(dense), length(paths.waypoints), rtol=1e-12, atol=1e-12)
    assert (tau.diff(dim=-1) >= 0).all() and torch.equal(dense[..., -1, :], paths.waypoints[..., -1, :])


def test_noisy_paths_keep_end_points_and_free_space() -> None:
    scene = noisy_scene()
    batch = scene.to_batch()
    paths = ShortestPathModel(scene.clearance).plan(batch, batch.start[:, None], batch.items)
    noisy = noisy_paths(paths, 0.2, torch.Generator().manual_seed(1), batch)
    torch.testing.assert_close(noisy.waypoints[..., 0, :], paths.waypoints[..., 0, :])
    torch.testing.assert_close(noisy.waypoints[..., -1, :], paths.waypoints[..., -1, :])
    assert not leaves_free_space(batch, noisy.waypoints).any()
    assert torch.equal(noisy.cost, paths.cost)


def test_sampled_accuracy_at_zero_amplitude_is_the_exact_one() -> None:
    scene = noisy_scene()
    objective, batch, model = scene_objective(scene), scene.to_batch(), ShortestPathModel(scene.clearance)
    with torch.no_grad():
        exact = prediction_accuracy(objective.evaluate(batch, model), scene.task)
    sampled = sampled_prediction_accuracy(objective, batch, model, 0.0, 3, torch.Generator().manual_seed(0))
    torch.testing.assert_close(sampled.accuracy, exact.accuracy, rtol=0, atol=1e-12)
    torch.testing.assert_close(sampled.p_true, exact.p_true, rtol=0, atol=1e-9)


def test_sampled_accuracy_falls_with_noise_and_is_seeded() -> None:
    scene = noisy_scene()
    objective, batch, model = scene_objective(scene), scene.to_batch(), ShortestPathModel(scene.clearance)
    means = []
    for amplitude in (0.0, 0.05, 0.4):
        result = sampled_prediction_accuracy(objective, batch, model, amplitude, 32, torch.Generator().manual_seed(0))
        assert ((result.accuracy >= 0) & (result.accuracy <= 1)).all()
        means.append(float(result.accuracy.mean()))
    assert means[0] == 1.0 and means[0] > means[1] > means[2]
    again = sampled_prediction_accuracy(objective, batch, model, 0.05, 32, torch.Generator().manual_seed(0), chunk=5)
    assert float(again.accuracy.mean()) == pytest.approx(means[1], abs=1e-12)


def tiny_reacher() -> LearnedModel:
    """A 3-D learned model whose reaches bow away from the other goals (the item feature)."""
    names = {"length": 1.0, "velocity": 0.05, "acceleration": 0.5, "item": 0.5}
    w = torch.tensor([names.get(f, 0.0) for f in FEATURES], dtype=torch.float64)
    scales = torch.tensor([0.5, 5.0, 50.0, 5000.0, 50.0, 1.0, 0.1, 0.1, 1.0, 1.0, 1.0, 1.0], dtype=torch.float64)
    return LearnedModel(w, scales, dim=3, waypoints=16, item_scale=0.08, iterations=60)


@pytest.mark.parametrize(("kind", "amplitude"), [("learned", 0.1), ("shortest-path", 0.15)])
def test_trajectory_spread_recovers_the_perturbation_amplitude(kind: str, amplitude: float) -> None:
    # Synthetic reaches: the model's optimum between each pair of end points, plus smooth
    # perturbations at a known amplitude; the spread measured on them gives the amplitude back.
    rng = np.random.default_rng(11)
    goals = {f"g{i}": np.array([*rng.uniform([-0.4, 0.3], [0.4, 0.6]), 0.0]) for i in range(4)}
    ends = [(rng.normal(0, 0.02, 3) * [1, 1, 0], g) for g in goals for _ in range(4)]
    copies = 4

    def dataset(tracks: list[np.ndarray]) -> TrajectoryDataset:
        return TrajectoryDataset("synthetic", tuple(
            Trajectory(f"t{i}", np.arange(len(p)) * 0.05, p, ends[i % len(ends)][1], "g")
            for i, p in enumerate(tracks)), goals, "table", "<synthetic>")

    model = tiny_reacher() if kind == "learned" else ShortestPathModel()
    scene = data_scene(dataset([np.stack([s, goals[g]]) for s, g in ends]))
    starts = torch.tensor(np.stack([s for s, _ in ends]))[:, None]
    targets = torch.tensor(np.stack([goals[g] for _, g in ends]))[:, None]
    with torch.no_grad():
        optimum = resample_polyline(model.plan(scene.repeat(len(ends)), starts, targets).waypoints[:, 0, 0], 17)
    exact = trajectory_spread(dataset(list(optimum.numpy())), model, scene=scene)
    assert exact.points == 17 and exact.rms < 1e-3
    noisy = smooth_perturbations(optimum, copies, (amplitude, amplitude), torch.Generator().manual_seed(2))
    tracks = [noisy[i, k].numpy() for k in range(copies) for i in range(len(ends))]
    spread = trajectory_spread(dataset(tracks), model, scene=scene)
    assert spread.amplitude == pytest.approx(amplitude, rel=0.15)
    assert spread.per_trajectory.shape == (len(tracks),)


def test_legibility_and_evaluation_do_not_load_the_training_package() -> None:
    code = "import sys, legibml.legibility, legibml.evaluation; print('legibml.training' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"  # the layers point one way: training uses them, not the reverse
