"""Reaching: the closed-form elbow of the cost features against the pytorch-kinematics arm chain; 3-D plans in scenes."""

from __future__ import annotations

import shapely
import torch

from legibml.human import FEATURES, ArmChain, LearnedModel
from legibml.human.features import TABLE_TOLERANCE, elbow_posture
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
    # Above the table (height costs here, so the hand sinks, but only into the tolerance), the ends on it,
    # and around the barriers: no segment's
    # planar projection crosses a barrier (checked with shapely).
    hand = paths.waypoints[0, 0]
    assert float(hand[..., 2].min()) > -TABLE_TOLERANCE - 1e-3
    torch.testing.assert_close(hand[:, [0, -1], 2], torch.zeros_like(hand[:, [0, -1], 2]))
    barriers = shapely.union_all(tabletop_barriers.obstacle_shapes(0.0))
    for reach in hand.numpy():
        assert not shapely.LineString(reach[:, :2]).crosses(barriers.buffer(-1e-3))


def test_reaches_stay_above_the_table_and_within_reach(tabletop_barriers) -> None:
    # A cost that rewards a low hand and a high elbow: without the table and the arm's reach as hard
    # constraints its minimum lies under the table or far out of reach, at a cost without bound below.
    w = torch.zeros(len(FEATURES), dtype=torch.float64)
    for name, value in {"height": 0.5, "elbow-height": -2.0, "arm-motion": 0.1, "acceleration": 0.01}.items():
        w[FEATURES.index(name)] = value
    model = LearnedModel(w, torch.ones(len(FEATURES), dtype=torch.float64), dim=3, waypoints=12, iterations=60)
    batch = tabletop_barriers.to_batch()
    context = model.context(batch)
    with torch.no_grad():
        paths = model.plan(batch, batch.start[:, None], batch.items)
    assert float(paths.waypoints[..., 2].min()) > -TABLE_TOLERANCE - 0.005
    reach = (paths.waypoints - context.shoulder[:, None, None, None]).norm(dim=-1)
    limit = reach[..., [0, -1]].amax(-1).clamp(min=context.upper_arm + context.forearm)  # far items: by leaning
    assert float((reach - limit[..., None]).max()) < 0.005
    assert torch.isfinite(paths.cost).all() and float(paths.cost.min()) > -10.0
