"""Smooth random perturbations of trajectories: the IOC's alternatives, noisy reaches, and their spread.

:func:`smooth_perturbations` bends trajectories by a few sine modes while
keeping their ends; the IOC (:mod:`legibml.training`) compares each
demonstration with such perturbations of it. :func:`noisy_paths` applies
the same noise to a model's planned paths (densified by :func:`densify`,
redrawn where they leave free space: :func:`leaves_free_space`), for
goal-prediction accuracy on noisy reaches
(:func:`legibml.legibility.sampled_prediction_accuracy`).
:func:`perturbation_spread` and :func:`perturbation_amplitude` convert
between a perturbation's amplitude and the RMS deviation it makes, as
:func:`legibml.evaluation.trajectory_spread` measures recordings.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from legibml.geometry import (
    points_at_arc_length,
    polygon_edges,
    resample_polyline,
    safe_norm,
    segments_intersect,
)
from legibml.human.model import PlannedTrajectories
from legibml.scene import SceneBatch


def smooth_perturbations(
    demos: Tensor,
    count: int,
    amplitude: tuple[float, float],
    generator: torch.Generator,
    modes: int = 4,
    tau: Tensor | None = None,
) -> Tensor:
    """Smooth random perturbations of trajectories, keeping their end points.

    Each perturbation adds ``Σ_j a_j sin(jπτ)`` (``j = 1 … modes``, random
    vectors ``a_j ~ N(0, I/j²)``, i.e. spread decaying as ``1/j``) scaled by
    the chord length times an amplitude drawn log-uniformly from
    ``amplitude`` (exactly ``amplitude[0]`` when both ends are equal, 0
    included). The RMS deviation this makes, relative to the chord, is about
    1.16 × the amplitude in 3-D (0.82 × in 2-D) at small amplitudes once both
    paths are resampled by arc length (:func:`perturbation_spread`).

    Args:
        demos: ``(N, L + 1, D)`` trajectories.
        count: Perturbations per trajectory ``K``.
        amplitude: ``(low, high)`` relative amplitudes.
        generator: Seeded torch generator.
        modes: Number of sine modes.
        tau: Where each point lies along its trajectory, in ``[0, 1]``:
            ``(L + 1,)`` or ``(N, L + 1)`` (e.g. fractions of arc length);
            by default equally spaced.

    Returns:
        ``(N, K, L + 1, D)``.
    """
    n, points, d = demos.shape
    j = torch.arange(1, modes + 1, dtype=demos.dtype)
    if tau is None:
        tau = torch.linspace(0.0, 1.0, points, dtype=demos.dtype)
        basis = torch.sin(np.pi * j[:, None] * tau[None, :])  # (J, L + 1), shared
        pattern = "nkjd,jp->nkpd"
    else:
        tau = tau.to(demos.dtype).expand(n, points)
        basis = torch.sin(np.pi * j[None, :, None] * tau[:, None, :])  # (N, J, L + 1)
        pattern = "nkjd,njp->nkpd"
    coef = torch.randn((n, count, modes, d), generator=generator, dtype=demos.dtype) / j[:, None]
    draw = torch.rand((n, count, 1, 1), generator=generator, dtype=demos.dtype)
    if amplitude[0] == amplitude[1]:
        amp = torch.full_like(draw, float(amplitude[0]))
    else:
        lo, hi = np.log(amplitude[0]), np.log(amplitude[1])
        amp = torch.exp(lo + (hi - lo) * draw)
    chord = (demos[:, -1] - demos[:, 0]).norm(dim=-1).clamp(min=1e-3)[:, None, None, None]
    bump = torch.einsum(pattern, coef, basis)
    return demos[:, None] + amp * chord * bump


def densify(waypoints: Tensor, extra: int) -> tuple[Tensor, Tensor]:
    """Polylines with ``extra`` points added at equal arc lengths, every original vertex kept.

    The curve is unchanged (corners included), so the points of a shortest
    path's few corners become a dense polyline that a smooth bump can bend.

    Args:
        waypoints: ``(..., L, D)`` (trailing repeats allowed).
        extra: Number of points to add (``>= 2``).

    Returns:
        ``(points, tau)``: ``(..., L + extra, D)`` points in order along the
        curve and ``(..., L + extra)`` their fractions of its arc length
        (0 for a polyline of zero length).
    """
    seg = safe_norm(waypoints[..., 1:, :] - waypoints[..., :-1, :])
    cum = torch.cat([torch.zeros_like(seg[..., :1]), torch.cumsum(seg, -1)], -1)  # (..., L)
    uniform, arc = points_at_arc_length(waypoints, torch.linspace(0.0, 1.0, extra, dtype=waypoints.dtype))
    points = torch.cat([waypoints, uniform], -2)
    where = torch.cat([cum, arc], -1)
    order = torch.argsort(where, dim=-1, stable=True)
    points = torch.gather(points, -2, order[..., None].expand_as(points))
    total = cum[..., -1:]
    tau = torch.where(total > 0, torch.gather(where, -1, order) / total.clamp(min=1e-300), torch.zeros_like(where))
    return points, tau.clamp(0.0, 1.0)


def leaves_free_space(batch: SceneBatch, waypoints: Tensor) -> Tensor:
    """Whether planar trajectories cross an obstacle's edge or leave the workspace.

    Obstacles are the batch's static and (merged) barriers, not
    inflated (shrunk by 1 µm, so that paths along an edge do not count);
    only the first two coordinates count (a reach's height is ignored).

    Args:
        batch: ``B`` layouts.
        waypoints: ``(B, P, T, L, D)`` trajectories.

    Returns:
        ``(B, P, T)`` booleans.
    """
    xy = waypoints[..., :2]
    lo, hi = batch.bounds[:, 0], batch.bounds[:, 1]
    outside = ((xy < lo[:, None, None, None]) | (xy > hi[:, None, None, None])).any(-1).any(-1)
    polygons = batch.polygons().offset(-1e-6)
    if not polygons.mask.any():
        return outside
    a, b = polygon_edges(polygons.vertices, polygons.mask)  # (B, O, V, 2)
    shape = (a.shape[0], 1, 1, 1, a.shape[1] * a.shape[2], 2)
    a, b = a.reshape(shape), b.reshape(shape)
    mask = polygons.mask.reshape(shape[0], 1, 1, 1, -1)
    p, q = xy[..., :-1, None, :], xy[..., 1:, None, :]  # (B, P, T, L - 1, 1, 2)
    crosses = (segments_intersect(p, q, a, b) & mask).any(-1).any(-1)
    return outside | crosses


def noisy_paths(
    paths: PlannedTrajectories,
    amplitude: float,
    generator: torch.Generator,
    batch: SceneBatch | None = None,
    extra: int = 32,
    retries: int = 8,
) -> PlannedTrajectories:
    """Planned trajectories with smooth random noise that keeps their end points.

    Each path is densified (:func:`densify`) and bent by
    :func:`smooth_perturbations` at the fixed relative
    ``amplitude``, its bump evaluated at each point's fraction of arc length.
    With a ``batch``, a noisy path that crosses an obstacle or leaves the
    workspace (:func:`leaves_free_space`) is redrawn up to ``retries``
    times and then left as planned (the noise near barriers is thereby a
    little smaller than ``amplitude``). Unreachable paths stay as they are.

    Args:
        paths: From :meth:`HumanModel.plan`, ``(B, P, T, L, D)`` waypoints.
        amplitude: Relative amplitude (units of :func:`smooth_perturbations`).
        generator: Seeded torch generator; the draws consume it.
        batch: The layouts, for the free-space check; ``None`` skips it.
        extra: Points added to each path before bending it.
        retries: Redraws of a path that leaves free space.

    Returns:
        Trajectories with the same costs and ``(B, P, T, L + extra, D)`` waypoints.
    """
    dense, tau = densify(paths.waypoints, extra)
    shape = dense.shape
    flat, flat_tau = dense.reshape(-1, *shape[-2:]), tau.reshape(-1, shape[-2])

    def draw() -> Tensor:
        return smooth_perturbations(flat, 1, (amplitude, amplitude), generator, tau=flat_tau)[:, 0].reshape(shape)

    out = draw()
    if batch is not None and amplitude > 0:
        bad = leaves_free_space(batch, out)
        for _ in range(retries):
            if not bad.any():
                break
            out = torch.where(bad[..., None, None], draw(), out)
            bad = bad & leaves_free_space(batch, out)
        out = torch.where(bad[..., None, None], dense, out)
    out = torch.where(paths.reachable[..., None, None], out, dense)
    return PlannedTrajectories(paths.cost, out)


def _perturbation_spreads(amplitudes: np.ndarray, dim: int, points: int, modes: int, samples: int,
                          seed: int) -> np.ndarray:
    """:func:`perturbation_spread` at many amplitudes, with the same draws (one batched computation)."""
    line = torch.zeros((1, points, dim), dtype=torch.float64)
    line[0, :, 0] = torch.linspace(0.0, 1.0, points, dtype=torch.float64)
    bump = smooth_perturbations(line, samples, (1.0, 1.0), torch.Generator().manual_seed(seed), modes)[0] - line[0]
    scale = torch.as_tensor(np.asarray(amplitudes, dtype=np.float64))[:, None, None, None]
    moved = resample_polyline(line[0] + scale * bump, points) - line[0]  # (A, samples, points, D)
    return (moved * moved).sum(-1).mean((1, 2)).sqrt().numpy()


def perturbation_spread(amplitude: float, dim: int, points: int, modes: int = 4, samples: int = 2048,
                        seed: int = 0) -> float:
    """RMS relative distance that smooth perturbations of a straight line make, measured as data are.

    The line (chord 1) gets :func:`smooth_perturbations` at
    ``amplitude``; the perturbed line is resampled to ``points`` points by
    arc length and compared point by point with the line's own. Each of the
    ``D`` coordinates of the bump ``Σ_j a_j sin(jπτ)`` (``a_j ~ N(0, 1/j²)``)
    has mean square ``Σ_j (1/j²) · mean_τ sin²(jπτ) ≈ 0.67`` over 17 points,
    so the unresampled distance is ``≈ 0.82 √D`` times the amplitude; the
    arc-length resampling removes (to first order) the part along the line,
    leaving ``≈ 0.82 √(D − 1)``: 1.16 × the amplitude in 3-D and 0.82 × in
    2-D at small amplitudes (measured: 1.15 / 0.82 up to 0.05), more at
    large ones (3-D: 1.18 at 0.1, 1.26 at 0.2, 1.30 at 0.3). Monte Carlo
    with common random numbers (``seed``), so it is smooth in ``amplitude``.
    """
    return float(_perturbation_spreads(np.array([amplitude]), dim, points, modes, samples, seed)[0])


def perturbation_amplitude(rms: float, dim: int, points: int, modes: int = 4) -> float:
    """The relative amplitude whose perturbations have RMS relative distance ``rms`` (:func:`perturbation_spread`).

    Interpolates (log–log) :func:`perturbation_spread` on 97 amplitudes from
    ``1e-4`` to 3 (it grows with the amplitude); 0 for ``rms = 0``.
    """
    if rms <= 0:
        return 0.0
    grid = np.geomspace(1e-4, 3.0, 97)
    spread = _perturbation_spreads(grid, dim, points, modes, 2048, 0)
    if not (np.diff(spread) > 0).all():
        raise RuntimeError("perturbation spread is not increasing in the amplitude")
    return float(np.exp(np.interp(np.log(rms), np.log(spread), np.log(grid))))
