"""G_H as a distribution: the bends, the learned draws' precision, free space, and the spread calibration."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from legibml.datasets import Trajectory, TrajectoryDataset
from legibml.human import PlannedTrajectories, ShortestPathModel, load_model
from legibml.human.distribution import (
    PRECISION_FLOOR,
    Spread,
    keep_free,
    learned_precision,
    mode_basis,
    path_normals,
    precision_factor,
)
from legibml.human.perturbations import leaves_free_space
from legibml.scene import Scene
from legibml.variability import calibrate_spread, with_spread

ROOT = Path(__file__).resolve().parents[1]
REACHING = ROOT / "models" / "reaching.pt"


def _bent_line(dim: int, seed: int, rows: int = 5) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    ends = torch.rand((rows, 2, dim), generator=gen, dtype=torch.float64)
    tau = torch.linspace(0, 1, 17, dtype=torch.float64)[:, None]
    bow = 0.1 * torch.sin(math.pi * tau) * torch.randn((rows, 1, dim), generator=gen, dtype=torch.float64)
    return ends[:, :1] + tau * (ends[:, 1:] - ends[:, :1]) + bow


@pytest.mark.parametrize("dim", [2, 3])
def test_bends_are_unit_normal_sine_modes_that_keep_the_ends(dim: int) -> None:
    path = _bent_line(dim, dim)
    normals = path_normals(path)  # (R, C, L, D)
    assert normals.shape[1] == dim - 1
    tangent = torch.cat([path[:, 1:2] - path[:, :1], path[:, 2:] - path[:, :-2], path[:, -1:] - path[:, -2:-1]], 1)
    assert (normals * tangent[:, None]).sum(-1).abs().max() < 1e-9
    assert (normals.norm(dim=-1) - 1).abs().max() < 1e-12
    if dim == 3:
        assert (normals[:, 0] * normals[:, 1]).sum(-1).abs().max() < 1e-9
    basis = mode_basis(path, 3)  # (R, 3 (D - 1), L, D)
    assert basis.shape == (5, 3 * (dim - 1), 17, dim)
    assert basis[:, :, [0, -1]].abs().max() < 1e-12


def test_learned_precision_is_the_cost_hessian_along_the_bends() -> None:
    model = load_model(REACHING)
    scene = Scene.from_file(ROOT / "search" / "scenes" / "tabletop.toml").to_batch()
    goals = scene.items[:, :3]
    with torch.no_grad():
        paths = model.plan(scene, scene.start[:, None], goals).waypoints[0, 0]  # (3, L + 1, 3)
    basis = mode_basis(paths, 2)
    context = model.context(scene)
    compiled = learned_precision(paths, basis, torch.zeros(3, dtype=torch.long), context, model.coefficients)
    # Autograd's Hessian-vector products of the tensor cost, independently.
    y = paths[:, 1:-1].clone().requires_grad_(True)
    cost = model.cost(torch.cat([paths[None, :, :1], y[None], paths[None, :, -1:]], -2), context).sum()
    (grad,) = torch.autograd.grad(cost, y, create_graph=True)
    rows = []
    for m in range(basis.shape[1]):
        (hv,) = torch.autograd.grad(grad, y, grad_outputs=basis[:, m, 1:-1], retain_graph=True)
        rows.append(torch.einsum("rkd,rnkd->rn", hv, basis[:, :, 1:-1]))
    reference = torch.stack(rows, 1)
    assert torch.allclose(compiled, 0.5 * (reference + reference.transpose(1, 2)), rtol=1e-4, atol=1e-4 *
                          float(reference.abs().max()))


def test_precision_factor_inverts_the_precision_with_a_small_ridge() -> None:
    gen = torch.Generator().manual_seed(1)
    a = torch.randn((4, 3, 3), generator=gen, dtype=torch.float64)
    precision = a @ a.transpose(1, 2) + 0.5 * torch.eye(3, dtype=torch.float64)
    factor = precision_factor(precision)
    ridge = PRECISION_FLOOR * precision.diagonal(dim1=1, dim2=2).amax(-1)[:, None, None] * torch.eye(3)
    assert torch.allclose(factor @ factor.transpose(1, 2), torch.linalg.inv(precision + ridge), atol=1e-10)
    flat = torch.diag(torch.tensor([1.0, 0.0, 1e-9], dtype=torch.float64))[None]
    cov = precision_factor(flat) @ precision_factor(flat).transpose(1, 2)
    assert torch.isfinite(cov).all() and cov.diagonal(dim1=1, dim2=2).max() == pytest.approx(1 / PRECISION_FLOOR)
    broken = torch.full((1, 3, 3), float("nan"), dtype=torch.float64)
    assert torch.equal(precision_factor(broken)[0], torch.eye(3, dtype=torch.float64))


def test_shortest_path_bends_have_the_spectrum_sd_kappa_chord_over_j() -> None:
    model = ShortestPathModel(spread=0.2)
    line = torch.tensor([[0.0, 0.0], [2.0, 0.0]], dtype=torch.float64).expand(1, 1, 1, 2, 2)
    waypoints = model.draw_waypoints(PlannedTrajectories(torch.ones((1, 1, 1), dtype=torch.float64), line))
    basis = mode_basis(waypoints, model.spread.modes)
    factor = model.bend_factor(None, waypoints, basis)[0, 0, 0]
    assert torch.allclose(factor.diagonal(), 0.2 * 2.0 / torch.arange(1, 5, dtype=torch.float64))


def _barrier_scene() -> Scene:
    return Scene.from_file(ROOT / "search" / "scenes" / "tabletop-barriers.toml")


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.floats(0.05, 0.6))
def test_draws_never_cross_a_barrier_or_leave_the_table(seed: int, scale: float) -> None:
    scene = _barrier_scene()
    batch = scene.to_batch()
    model = ShortestPathModel(clearance=scene.clearance, spread=scale)
    goals = batch.items
    with torch.no_grad():
        paths = model.plan(batch, batch.start[:, None], goals)
    noise = torch.randn((1, goals.shape[1], 16, model.bend_count(2)), generator=torch.Generator().manual_seed(seed),
                        dtype=torch.float64)
    drawn = model.draw(batch, paths, noise)  # (1, 1, m, K, L', 2)
    flat = drawn.reshape(1, 1, -1, *drawn.shape[-2:])
    assert not leaves_free_space(batch, flat).any()
    assert torch.allclose(drawn[..., 0, :], paths.waypoints[:, :, :, None, 0, :].expand_as(drawn[..., 0, :]))
    assert torch.allclose(drawn[..., -1, :], goals[:, None, :, None, :].expand_as(drawn[..., -1, :]))


def test_keep_free_pulls_a_bend_back_only_as_far_as_needed() -> None:
    scene = Scene.from_dict({
        "workspace": {"bounds": [[0.0, 0.0], [1.0, 1.0]], "start": [0.1, 0.5]},
        "items": [{"id": "g", "position": [0.9, 0.5], "size": [0.04, 0.04]}],
        "obstacles": [{"polygon": [[0.4, 0.62], [0.6, 0.62], [0.6, 0.8], [0.4, 0.8]]}],
        "task": {"subtasks": ["g"]},
    })
    batch = scene.to_batch()
    line = torch.stack([torch.linspace(0.1, 0.9, 17), torch.full((17,), 0.5)], -1).to(torch.float64)[None, None]
    bump = torch.sin(math.pi * torch.linspace(0, 1, 17, dtype=torch.float64))
    bend = torch.zeros((1, 1, 3, 17, 2), dtype=torch.float64)
    bend[0, 0, 0, :, 1] = -0.3 * bump  # away from the obstacle: kept whole
    bend[0, 0, 1, :, 1] = 0.2 * bump   # into it: y 0.7 at the middle, halved to 0.6
    bend[0, 0, 2, :, 1] = 1.2 * bump   # off the table whole, through the obstacle at every smaller scale: the optimum
    out = keep_free(batch, line, bend, 0.0)
    assert out[0, 0, 0, 8, 1] == pytest.approx(0.2)
    assert out[0, 0, 1, 8, 1] == pytest.approx(0.6)
    assert torch.equal(out[0, 0, 2], line[0, 0])


def test_spread_rejects_bad_settings() -> None:
    with pytest.raises(ValueError, match="modes"):
        Spread(0, 1.0)
    with pytest.raises(ValueError, match="scale"):
        Spread(2, -1.0)
    with pytest.raises(ValueError, match="scale"):
        Spread(2, math.inf)


def test_calibration_recovers_the_scale_of_draws_taken_as_recordings() -> None:
    """Recordings drawn from the model itself at κ = 0.7 calibrate it back to 0.7 (by blocks, ratios near 1)."""
    model = with_spread(ShortestPathModel(), 0.7)
    gen = np.random.default_rng(3)
    goals = {f"g{i}": gen.uniform(-2, 2, 2) for i in range(4)}
    recorded = []
    for i in range(60):
        goal = f"g{i % 4}"
        ends = torch.tensor(np.stack([gen.uniform(-2, 2, 2), goals[goal]]), dtype=torch.float64)[None, None, None]
        noise = torch.randn((1, 1, 1, model.bend_count(2)), generator=torch.Generator().manual_seed(i),
                            dtype=torch.float64)
        walk = model.draw(None, PlannedTrajectories(torch.ones((1, 1, 1), dtype=torch.float64), ends), noise)[0, 0, 0, 0].numpy()
        recorded.append(Trajectory(f"t{i}", np.linspace(0, 1, len(walk)), walk, goal, f"group{i % 5}"))
    data = TrajectoryDataset("synthetic", tuple(recorded), goals, "test", "test")
    calibration = calibrate_spread(data, ShortestPathModel(), draws=64)
    assert calibration.scale == pytest.approx(0.7, rel=0.15)
    assert calibration.blocks == 5
    assert np.all(np.abs(calibration.ratio - 1) < 0.25)
    # Recordings on the optimum itself have no spread to calibrate to.
    straight = TrajectoryDataset("straight", tuple(
        Trajectory(t.id, np.array([0.0, 1.0]), t.positions[[0, -1]], t.goal, t.group) for t in recorded), goals,
        "test", "test")
    with pytest.raises(ValueError, match="zero"):
        calibrate_spread(straight, ShortestPathModel())


@pytest.mark.parametrize("kind", ["learned", "shortest-path"])
def test_observed_draws_are_where_the_drawn_trajectories_pass(kind: str) -> None:
    from legibml.geometry import points_at_arc_length, tangent_at_arc_length

    scene = _barrier_scene()
    batch = scene.to_batch()
    model = load_model(REACHING, clearance=scene.clearance) if kind == "learned" else \
        ShortestPathModel(clearance=scene.clearance, spread=0.3)
    if kind == "learned":
        model.spread = Spread(2, 3.0)  # wide draws, so that some are pulled back
    with torch.no_grad():
        paths = model.plan(batch, batch.start[:, None], batch.items)
        d = paths.waypoints.shape[-1]
        noise = torch.randn((1, 6, 24, model.bend_count(d)), generator=torch.Generator().manual_seed(2),
                            dtype=torch.float64)
        fractions = torch.tensor([0.05, 0.1, 0.2, 0.5, 1.0], dtype=torch.float64)
        drawn = model.draw(batch, paths, noise)
        points, tangents = model.draw_observed(batch, paths, noise, fractions, heading=True)
    assert torch.allclose(points, points_at_arc_length(drawn, fractions)[0], atol=1e-12)
    assert torch.allclose(tangents, tangent_at_arc_length(drawn, fractions), atol=1e-6)
    assert not torch.equal(drawn[..., 8, :], paths.waypoints[:, :, :, None, 8, :].expand_as(drawn[..., 8, :]))
