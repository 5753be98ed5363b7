"""A right human arm on pytorch-kinematics: forward and inverse kinematics in the table frame.

The arm (``assets/human_arm.urdf``) is a serial chain of seven revolute
joints from a fixed base at the shoulder (glenohumeral joint centre):

=====  ====================  ==========================================  ===================
index  joint                 positive direction                          limits (degrees)
=====  ====================  ==========================================  ===================
0      shoulder_flexion      arm forward and up (extension < 0)          -60 .. 180
1      shoulder_abduction    arm out to the right (cross-body < 0)       -45 .. 180
2      shoulder_rotation     internal rotation (external < 0)            -90 .. 70
3      elbow_flexion         flexion                                     0 .. 150
4      wrist_pronation       pronation (supination < 0)                  -80 .. 80
5      wrist_flexion         palmar flexion (extension < 0)              -70 .. 80
6      wrist_deviation       radial deviation (ulnar < 0)                -30 .. 20
=====  ====================  ==========================================  ===================

The shoulder's three angles are an Euler sequence about the base x axis,
then the (rotated) -y axis, then the upper arm's long axis; after 90° of
flexion the abduction joint swings the arm horizontally. Limits are the
normal active ranges of the American Academy of Orthopaedic Surgeons (Joint
Motion: Method of Measuring and Recording, 1965), with cross-body adduction
45°; link lengths are Winter's segment fractions of body height H
(Biomechanics and Motor Control of Human Movement, 4th ed., 2009, Fig. 4.1,
after Drillis & Contini 1966) for H = 1.75 m: upper arm 0.186 H = 0.3255 m,
forearm 0.146 H = 0.2555 m.

**Inverse kinematics** (`ArmChain.inverse`): analytic where the joint limits
allow (law of cosines, elbow at its lowest swivel), damped least squares with
limit clamping and a null-space posture preference elsewhere.

**The tracked point.** The chain's end link is the wrist joint centre, the
point a Kinect's skeleton reports as the wrist. The three wrist joints sit at
that point, so they do not move it: `forward` depends on joints 0-3 only,
and `inverse` leaves the wrist joints where ``q0`` puts them (0 by default).
They are in the chain for completeness (a hand frame's orientation).

**Frames.** All positions are in the table frame of
`legibml.datasets.table_frame` (metres): x along the table to the person's
right, y across the table away from the person, z up. The arm's base frame
has the same orientation (fixed: no trunk motion) and its origin at
``shoulder``. In the zero posture the arm hangs straight down, so the hand
is at ``shoulder - (0, 0, 0.581)``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from importlib import resources

import torch
from torch import Tensor

URDF_RESOURCE = ("legibml.human", "assets/human_arm.urdf")
"""Package and path of the arm's URDF."""

JOINT_NAMES = (
    "shoulder_flexion",
    "shoulder_abduction",
    "shoulder_rotation",
    "elbow_flexion",
    "wrist_pronation",
    "wrist_flexion",
    "wrist_deviation",
)
"""The seven joints, in the order of a posture's last axis."""

BODY_HEIGHT = 1.75
"""Body height (metres) the link lengths are scaled to."""

UPPER_ARM_LENGTH = 0.186 * BODY_HEIGHT
"""Shoulder to elbow joint centre, metres (Winter 2009: 0.186 H)."""

FOREARM_LENGTH = 0.146 * BODY_HEIGHT
"""Elbow to wrist joint centre, metres (Winter 2009: 0.146 H)."""

DEFAULT_SHOULDER = (0.15, -0.12, 0.28)
"""Right shoulder in the table frame, metres, for a seated person.

With the table frame of `legibml.datasets.table_frame` (origin at the
wrist's rest on the table): 0.28 m above the resting wrist, 0.12 m behind it
(toward the person) and 0.15 m to its right (the hand rests in front of the
trunk, medial to its shoulder). An estimate, not a measurement (the Kinect
data track the wrist only), chosen so that every sample of the Kinect
reaches is within the arm's reach and joint limits (at most 0.55 m from the
shoulder; inverse kinematics puts the hand on each within 1e-9 m).
"""

REST_POSTURE = tuple(math.radians(angle) for angle in (-10.0, 5.0, 45.0, 110.0, 0.0, 0.0, 0.0))
"""A relaxed seated posture, radians: upper arm hanging (10° extended, 5°
abducted, 45° internally rotated), elbow flexed 110° with the forearm on the
table, wrist in mid-position. With `DEFAULT_SHOULDER` the hand is then
within 5 mm of the table frame's origin (the recorded hand rest) and the
elbow 0.32 m below the shoulder."""

_ARM_JOINTS = 4
"""Joints 0-3 move the tracked point; the wrist joints do not."""

_DAMPING = 0.02
"""Levenberg-Marquardt damping of `ArmChain.inverse`, metres (per radian)."""

_MAX_TASK_STEP = 0.1
"""Largest hand displacement requested per iteration, metres."""

_MAX_JOINT_STEP = 0.5
"""Largest joint change per iteration, radians."""

_POSTURE_STEP = 0.5
"""Step size of the null-space descent on the posture objective of `ArmChain.inverse`."""

_REST_WEIGHT = 0.02
"""Weight of the squared distance to the rest posture (radians) in the posture objective, against the elbow's
height in upper-arm lengths."""

_PULLED_SHARE = 0.75
"""Share of the iterations that take the null-space (posture) step; the rest only solve for the hand position."""

_STRAIGHT = 1e-3
"""Targets within this distance (metres) of the reach sphere's limits are moved inside before the analytic start."""


def _load_urdf() -> str:
    package, path = URDF_RESOURCE
    return resources.files(package).joinpath(path).read_text(encoding="utf-8")


class ArmChain:
    """Forward and inverse kinematics of a right human arm in the table frame.

    Args:
        dtype: Floating-point type of all tensors.
        shoulder: Shoulder (base) position in the table frame, shape (3,),
            metres; see `DEFAULT_SHOULDER`.
        device: Device of all tensors.

    Attributes:
        chain: The pytorch-kinematics serial chain, from the shoulder
            (base) to the wrist centre (end link ``"hand"``).
        joint_names: `JOINT_NAMES`.
        shoulder: Shape (3,), metres, table frame.
        joint_limits: ``(lower, upper)``, each shape (7,), radians.
        rest_posture: Shape (7,), radians (`REST_POSTURE`), the posture
            `inverse` weakly draws toward.
        upper_arm_length: Metres.
        forearm_length: Metres.
    """

    def __init__(
        self,
        dtype: torch.dtype = torch.float64,
        shoulder: Sequence[float] = DEFAULT_SHOULDER,
        device: str | torch.device = "cpu",
    ) -> None:
        # Imported here: pytorch-kinematics takes about a second to import, and only the chain needs it
        # (the cost's arm features use the closed-form posture of legibml.human.features).
        import pytorch_kinematics as pk

        self.chain = pk.build_serial_chain_from_urdf(_load_urdf(), "hand").to(dtype=dtype, device=device)
        names = tuple(self.chain.get_joint_parameter_names())
        if names != JOINT_NAMES:
            raise ValueError(f"arm URDF joints {names} differ from {JOINT_NAMES}")
        self.dtype = dtype
        self.device = torch.device(device)
        self.joint_names = JOINT_NAMES
        self.shoulder = torch.as_tensor(shoulder, dtype=dtype, device=self.device).clone()
        if self.shoulder.shape != (3,):
            raise ValueError(f"shoulder must have shape (3,), got {tuple(self.shoulder.shape)}")
        lower, upper = self.chain.get_joint_limits()
        self.joint_limits = (
            torch.tensor(lower, dtype=dtype, device=self.device),
            torch.tensor(upper, dtype=dtype, device=self.device),
        )
        self.rest_posture = torch.tensor(REST_POSTURE, dtype=dtype, device=self.device)
        self._hand = self.chain.frame_to_idx["hand"]
        self._elbow = self.chain.frame_to_idx["forearm"]
        # Frames whose origins are joints 0-3 (each joint's child link).
        self._joint_frames = [
            self.chain.frame_to_idx[name] for name in ("upper_arm_flexed", "upper_arm_abducted", "upper_arm", "forearm")
        ]
        frames = self.chain.forward_kinematics_tensor(torch.zeros(1, len(JOINT_NAMES), dtype=dtype, device=device))
        self.upper_arm_length = float(-frames[self._elbow, 0, 2, 3])
        self.forearm_length = float(frames[self._elbow, 0, 2, 3] - frames[self._hand, 0, 2, 3])
        most_flexed = math.pi - float(self.joint_limits[1][3])
        length_a, length_b = self.upper_arm_length, self.forearm_length
        self._distance_range = (
            math.sqrt(length_a**2 + length_b**2 - 2 * length_a * length_b * math.cos(most_flexed)),
            length_a + length_b,
        )

    @property
    def reach(self) -> float:
        """Largest shoulder-to-wrist distance (arm straight), metres."""
        return self.upper_arm_length + self.forearm_length

    def _postures(self, q: Tensor | Sequence[float]) -> Tensor:
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device)
        if q.ndim == 0 or q.shape[-1] != len(JOINT_NAMES):
            raise ValueError(f"postures must have shape (..., {len(JOINT_NAMES)}), got {tuple(q.shape)}")
        return q

    def _frames(self, q: Tensor) -> Tensor:
        """All frames' transforms, shape (n_frames, N, 4, 4), in the base frame, for flat postures (N, 7)."""
        if q.shape[0] == 0:
            return q.new_zeros((len(self.chain.get_frame_names(exclude_fixed=False)), 0, 4, 4))
        return self.chain.forward_kinematics_tensor(q)

    def _point(self, q: Tensor | Sequence[float], frame: int) -> Tensor:
        q = self._postures(q)
        flat = q.reshape(-1, q.shape[-1])
        points = self._frames(flat)[frame, :, :3, 3] + self.shoulder
        return points.reshape(*q.shape[:-1], 3)

    def forward(self, q: Tensor | Sequence[float]) -> Tensor:
        """Hand (wrist centre) positions.

        Differentiable with respect to ``q``.

        Args:
            q: Postures, shape (..., 7), radians.

        Returns:
            Shape (..., 3), metres, table frame.
        """
        return self._point(q, self._hand)

    def elbow(self, q: Tensor | Sequence[float]) -> Tensor:
        """Elbow joint centre positions.

        Differentiable with respect to ``q``.

        Args:
            q: Postures, shape (..., 7), radians.

        Returns:
            Shape (..., 3), metres, table frame.
        """
        return self._point(q, self._elbow)

    def elbow_elevation(self, q: Tensor | Sequence[float]) -> Tensor:
        """Height of the elbow above the shoulder.

        Smooth and differentiable: ``-upper_arm_length`` with the upper arm
        hanging, 0 with it horizontal, ``+upper_arm_length`` pointing up.

        Args:
            q: Postures, shape (..., 7), radians.

        Returns:
            Shape (...,), metres.
        """
        return self.elbow(q)[..., 2] - self.shoulder[2]

    def limit_margin(self, q: Tensor | Sequence[float]) -> Tensor:
        """Normalised distance of a posture to its nearest joint limit.

        Per joint, ``min(q - lower, upper - q) / ((upper - lower) / 2)``: 1 at
        the middle of its range, 0 at a limit, negative beyond it; the result
        is the smallest over the seven joints.

        Args:
            q: Postures, shape (..., 7), radians.

        Returns:
            Shape (...,), dimensionless.
        """
        q = self._postures(q)
        lower, upper = self.joint_limits
        half_range = (upper - lower) / 2
        return (torch.minimum(q - lower, upper - q) / half_range).amin(dim=-1)

    def clamp(self, q: Tensor | Sequence[float]) -> Tensor:
        """Postures clamped to the joint limits, shape (..., 7), radians."""
        q = self._postures(q)
        lower, upper = self.joint_limits
        return torch.clamp(q, lower, upper)

    def _initial(self, target: Tensor) -> Tensor:
        """Analytic start, shape (N, 7): the exact posture (limits ignored) with the elbow as low as it goes.

        The elbow flexion follows from the target's distance (law of cosines);
        the elbow lies on a circle about the shoulder-target line, and the
        lowest point of that circle is taken; the shoulder angles follow from
        the elbow's and the target's positions. Wrist joints are 0.
        """
        length_a, length_b = self.upper_arm_length, self.forearm_length
        shortest, longest = self._distance_range
        distance = torch.linalg.vector_norm(target, dim=-1, keepdim=True)
        forward = torch.tensor([0.0, 1.0, 0.0], dtype=self.dtype, device=self.device)
        up = torch.tensor([0.0, 0.0, 1.0], dtype=self.dtype, device=self.device)
        axis = torch.where(distance > 1e-9, target / distance.clamp_min(1e-9), forward)
        distance = distance.clamp(shortest + _STRAIGHT, longest - _STRAIGHT)
        cosine = (length_a**2 + length_b**2 - distance**2) / (2 * length_a * length_b)
        elbow_flexion = math.pi - torch.acos(cosine.clamp(-1.0, 1.0))
        cos_alpha = ((length_a**2 + distance**2 - length_b**2) / (2 * length_a * distance)).clamp(-1.0, 1.0)
        down = -up + (axis @ up).unsqueeze(-1) * axis
        # Target straight above or below the shoulder: every swivel is as low; take the elbow forward
        # when reaching up, backward when reaching down (the forearm then points forward).
        reference = torch.where(axis[:, 2:] >= 0, forward, -forward)
        sideways = reference - (axis * reference).sum(dim=-1, keepdim=True) * axis
        down = torch.where(torch.linalg.vector_norm(down, dim=-1, keepdim=True) > 1e-6, down, sideways)
        down = down / torch.linalg.vector_norm(down, dim=-1, keepdim=True)
        elbow = length_a * (cos_alpha * axis + torch.sqrt(1 - cos_alpha**2) * down)
        abduction = torch.asin((elbow[:, 0] / length_a).clamp(-1.0, 1.0))
        flexion = torch.atan2(elbow[:, 1], -elbow[:, 2])
        # Forearm direction in the upper arm's frame (before its long-axis rotation):
        # R_y(-abduction)^T R_x(flexion)^T (hand - elbow) = (-sin r sin e, cos r sin e, -cos e).
        forearm = distance * axis - elbow
        cf, sf = torch.cos(flexion), torch.sin(flexion)
        ca, sa = torch.cos(abduction), torch.sin(abduction)
        x, y, z = forearm.unbind(-1)
        y, z = cf * y + sf * z, -sf * y + cf * z
        x = ca * x + sa * z
        rotation = torch.atan2(-x, y)
        zeros = torch.zeros_like(flexion)
        return torch.stack([flexion, abduction, rotation, elbow_flexion[:, 0], zeros, zeros, zeros], dim=-1)

    @torch.no_grad()
    def inverse(
        self,
        hand: Tensor | Sequence[float],
        q0: Tensor | Sequence[float] | None = None,
        iterations: int = 20,
    ) -> Tensor:
        """Postures that put the hand (wrist centre) at given positions.

        Batched damped least squares (Levenberg-Marquardt) on the hand
        position with joints 0-3, with joint-limit clamping and a posture
        preference in the null space. Each iteration::

            e  = target - forward(q), shortened to at most 0.1 m
            J  = d forward / d q[0:4], without the columns of joints at a
                 limit that the step would push further out
            J+ = J^T (J J^T + 0.02^2 I)^-1
            g  = d (elbow height / upper-arm length) / d q + 0.02 (q - rest)
            dq = J+ e - 0.5 (I - J+ J) g      (second term: first 75 % of the
                                               iterations only)
            q  = clamp(q + dq (no joint changing by more than 0.5 rad), limits)

        The second term moves the posture along the arm's self-motion (the
        elbow's swivel about the shoulder-hand line), which leaves the hand
        where it is, lowering the elbow and drawing the posture toward
        `rest_posture` (which fixes the upper arm's rotation when the arm is
        straight); the last iterations solve for the hand alone.

        Without ``q0`` the start is analytic: the exact posture with the
        elbow at the lowest point of its swivel circle (law of cosines for
        the elbow, then the shoulder angles). Where that posture is within
        the joint limits it is the answer (exact to rounding, no
        iterations); only the other targets (out of reach, too near the
        shoulder, or needing a joint past its limit) are iterated on, from
        the clamped analytic posture. With ``q0`` every target is iterated
        on from ``q0``. A target out of reach gives a reachable posture
        nearest to it within the limits (the arm stretched toward it), never
        NaN. The wrist joints stay at ``q0``'s values, clamped (0 when
        ``q0`` is None). Each target is solved independently, so a batch
        gives the same postures as one target at a time. No gradient flows:
        treat the result as a projection and differentiate `forward`.

        Args:
            hand: Target positions, shape (..., 3), metres, table frame.
            q0: Initial postures, shape (..., 7) (broadcast against
                ``hand``'s batch shape), radians; None for the analytic
                start.
            iterations: Number of iterations (0 returns the clamped start).

        Returns:
            Postures within the joint limits, shape (..., 7), radians.

        Raises:
            ValueError: Shapes are wrong or a target is not finite.
        """
        hand = torch.as_tensor(hand, dtype=self.dtype, device=self.device)
        if hand.ndim == 0 or hand.shape[-1] != 3:
            raise ValueError(f"hand positions must have shape (..., 3), got {tuple(hand.shape)}")
        if not torch.isfinite(hand).all():
            raise ValueError("hand positions must be finite")
        batch = hand.shape[:-1]
        target = (hand - self.shoulder).reshape(-1, 3)
        n = target.shape[0]
        if q0 is None:
            start = self._initial(target)
            q = self.clamp(start)
            distance = torch.linalg.vector_norm(target, dim=-1)
            shortest, longest = self._distance_range
            exact = (q == start).all(dim=-1) & (distance > shortest + _STRAIGHT) & (distance < longest - _STRAIGHT)
        else:
            q = self.clamp(self._postures(q0).expand(*batch, len(JOINT_NAMES)).reshape(n, -1))
            exact = torch.zeros(n, dtype=torch.bool, device=self.device)
        refine = torch.nonzero(~exact).squeeze(-1)
        if refine.numel() and iterations > 0:
            q[refine] = self._refine(target[refine], q[refine], iterations)
        return q.reshape(*batch, len(JOINT_NAMES))

    def _refine(self, target: Tensor, q: Tensor, iterations: int) -> Tensor:
        """The iterations of `inverse` on flat targets (N, 3) (relative to the shoulder) from postures (N, 7)."""
        q = q.clone()
        lower, upper = (limit[:_ARM_JOINTS] for limit in self.joint_limits)
        rest = self.rest_posture[:_ARM_JOINTS]
        eye3 = torch.eye(3, dtype=self.dtype, device=self.device)
        eye4 = torch.eye(_ARM_JOINTS, dtype=self.dtype, device=self.device)
        pulled = math.ceil(_PULLED_SHARE * iterations)
        for iteration in range(iterations):
            frames = self.chain.forward_kinematics_tensor(q)
            full = self.chain.jacobian_tensor(q, all_transforms=frames)
            jacobian = full[:, :3, :_ARM_JOINTS]
            error = target - frames[self._hand, :, :3, 3]
            length = torch.linalg.vector_norm(error, dim=-1, keepdim=True)
            error = error * torch.clamp(_MAX_TASK_STEP / length.clamp_min(1e-12), max=1.0)
            arm = q[:, :_ARM_JOINTS]
            push = torch.einsum("nij,ni->nj", jacobian, error)
            blocked = ((arm <= lower) & (push < 0)) | ((arm >= upper) & (push > 0))
            jacobian = jacobian * (~blocked).unsqueeze(1)
            normal = jacobian @ jacobian.transpose(1, 2) + _DAMPING**2 * eye3
            pinv = torch.linalg.solve(normal, jacobian).transpose(1, 2)  # (N, 4, 3): J^T (J J^T + d^2 I)^-1
            step = torch.einsum("nij,nj->ni", pinv, error)
            if iteration < pulled:
                # Elbow height gradient: joint i turns the elbow about axis z_i through point p_i.
                axes = full[:, 3:, :_ARM_JOINTS].transpose(1, 2)  # (N, 4, 3)
                lever = frames[self._elbow, :, None, :3, 3] - frames[self._joint_frames, :, :3, 3].transpose(0, 1)
                lowering = torch.linalg.cross(axes, lever, dim=-1)[..., 2] / self.upper_arm_length
                gradient = (lowering + _REST_WEIGHT * (arm - rest)) * (~blocked)
                null = eye4 - pinv @ jacobian
                step = step - _POSTURE_STEP * torch.einsum("nij,nj->ni", null, gradient)
            largest = step.abs().amax(dim=-1, keepdim=True)
            step = step * torch.clamp(_MAX_JOINT_STEP / largest.clamp_min(1e-12), max=1.0)
            q[:, :_ARM_JOINTS] = torch.clamp(arm + step, lower, upper)
        return q


#: Metres by which the arm may fall short of a target and still count as reaching it (:func:`reach_shortfall`).
REACH_TOLERANCE = 0.005


@functools.cache
def _chain_at_origin() -> ArmChain:
    """An arm chain with its shoulder at the origin (the chain is the same wherever the shoulder is)."""
    return ArmChain(dtype=torch.float64, shoulder=(0.0, 0.0, 0.0))


def reach_shortfall(shoulder: Tensor, targets: Tensor) -> Tensor:
    """How far a seated person's hand falls short of each target: the distance from it to the nearest hand
    position the arm reaches within its joint limits (:meth:`ArmChain.inverse`; the trunk does not move).

    Args:
        shoulder: ``(..., 3)`` the shoulder in the table frame, metres.
        targets: ``(..., N, 3)`` hand positions, metres.

    Returns:
        ``(..., N)`` metres, 0 (to rounding) where the arm reaches the target; no gradient.
    """
    chain = _chain_at_origin()
    relative = (targets.detach() - shoulder.detach()[..., None, :]).to(torch.float64)
    return torch.linalg.vector_norm(chain.forward(chain.inverse(relative)) - relative, dim=-1)

