"""The expected legibility objective: EnvLegibility averaged over the human's variable trajectories.

On a model's own optimum the true goal is (nearly) always the argmax, so
the exact objective saturates once the paths to different goals part
(docs/architecture.md, idea 11). A person never moves exactly on it: the
expected objective scores, for every valid true goal of every scored state,
EnvLegibility averaged over ``K`` trajectories drawn from the model's
distribution about ``ξ*_{S→G}`` (:meth:`~legibml.human.HumanModel.draw`), as
Tung et al.'s eq. 4 in expectation. Each draw is observed at the objective's
fractions; the posterior scores its ``Q`` and heading with the model's
costs-to-go, and the prior term ``C(ξ*_{S→G})`` stays the optimum's (the
part walked, ``C(ξ_{S→Q})``, is the same for every goal and cancels).

The draws come from quasi-random normal numbers seeded once
(``draw_seed``, :func:`draw_noise`), the same for every layout: common
random numbers, so a layout's value is deterministic. Two ways to get the
costs-to-go from the drawn points:

* ``"expansion"`` (the default, what the search stores): each
  ``V(Q, h → G')`` expanded to second order about the optimum's ``Q*`` and
  heading (:meth:`~legibml.human.HumanModel.cost_to_go_expansion`), so the
  ``K`` draws cost one expansion per (state, true goal, fraction, goal);
  with a temperature, the smooth surrogate whose gradient the gradient
  emitters follow: differentiable through the optima, the reparameterised
  draws and the expansions at the optimum's points (their values and slopes
  by the envelope theorem, their curvature by the cost's third
  derivatives: :meth:`~legibml.human.LearnedModel.schur_complement`),
  smooth because no draw's trajectory is solved and no draw is pulled back
  from an obstacle (a pull-back switches in steps as the layout moves);
* ``"optimiser"``: every draw's cost-to-go solved (``K`` times the work):
  the reference the expansion is checked against (values only).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import torch
from torch import Tensor

from legibml.geometry import points_at_arc_length, tangent_at_arc_length
from legibml.human import HumanModel
from legibml.human.expansion import CostExpansion
from legibml.legibility.posterior import (
    _others_max,
    expanded_env_legibility,
    expected_env_legibility,
    goal_posterior,
    smooth_env_legibility,
)
from legibml.scene import SceneBatch

if TYPE_CHECKING:
    from legibml.legibility.objective import Evaluation, TaskObjective

#: How the expected objective gets the costs-to-go from drawn points.
Method = Literal["expansion", "optimiser"]

#: Draws whose costs-to-go the optimiser solves at once (memory).
CHUNK = 8


def draw_noise(model: HumanModel, sources: int, goals: int, dim: int, count: int, seed: int) -> Tensor:
    """``(S, G, K, M)`` the standard normal numbers of the draws: a function of the seed and the shape only.

    Randomised quasi-Monte Carlo: consecutive blocks of ``K`` points of one
    Sobol sequence in ``M`` dimensions, scrambled by ``seed`` (Owen), mapped
    through the normal quantile. Each block is as evenly spread as ``K``
    points of the sequence can be, so ``K`` draws estimate an expectation
    about as well as many times more independent ones; another seed gives
    an independent scrambling.
    """
    m = model.bend_count(dim)
    engine = torch.quasirandom.SobolEngine(m, scramble=True, seed=int(seed))
    uniform = engine.draw(sources * goals * count, dtype=torch.float64).clamp(1e-12, 1 - 1e-12)
    return torch.special.ndtri(uniform).reshape(sources, goals, count, m)


def expected_evaluation(objective: TaskObjective, batch: SceneBatch, model: HumanModel, temperature: float | None,
                        method: Method, count: int | None = None) -> Evaluation:
    """:meth:`TaskObjective.evaluate` for the expected objective (see the module docstring).

    Args:
        objective: The objective (its draws and seed).
        batch: ``B`` layouts.
        model: The human model; it must have a :attr:`~legibml.human.HumanModel.spread`.
        temperature: ``None`` for EnvLegibility itself; a positive τ for the smooth surrogate, by the
            expansions, differentiable in the layout (through the optima, the reparameterised draws and the
            expansions' values, slopes and curvature at the optimum's points).
        method: ``"expansion"`` or ``"optimiser"`` (values only).
        count: Draws to use (the first ``count`` of the objective's); ``None``: all.

    Returns:
        The evaluation: objective, posterior and EnvLegibility averaged over the draws, and the share of draws
        whose posterior's strict argmax is the true goal.
    """
    from legibml.legibility.objective import Evaluation

    if method not in ("expansion", "optimiser"):
        raise ValueError(f"method must be 'expansion' or 'optimiser', got {method!r}")
    if temperature is not None and method != "expansion":
        raise ValueError("the smooth surrogate of the expected objective is taken by the expansions")
    if objective.draws is None:
        raise ValueError("the exact objective has no draws")
    b = batch.size
    goals = batch.items[:, objective.goal_items]  # (B, m, 2)
    m = goals.shape[1]
    starts = batch.start[:, None]
    if objective.uses_previous_goal:
        starts = torch.cat([starts, goals], 1)
    s = starts.shape[1]
    fractions = torch.tensor(objective.fractions, dtype=batch.dtype)
    f = len(objective.fractions)
    grad = temperature is not None and torch.is_grad_enabled()
    with torch.set_grad_enabled(grad):
        paths = model.plan(batch, starts, goals)  # (B, S, m, L, D)
        d = paths.waypoints.shape[-1]
        k = objective.draws if count is None else min(int(count), objective.draws)
        noise = draw_noise(model, s, m, d, objective.draws, objective.draw_seed)[:, :, :k]
        observed = model.observe(batch, paths, fractions)
        if temperature is not None:  # the surrogate's draws, reparameterised, smooth: not pulled back
            drawn = model.draw(batch, paths, noise, free=False)  # (B, S, m, K, L', D)
            points, _ = points_at_arc_length(drawn, fractions)  # (B, S, m, K, F, D)
            heading = None if observed.heading is None else tangent_at_arc_length(drawn, fractions)
        else:
            points, heading = model.draw_observed(batch, paths, noise, fractions, observed.heading is not None)
    needed = objective._needed  # (S, m, m): (start, true goal, goal) pairs some state uses
    pk, pg = objective._pair_group, objective._pair_goal
    n_pairs = len(pk)
    sp = objective._start_index[pk]
    pair = sp * m + pg
    valid = objective._valid[pk]  # (P, m)
    rows = pair[:, None] * f + torch.arange(f)[None, :]  # (P, F): each pair's row at each fraction
    from_s = paths.cost.index_select(1, sp)  # (B, P, m)
    if method == "optimiser":
        from_q = _solved(batch, model, points, heading, goals, needed).reshape(b, s * m, k, f, m)
        from_q = from_q.index_select(1, pair).permute(0, 2, 1, 3, 4)  # (B, K, P, F, m)
        post, leg, correct = expected_env_legibility(from_q, from_s, valid, pg, objective.beta, objective.penalty)
    else:
        with torch.set_grad_enabled(grad):
            found, move = _expansions(batch, model, observed.points, observed.heading, points, heading, goals,
                                      needed)
        if temperature is None:
            post, leg, correct = expanded_env_legibility(found, move, rows, from_s, valid, pg, objective.beta,
                                                         objective.penalty)
        else:
            from_q = found.at(move)  # (B, S·m·F, m, K)
            from_q = from_q.index_select(1, rows.reshape(-1)).reshape(b, n_pairs, f, m, k).permute(0, 4, 1, 2, 3)
            post, leg, correct = _smooth(from_q, from_s, valid, pg, objective, temperature)
    per_group = leg.new_zeros((b, len(objective.groups))).index_add(1, pk, leg.sum(-1))
    total = (per_group * objective._weight.to(leg.dtype)).sum(-1)
    groups = len(objective.groups)
    slots = pk * m + pg
    full_post = post.new_zeros((b, groups * m, f, m)).index_copy(1, slots, post).reshape(b, groups, m, f, m)
    full_leg = leg.new_zeros((b, groups * m, f)).index_copy(1, slots, leg).reshape(b, groups, m, f)
    full_correct = correct.new_zeros((b, groups * m, f)).index_copy(1, slots, correct).reshape(b, groups, m, f)
    used = torch.zeros(s, dtype=torch.bool)
    used[objective._start_index] = True
    reachable = paths.cost[:, used].isfinite().all(-1).all(-1)
    return Evaluation(total, objective.groups, full_post, full_leg,
                      paths.cost.index_select(1, objective._start_index), reachable, full_correct)


def _smooth(from_q: Tensor, from_s: Tensor, valid: Tensor, true_goal: Tensor, objective: TaskObjective,
            temperature: float) -> tuple[Tensor, Tensor, Tensor]:
    """Mean posterior, smooth EnvLegibility and share right over the draws ``(B, K, P, F, m)``, differentiably."""
    b, k, n_pairs, f, m = from_q.shape
    prefix = torch.zeros((b, k, n_pairs, f), dtype=from_q.dtype)
    mask = valid[None, None, :, None, :].expand(b, k, n_pairs, f, m)
    post = goal_posterior(prefix, from_q, from_s[:, None, :, None, :].expand(b, k, n_pairs, f, m), mask,
                          objective.beta)
    true = true_goal.view(1, 1, n_pairs, 1).expand(b, k, n_pairs, f)
    leg = smooth_env_legibility(post, true, mask, objective.penalty, temperature)
    true_ok = from_s.gather(2, true_goal.view(1, n_pairs, 1).expand(b, n_pairs, 1)).isfinite()  # (B, P, 1)
    leg = torch.where(true_ok[:, None], leg, torch.full_like(leg, -objective.penalty))
    p_true, p_rival = _others_max(post, true, mask)
    correct = (true_ok[:, None] & (p_true > p_rival)).to(post.dtype).mean(1)  # (B, P, F)
    return post.mean(1), leg.mean(1), correct


def _expansions(batch: SceneBatch, model: HumanModel, centre: Tensor, centre_heading: Tensor | None, points: Tensor,
                heading: Tensor | None, goals: Tensor, needed: Tensor) -> tuple[CostExpansion, Tensor]:
    """The costs-to-go from the optimum's points ``(B, S·m·F, m)`` expanded, and each draw's move
    ``(B, S·m·F, K, E)`` of point (and heading) from them."""
    b, s, m, k, f, d = points.shape
    sources = centre.reshape(b, s * m * f, d)
    head = None if centre_heading is None else centre_heading.reshape(b, s * m * f, d)
    pairs = needed[:, :, None, :].expand(s, m, f, m).reshape(s * m * f, m)
    found = model.cost_to_go_expansion(batch, sources, goals, heading=head, pairs=pairs)
    move = points - centre[:, :, :, None]  # (B, S, m, K, F, D)
    if heading is not None and centre_heading is not None:
        move = torch.cat([move, heading - centre_heading[:, :, :, None]], -1)
    e = move.shape[-1]
    if found.gradient.shape[-1] != e:
        raise ValueError(f"the {model.name} model's expansion has {found.gradient.shape[-1]} variables, "
                         f"the draws move {e}")
    return found, move.permute(0, 1, 2, 4, 3, 5).reshape(b, s * m * f, k, e)


def _solved(batch: SceneBatch, model: HumanModel, points: Tensor, heading: Tensor | None, goals: Tensor,
            needed: Tensor) -> Tensor:
    """``(B, S, m, K, F, m)`` costs-to-go from the drawn points, each solved by the model."""
    b, s, m, k, f, d = points.shape
    parts = []
    for first in range(0, k, CHUNK):
        c = min(CHUNK, k - first)
        pts = points[:, :, :, first:first + c]
        sources = pts.reshape(b, s * m * c * f, d)
        head = None if heading is None else heading[:, :, :, first:first + c].reshape(b, s * m * c * f, d)
        pairs = needed[:, :, None, None, :].expand(s, m, c, f, m).reshape(s * m * c * f, m)
        parts.append(model.cost_to_go(batch, sources, goals, heading=head, pairs=pairs).reshape(b, s, m, c, f, m))
    return torch.cat(parts, 3)

