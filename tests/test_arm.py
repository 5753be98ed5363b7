"""The human arm chain: URDF loading, forward kinematics by hand, inverse kinematics across the table."""

from __future__ import annotations

import math
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest
import pytorch_kinematics as pk
import torch

from legibml.datasets import load_kinect, shared_datasets_dir
from legibml.datasets.table_frame import to_table_frame
from legibml.human.arm import (
    DEFAULT_SHOULDER,
    FOREARM_LENGTH,
    JOINT_NAMES,
    REST_POSTURE,
    UPPER_ARM_LENGTH,
    ArmChain,
)

REAL_FILE = shared_datasets_dir() / "kinect-reaching" / "actor_a.csv"

# Documented limits (degrees): AAOS normal ranges, cross-body adduction 45°.
LIMITS_DEG = {
    "shoulder_flexion": (-60, 180),
    "shoulder_abduction": (-45, 180),
    "shoulder_rotation": (-90, 70),
    "elbow_flexion": (0, 150),
    "wrist_pronation": (-80, 80),
    "wrist_flexion": (-70, 80),
    "wrist_deviation": (-30, 20),
}


@pytest.fixture(scope="module")
def arm() -> ArmChain:
    return ArmChain()


def table_grid(arm: ArmChain) -> torch.Tensor:
    """The IK test area: a 17 x 10 x 5 grid over x = shoulder ± 0.40 m (0.8 m), y = 0.05 to 0.50 m in front of
    the shoulder (0.45 m), z = 0.02 to 0.18 m above the table, keeping points 0.20 m to 0.95 reach from the
    shoulder (nearer, the elbow would flex past 150°; farther, the arm would be straight)."""
    s = arm.shoulder
    xs = s[0] + torch.linspace(-0.40, 0.40, 17, dtype=torch.float64)
    ys = s[1] + torch.linspace(0.05, 0.50, 10, dtype=torch.float64)
    zs = torch.linspace(0.02, 0.18, 5, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(xs, ys, zs, indexing="ij"), dim=-1).reshape(-1, 3)
    distance = torch.linalg.vector_norm(grid - s, dim=-1)
    return grid[(distance >= 0.20) & (distance <= 0.95 * arm.reach)]


def within_limits(arm: ArmChain, q: torch.Tensor) -> bool:
    lower, upper = arm.joint_limits
    return bool(((q >= lower) & (q <= upper)).all())


def test_chain_loads_with_pytorch_kinematics(arm: ArmChain) -> None:
    urdf = resources.files("legibml.human").joinpath("assets/human_arm.urdf").read_text(encoding="utf-8")
    chain = pk.build_serial_chain_from_urdf(urdf, "hand")
    assert isinstance(arm.chain, pk.SerialChain)
    assert len(chain.get_joint_parameter_names()) == 7
    assert arm.chain.n_joints == 7
    assert tuple(arm.chain.get_joint_parameter_names()) == JOINT_NAMES == arm.joint_names
    assert tuple(LIMITS_DEG) == JOINT_NAMES
    lower, upper = arm.joint_limits
    expected = torch.tensor([LIMITS_DEG[name] for name in JOINT_NAMES], dtype=torch.float64).deg2rad()
    torch.testing.assert_close(lower, expected[:, 0], atol=1e-12, rtol=0)
    torch.testing.assert_close(upper, expected[:, 1], atol=1e-12, rtol=0)
    assert arm.upper_arm_length == pytest.approx(0.186 * 1.75, abs=1e-6) == UPPER_ARM_LENGTH
    assert arm.forearm_length == pytest.approx(0.146 * 1.75, abs=1e-6) == FOREARM_LENGTH
    torch.testing.assert_close(arm.shoulder, torch.tensor(DEFAULT_SHOULDER, dtype=torch.float64))
    torch.testing.assert_close(arm.rest_posture, torch.tensor(REST_POSTURE, dtype=torch.float64))
    assert within_limits(arm, arm.rest_posture)


def test_forward_kinematics_by_hand(arm: ArmChain) -> None:
    s = arm.shoulder
    a, b = UPPER_ARM_LENGTH, FOREARM_LENGTH
    half = math.pi / 2
    cases = [
        ((0, 0, 0, 0, 0, 0, 0), (0, 0, -a - b), (0, 0, -a)),  # zero posture: hanging straight down
        ((0, 0, 0, half, 0, 0, 0), (0, b, -a), (0, 0, -a)),  # elbow flexed 90°: forearm forward
        ((half, 0, 0, 0, 0, 0, 0), (0, a + b, 0), (0, a, 0)),  # shoulder flexed 90°: arm forward
        ((0, half, 0, 0, 0, 0, 0), (a + b, 0, 0), (a, 0, 0)),  # abducted 90°: arm out to the right
        ((0, 0, half, half, 0, 0, 0), (-b, 0, -a), (0, 0, -a)),  # internal rotation: forearm toward the body
        ((half, half, 0, 0, 0, 0, 0), (a + b, 0, 0), (a, 0, 0)),  # flexed 90°, then abducted 90°: swung horizontally
    ]
    for q, hand, elbow in cases:
        torch.testing.assert_close(arm.forward(q), s + torch.tensor(hand, dtype=torch.float64), atol=1e-6, rtol=0)
        torch.testing.assert_close(arm.elbow(q), s + torch.tensor(elbow, dtype=torch.float64), atol=1e-6, rtol=0)
    # The wrist joints sit at the tracked point and do not move it.
    q = torch.tensor([0.3, 0.2, 0.4, 1.2, 0.0, 0.0, 0.0], dtype=torch.float64)
    wrist = q.clone()
    wrist[4:] = torch.tensor([0.7, -0.5, 0.3])
    torch.testing.assert_close(arm.forward(wrist), arm.forward(q), atol=1e-12, rtol=0)
    # The shoulder is a constructor argument: FK translates with it.
    moved = ArmChain(shoulder=(1.0, 2.0, 3.0))
    torch.testing.assert_close(moved.forward(q) - moved.shoulder, arm.forward(q) - arm.shoulder)


def test_forward_shapes_and_gradient(arm: ArmChain) -> None:
    assert arm.forward(torch.zeros(2, 5, 7)).shape == (2, 5, 3)
    assert arm.elbow(torch.zeros(7)).shape == (3,)
    assert arm.elbow_elevation(torch.zeros(4, 7)).shape == (4,)
    assert arm.limit_margin(torch.zeros(4, 7)).shape == (4,)
    assert arm.forward(torch.zeros(0, 7)).shape == (0, 3)
    with pytest.raises(ValueError):
        arm.forward(torch.zeros(3, 6))
    with pytest.raises(ValueError):
        arm.inverse(torch.zeros(3, 2))
    q = (arm.rest_posture + 0.1 * torch.arange(7, dtype=torch.float64)).unsqueeze(0).requires_grad_()
    assert torch.autograd.gradcheck(arm.forward, (q,))
    assert torch.autograd.gradcheck(arm.elbow_elevation, (q,))


def test_inverse_reaches_the_table_within_1cm(arm: ArmChain) -> None:
    targets = table_grid(arm)
    assert len(targets) > 600
    q = arm.inverse(targets, iterations=20)
    error = torch.linalg.vector_norm(arm.forward(q) - targets, dim=-1)
    assert error.max() < 0.01
    assert error.max() < 1e-4  # in practice: analytic where the limits allow, refined where they bind
    assert within_limits(arm, q)
    assert torch.isfinite(q).all()
    # Natural posture: the elbow hangs below the shoulder and below the shoulder-hand line.
    assert (arm.elbow_elevation(q) < 0).all()
    elbow = arm.elbow(q) - arm.shoulder
    line = arm.forward(q) - arm.shoulder
    line = line / torch.linalg.vector_norm(line, dim=-1, keepdim=True)
    off_line = elbow - (elbow * line).sum(dim=-1, keepdim=True) * line
    assert (off_line[:, 2] < 0).all()


def test_inverse_refines_from_a_given_start(arm: ArmChain) -> None:
    targets = table_grid(arm)[::7]
    q0 = arm.rest_posture.clone()
    q0[4:] = torch.tensor([0.2, -0.1, 2.0])  # wrist joints: kept, clamped to their limits
    q = arm.inverse(targets, q0=q0, iterations=20)
    assert torch.linalg.vector_norm(arm.forward(q) - targets, dim=-1).max() < 0.01
    assert within_limits(arm, q)
    torch.testing.assert_close(q[:, 4:6], q0[4:6].expand(len(targets), 2))
    torch.testing.assert_close(q[:, 6], arm.joint_limits[1][6].expand(len(targets)))


def test_unreachable_targets_give_the_nearest_reachable_posture(arm: ArmChain) -> None:
    s = arm.shoulder
    directions = torch.tensor(
        [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 1.0], [1.0, 1.0, -0.3]], dtype=torch.float64
    )
    directions = directions / torch.linalg.vector_norm(directions, dim=-1, keepdim=True)
    far = s + 2.0 * directions
    q = arm.inverse(far)
    assert torch.isfinite(q).all()
    assert within_limits(arm, q)
    reached = arm.forward(q) - s
    distance = torch.linalg.vector_norm(reached, dim=-1)
    assert (distance > arm.reach - 0.005).all()  # stretched out
    assert ((reached * directions).sum(dim=-1) / distance > math.cos(math.radians(2))).all()  # toward the target
    # Beyond the joint limits (straight back, across the body) and at the shoulder itself: finite, within limits.
    odd = s + torch.tensor([[0.0, -2.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.01, 0.0]], dtype=torch.float64)
    q = arm.inverse(odd)
    assert torch.isfinite(q).all() and torch.isfinite(arm.forward(q)).all()
    assert within_limits(arm, q)


def test_batched_equals_single(arm: ArmChain) -> None:
    s = arm.shoulder
    targets = torch.cat(
        [
            table_grid(arm)[::97],
            s + torch.tensor([[0.0, 2.0, 0.0], [-0.4, 0.05, -0.05], [0.0, 0.0, -0.1]], dtype=torch.float64),
        ]
    )
    batched = arm.inverse(targets)
    single = torch.stack([arm.inverse(target) for target in targets])
    torch.testing.assert_close(batched, single, atol=1e-9, rtol=0)
    shaped = arm.inverse(targets[:6].reshape(2, 3, 3))
    assert shaped.shape == (2, 3, 7)
    torch.testing.assert_close(shaped.reshape(6, 7), batched[:6], atol=1e-9, rtol=0)
    assert arm.inverse(torch.zeros(0, 3)).shape == (0, 7)


def test_limit_margin(arm: ArmChain) -> None:
    lower, upper = arm.joint_limits
    middle = (lower + upper) / 2
    assert float(arm.limit_margin(middle)) == pytest.approx(1.0)
    assert float(arm.limit_margin(lower)) == pytest.approx(0.0)
    assert float(arm.limit_margin(upper)) == pytest.approx(0.0)
    beyond = middle.clone()
    beyond[3] = upper[3] + 0.1
    assert float(arm.limit_margin(beyond)) < 0
    assert 0 < float(arm.limit_margin(arm.rest_posture)) < 1
    torch.testing.assert_close(arm.clamp(beyond)[3], upper[3])


def test_rest_posture_puts_the_hand_at_the_table_frame_origin(arm: ArmChain) -> None:
    hand = arm.forward(arm.rest_posture)
    assert float(torch.linalg.vector_norm(hand)) < 0.01
    assert float(arm.elbow_elevation(arm.rest_posture)) < -0.3


def test_inverse_on_the_kinect_reaches() -> None:
    if not REAL_FILE.is_file():
        pytest.skip(f"{REAL_FILE} is absent (the Kinect data are not shipped)")
    dataset = to_table_frame(load_kinect(REAL_FILE))
    arm = ArmChain()
    hand = torch.from_numpy(np.concatenate([t.positions for t in dataset]))
    q = arm.inverse(hand)
    assert torch.linalg.vector_norm(arm.forward(q) - hand, dim=-1).max() < 0.01
    assert within_limits(arm, q)
    assert (arm.elbow_elevation(q) < 0).all()


def test_importing_the_human_models_leaves_pytorch_kinematics_unloaded() -> None:
    code = "import sys, legibml.human, legibml.cli; print('pytorch_kinematics' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"  # it loads with the first ArmChain, not with every command


def test_reach_shortfall_is_zero_within_reach_and_the_nearest_reachable_hand_beyond() -> None:
    """Against brute force: the least distance from a target to the hands of 200,000 random postures within the
    joint limits (a slow reference that can only overestimate the shortfall, by its sampling)."""
    from legibml.human import reach_shortfall

    arm = ArmChain()
    shoulder = torch.tensor([0.35, -0.08, 0.28], dtype=torch.float64)
    targets = torch.tensor([[0.30, 0.20, 0.0], [0.20, 0.04, 0.0], [0.0, 0.34, 0.0], [0.35, 0.8, 0.28],
                            [-0.6, 0.2, 0.28]], dtype=torch.float64)
    got = reach_shortfall(shoulder, targets)
    assert got[:2].max() < 1e-9
    assert got[3] == pytest.approx(0.88 - arm.reach, abs=1e-4)  # straight ahead: the arm stretched forward
    generator = torch.Generator().manual_seed(0)
    lower, upper = arm.joint_limits
    q = lower + (upper - lower) * torch.rand((200_000, 7), generator=generator, dtype=torch.float64)
    hands = arm.forward(q) + shoulder - arm.shoulder
    brute = torch.cdist(targets, hands).min(-1).values
    assert (got <= brute + 1e-6).all()
    assert torch.allclose(got[2:], brute[2:], atol=0.01)
    assert got.shape == (5,) and reach_shortfall(shoulder[None], targets[None]).shape == (1, 5)
