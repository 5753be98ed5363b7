"""Reaching: the closed-form elbow of the cost features against the pytorch-kinematics arm chain; 3-D plans in scenes."""

from __future__ import annotations

import torch

from legibml.human import FEATURES, ArmChain, LearnedModel
from legibml.human.features import elbow_posture
from legibml.legibility import TaskObjective


def test_elbow_features_match_the_kinematic_chain() -> None:
    arm = ArmChain()
    gen = torch.Generator().manual_seed(0)
    span = torch.tensor([0.5, 0.3, 0.15], dtype=torch.float64)
    hand = arm.shoulder + torch.tensor([0.0, 0.3, -0.2], dtype=torch.float64) + (
        torch.rand((300, 3), generator=gen, dtype=torch.float64) - 0.5) * span
    q = arm.inverse(hand)
    assert float((arm.forward(q) - hand).norm(dim=-1).max()) < 0.01
    elbow, flexion = elbow_posture(hand, arm.shoulder, arm.upper_arm_length, arm.forearm_length)
    close = (arm.elbow(q) - elbow).norm(dim=-1)
    assert float(close.median()) < 1e-6 and float(close.max()) < 0.005
    assert float((flexion - q[:, 3]).abs().median()) < 1e-6


def test_reaching_model_plans_above_a_planar_scene(tabletop_barriers) -> None:
    w = torch.zeros(len(FEATURES), dtype=torch.float64)
    for name, value in {"length": 1.0, "acceleration": 0.2, "arm-motion": 0.5, "height": 0.2}.items():
        w[FEATURES.index(name)] = value
    model = LearnedModel(w, torch.ones(len(FEATURES), dtype=torch.float64), dim=3, waypoints=10, clearance=0.02,
                         iterations=40)
    batch = tabletop_barriers.to_batch()
    with torch.no_grad():
        paths = model.plan(batch, batch.start[:, None], batch.items)
        value = TaskObjective.from_scene(tabletop_barriers)(batch, model)
    assert paths.waypoints.shape[-1] == 3
    torch.testing.assert_close(paths.waypoints[0, 0, :, -1, :2], batch.items[0])
    assert torch.isfinite(paths.cost).all() and torch.isfinite(value).all()
