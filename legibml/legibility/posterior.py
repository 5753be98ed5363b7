"""Dragan's goal posterior, the prediction margin and EnvLegibility (Tung et al. 2023, Sec. 3.1).

For an observed trajectory ``ξ_{S→Q}`` and valid goals 𝒢,

    P(G | ξ_{S→Q}) ∝ exp(−β [C(ξ_{S→Q}) + C(ξ*_{Q→G}) − C(ξ*_{S→G})])

normalised over 𝒢 (uniform prior); β is the rationality, per unit of cost
(per metre for path length). The margin is the difference of the two largest
probabilities (1 for a lone valid goal), and

    EnvLegibility(G_true) = margin   if G_true is the strict argmax,
                            −c       otherwise (c = the penalty).

All functions work on the last axis (the goals) and broadcast over the rest.
:func:`exact_env_legibility` computes the posterior and EnvLegibility
together in one compiled loop: the exact objective, a step function of the
layout, which needs no gradient (the surrogate gives the gradients).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch
from torch import Tensor

from legibml.compiled import njit
from legibml.human.expansion import CostExpansion
from legibml.human.visibility import use_torch_threads


def goal_log_posterior(
    prefix_cost: Tensor, cost_from_q: Tensor, cost_from_s: Tensor, valid: Tensor, beta: float
) -> Tensor:
    """Log of Dragan's posterior over the valid goals (see :func:`goal_posterior`).

    Returns:
        ``(..., G)`` log-probabilities, ``-inf`` outside 𝒢 (and everywhere
        when 𝒢 holds no reachable goal).
    """
    ok = valid & cost_from_q.isfinite() & cost_from_s.isfinite() & prefix_cost.isfinite().unsqueeze(-1)
    zero = torch.zeros_like(cost_from_q)
    excess = torch.where(ok, prefix_cost.unsqueeze(-1) + cost_from_q - cost_from_s, zero)
    logits = torch.where(ok, -beta * excess, torch.full_like(zero, float("-inf")))
    top = logits.max(-1, keepdim=True).values
    top = torch.where(top.isfinite(), top, torch.zeros_like(top))
    shifted = logits - top
    log_total = torch.log(torch.where(ok, torch.exp(shifted), zero).sum(-1, keepdim=True))
    return torch.where(ok, shifted - log_total, logits)


def goal_posterior(prefix_cost: Tensor, cost_from_q: Tensor, cost_from_s: Tensor, valid: Tensor, beta: float) -> Tensor:
    """Dragan's posterior over the valid goals.

    Args:
        prefix_cost: ``(...)`` cost ``C(ξ_{S→Q})`` of the observed part.
        cost_from_q: ``(..., G)`` optimal cost ``C(ξ*_{Q→G})`` to each goal.
        cost_from_s: ``(..., G)`` optimal cost ``C(ξ*_{S→G})`` to each goal.
        valid: ``(..., G)`` boolean: the goals in 𝒢. Goals with an infinite
            cost are treated as not in 𝒢 (probability 0).
        beta: Rationality, per unit of cost.

    Returns:
        ``(..., G)`` probabilities, zero outside 𝒢, summing to 1 wherever 𝒢
        holds a reachable goal (all zeros otherwise).
    """
    return torch.exp(goal_log_posterior(prefix_cost, cost_from_q, cost_from_s, valid, beta))


def _others_max(posterior: Tensor, true_goal: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Probability of the true goal and the largest probability among the other valid goals."""
    g = posterior.shape[-1]
    is_true = torch.nn.functional.one_hot(true_goal, g).bool()
    p_true = (posterior * is_true).sum(-1)
    others = torch.where(valid & ~is_true, posterior, torch.zeros_like(posterior))
    return p_true, others.max(-1).values


def margin(posterior: Tensor, valid: Tensor) -> Tensor:
    """Difference of the two largest probabilities among the valid goals (Tung et al.'s eq. 2).

    Args:
        posterior: ``(..., G)``.
        valid: ``(..., G)`` boolean.

    Returns:
        ``(...)``; 1 for a lone valid goal (its probability minus nothing).
    """
    masked = torch.where(valid, posterior, torch.zeros_like(posterior))
    if masked.shape[-1] == 1:
        return masked[..., 0]
    top2 = masked.topk(2, -1).values
    return top2[..., 0] - top2[..., 1]


def env_legibility(posterior: Tensor, true_goal: Tensor, valid: Tensor, penalty: float) -> Tensor:
    """EnvLegibility of the true goal (Tung et al.'s eq. 3).

    Args:
        posterior: ``(..., G)`` from :func:`goal_posterior`.
        true_goal: ``(...)`` integer index of the true goal (must be valid).
        valid: ``(..., G)`` boolean: the goals in 𝒢.
        penalty: The fixed cost ``c`` of a wrong prediction.

    Returns:
        ``(...)``: the margin when the true goal is the strict argmax over 𝒢,
        ``-penalty`` otherwise (ties count as wrong).
    """
    p_true, p_other = _others_max(posterior, true_goal, valid)
    return torch.where(p_true > p_other, p_true - p_other, torch.full_like(p_true, -penalty))


def smooth_env_legibility(
    posterior: Tensor, true_goal: Tensor, valid: Tensor, penalty: float, temperature: float = 0.02
) -> Tensor:
    """A smooth surrogate of :func:`env_legibility`, for gradients.

    With ``d = p_true − smax(p_others)``, where ``smax`` is the log-sum-exp
    maximum at temperature τ (``max ≤ smax ≤ max + τ log(|𝒢| − 1)``), the
    surrogate is ``σ(d/τ)·d + (1 − σ(d/τ))·(−c)``: a sigmoid blend between
    the margin branch and the penalty branch of EnvLegibility.

    Relation to the exact value: both lie in ``[−c, 1]``; as ``τ → 0`` the
    surrogate converges to EnvLegibility at every posterior without a tie
    between the true goal and its best rival. Where the true goal wins or
    loses by a probability gap ``δ``, the difference is at most
    ``(1 + c)·σ(−δ/τ) + τ log(|𝒢| − 1)``; near ties the surrogate is the
    continuous interpolation that the step function lacks. Its gradient is
    nonzero on both sides of the decision boundary, so an optimiser sees the
    way from a wrong prediction to a right one. For a lone valid goal it
    equals ``σ(1/τ)·1 − (1 − σ(1/τ))·c ≈ 1``.

    Args:
        posterior: ``(..., G)``.
        true_goal: ``(...)`` integer index of the true goal.
        valid: ``(..., G)`` boolean.
        penalty: The cost ``c`` of a wrong prediction.
        temperature: τ, in units of probability.

    Returns:
        ``(...)``.
    """
    g = posterior.shape[-1]
    is_true = torch.nn.functional.one_hot(true_goal, g).bool()
    p_true = (posterior * is_true).sum(-1)
    rivals = valid & ~is_true
    scaled = torch.where(rivals, posterior / temperature, torch.full_like(posterior, float("-inf")))
    has_rival = rivals.any(-1)
    lse = torch.logsumexp(torch.where(has_rival.unsqueeze(-1), scaled, torch.zeros_like(scaled)), -1)
    smax = torch.where(has_rival, temperature * lse, torch.zeros_like(p_true))
    d = p_true - smax
    s = torch.sigmoid(d / temperature)
    return s * d - (1.0 - s) * penalty


def exact_env_legibility(
    prefix_cost: Tensor, cost_from_q: Tensor, cost_from_s: Tensor, valid: Tensor, true_goal: Tensor, beta: float,
    penalty: float,
) -> tuple[Tensor, Tensor]:
    """:func:`goal_posterior` and :func:`env_legibility` in one compiled loop, without gradient.

    The same values as the two functions (to rounding), for ``P`` scored
    (state, true goal) pairs of ``B`` layouts; a true goal whose own cost
    from the start is infinite (unreachable) scores ``-penalty``.

    Args:
        prefix_cost: ``(B, P, F)`` ``C(ξ_{S→Q})`` at each fraction.
        cost_from_q: ``(B, P, F, G)`` ``C(ξ*_{Q→G})``.
        cost_from_s: ``(B, P, G)`` ``C(ξ*_{S→G})``.
        valid: ``(P, G)`` the goals in each pair's 𝒢.
        true_goal: ``(P,)`` each pair's true goal (in its 𝒢).
        beta: Rationality, per unit of cost.
        penalty: The cost ``c`` of a wrong prediction.

    Returns:
        ``(posterior (B, P, F, G), legibility (B, P, F))``, detached.
    """
    use_torch_threads()
    post, leg = _env_legibility_loop(
        np.ascontiguousarray(prefix_cost.detach().to(torch.float64).numpy()),
        np.ascontiguousarray(cost_from_q.detach().to(torch.float64).numpy()),
        np.ascontiguousarray(cost_from_s.detach().to(torch.float64).numpy()),
        np.ascontiguousarray(valid.numpy()), np.ascontiguousarray(true_goal.to(torch.int64).numpy()),
        float(beta), float(penalty))
    return torch.from_numpy(post).to(prefix_cost.dtype), torch.from_numpy(leg).to(prefix_cost.dtype)


@njit(parallel=True)
def _env_legibility_loop(prefix: np.ndarray, from_q: np.ndarray, from_s: np.ndarray, valid: np.ndarray,
                         true: np.ndarray, beta: float, penalty: float
                         ) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover (compiled)
    """The loop behind :func:`exact_env_legibility`."""
    n_b, n_p, n_f, n_g = from_q.shape
    post = np.zeros((n_b, n_p, n_f, n_g))
    leg = np.empty((n_b, n_p, n_f))
    for b in numba.prange(n_b):
        logits = np.empty(n_g)
        ok = np.empty(n_g, dtype=np.bool_)
        for p in range(n_p):
            for f in range(n_f):
                pre = prefix[b, p, f]
                top = -np.inf
                for g in range(n_g):
                    ok[g] = (valid[p, g] and math.isfinite(from_q[b, p, f, g]) and math.isfinite(from_s[b, p, g])
                             and math.isfinite(pre))
                    if ok[g]:
                        logits[g] = -beta * (pre + from_q[b, p, f, g] - from_s[b, p, g])
                        top = max(top, logits[g])
                if not math.isfinite(top):
                    top = 0.0
                total = 0.0
                for g in range(n_g):
                    if ok[g]:
                        total += math.exp(logits[g] - top)
                log_total = math.log(total) if total > 0.0 else -np.inf
                for g in range(n_g):
                    if ok[g]:
                        post[b, p, f, g] = math.exp(logits[g] - top - log_total)
                t = true[p]
                other = 0.0
                for g in range(n_g):
                    if valid[p, g] and g != t:
                        other = max(other, post[b, p, f, g])
                mine = post[b, p, f, t]
                if not math.isfinite(from_s[b, p, t]):
                    leg[b, p, f] = -penalty
                else:
                    leg[b, p, f] = mine - other if mine > other else -penalty
    return post, leg


@njit(inline="always")
def _sums(n_b, n_p, n_f, n_g):  # pragma: no cover (compiled)
    """Zeroed sums over draws: the posterior ``(B, P, F, G)``, EnvLegibility and right ``(B, P, F)``."""
    return np.zeros((n_b, n_p, n_f, n_g)), np.zeros((n_b, n_p, n_f)), np.zeros((n_b, n_p, n_f))


@njit(inline="always")
def _scratch(n_g):  # pragma: no cover (compiled)
    """A draw's logits, probabilities and usable goals, ``(G,)`` each."""
    return np.empty(n_g), np.empty(n_g), np.empty(n_g, dtype=np.bool_)


@njit(inline="always")
def _tally(logits, ok, top, prob, valid, true, true_ok, draws, penalty, post, leg, right,
           f):  # pragma: no cover (compiled)
    """Add one draw's posterior (from its ``logits`` over the goals that are ``ok``, largest ``top``) to
    ``post`` ``(G,)``, and its EnvLegibility and whether the true goal is the strict argmax to ``leg[f]``
    and ``right[f]``, each divided by the number of ``draws``."""
    n_g = logits.shape[0]
    if not math.isfinite(top):
        top = 0.0
    total = 0.0
    for g in range(n_g):
        prob[g] = math.exp(logits[g] - top) if ok[g] else 0.0
        total += prob[g]
    for g in range(n_g):
        if total > 0.0:
            prob[g] /= total
        post[g] += prob[g] / draws
    other = 0.0
    for g in range(n_g):
        if valid[g] and g != true:
            other = max(other, prob[g])
    mine = prob[true]
    if true_ok and mine > other:
        leg[f] += (mine - other) / draws
        right[f] += 1.0 / draws
    else:
        leg[f] -= penalty / draws


def expected_env_legibility(cost_from_q: Tensor, cost_from_s: Tensor, valid: Tensor, true_goal: Tensor, beta: float,
                            penalty: float) -> tuple[Tensor, Tensor, Tensor]:
    """EnvLegibility averaged over draws, in one compiled loop, without gradient.

    For every draw ``k`` of an observed point, the posterior of
    :func:`exact_env_legibility` with the part walked left out (it is the
    same for every goal and cancels).

    Args:
        cost_from_q: ``(B, K, P, F, G)`` ``C(ξ*_{Q_k→G})`` from each draw's point.
        cost_from_s: ``(B, P, G)`` ``C(ξ*_{S→G})``.
        valid: ``(P, G)`` the goals in each pair's 𝒢.
        true_goal: ``(P,)`` each pair's true goal.
        beta: Rationality, per unit of cost.
        penalty: The cost ``c`` of a wrong prediction.

    Returns:
        ``(B, P, F, G)`` the mean posterior, ``(B, P, F)`` the mean
        EnvLegibility and ``(B, P, F)`` the share of draws whose true goal is
        the posterior's strict argmax (an unreachable true goal scores
        ``-penalty`` and is never right).
    """
    use_torch_threads()
    post, leg, right = _expected_loop(
        np.ascontiguousarray(cost_from_q.detach().to(torch.float64).numpy()),
        np.ascontiguousarray(cost_from_s.detach().to(torch.float64).numpy()),
        np.ascontiguousarray(valid.numpy()), np.ascontiguousarray(true_goal.to(torch.int64).numpy()),
        float(beta), float(penalty))
    dtype = cost_from_q.dtype
    return torch.from_numpy(post).to(dtype), torch.from_numpy(leg).to(dtype), torch.from_numpy(right).to(dtype)


@njit(parallel=True)
def _expected_loop(from_q: np.ndarray, from_s: np.ndarray, valid: np.ndarray, true: np.ndarray, beta: float,
                   penalty: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover (compiled)
    """The loop behind :func:`expected_env_legibility`."""
    n_b, n_k, n_p, n_f, n_g = from_q.shape
    post, leg, right = _sums(n_b, n_p, n_f, n_g)
    for b in numba.prange(n_b):
        logits, prob, ok = _scratch(n_g)
        for p in range(n_p):
            t = true[p]
            for f in range(n_f):
                for k in range(n_k):
                    top = -np.inf
                    for g in range(n_g):
                        ok[g] = valid[p, g] and math.isfinite(from_q[b, k, p, f, g]) and math.isfinite(from_s[b, p, g])
                        if ok[g]:
                            logits[g] = -beta * (from_q[b, k, p, f, g] - from_s[b, p, g])
                            top = max(top, logits[g])
                    _tally(logits, ok, top, prob, valid[p], t, math.isfinite(from_s[b, p, t]), n_k, penalty,
                           post[b, p, f], leg[b, p], right[b, p], f)
    return post, leg, right


def expanded_env_legibility(expansion: CostExpansion, move: Tensor, rows: Tensor, cost_from_s: Tensor, valid: Tensor,
                            true_goal: Tensor, beta: float, penalty: float) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`expected_env_legibility` with each draw's costs-to-go from expansions, fused into one compiled loop.

    Args:
        expansion: ``(B, R, G)`` expansions of the costs-to-go from ``R`` observed points to every goal
            (:class:`~legibml.human.expansion.CostExpansion`, with a cone).
        move: ``(B, R, K, E)`` each draw's move of each point (and heading).
        rows: ``(P, F)`` the row of each scored pair at each fraction.
        cost_from_s, valid, true_goal, beta, penalty: As :func:`expected_env_legibility`.

    Returns:
        As :func:`expected_env_legibility`.
    """
    if expansion.offset is None or expansion.slope is None:
        raise ValueError("expanded_env_legibility takes expansions with a cone")
    use_torch_threads()
    b = move.shape[0]
    p, f = rows.shape
    e = move.shape[-1]
    gradient = expansion.gradient if expansion.quadratic else expansion.gradient.new_zeros((b, 0, 0, e))
    hessian = expansion.hessian if expansion.quadratic else expansion.hessian.new_zeros((b, 0, 0, e, e))
    post, leg, right = _expanded_loop(
        *(np.ascontiguousarray(t.detach().to(torch.float64).numpy()) for t in (
            expansion.value, gradient, hessian, expansion.offset, expansion.slope, move, cost_from_s)),
        bool(expansion.quadratic), np.ascontiguousarray(rows.to(torch.int64).numpy()),
        np.ascontiguousarray(valid.numpy()), np.ascontiguousarray(true_goal.to(torch.int64).numpy()),
        float(beta), float(penalty))
    dtype = move.dtype
    return torch.from_numpy(post).to(dtype), torch.from_numpy(leg).to(dtype), torch.from_numpy(right).to(dtype)


@njit(parallel=True)
def _expanded_loop(value, gradient, hessian, offset, slope, move, from_s, quadratic, rows, valid, true, beta,
                   penalty):  # pragma: no cover (compiled)
    """The loop behind :func:`expanded_env_legibility`."""
    n_b, n_r, n_k, n_e = move.shape
    n_p, n_f = rows.shape
    n_g = value.shape[2]
    n_d = offset.shape[3]
    post, leg, right = _sums(n_b, n_p, n_f, n_g)
    for b in numba.prange(n_b):
        logits, prob, ok = _scratch(n_g)
        for p in range(n_p):
            t = true[p]
            for f in range(n_f):
                r = rows[p, f]
                for k in range(n_k):
                    top = -np.inf
                    for g in range(n_g):
                        cost = value[b, r, g]
                        ok[g] = valid[p, g] and math.isfinite(cost) and math.isfinite(from_s[b, p, g])
                        if not ok[g]:
                            continue
                        sq = 0.0
                        for i in range(n_d):
                            sq += (offset[b, r, g, i] + move[b, r, k, i]) ** 2
                        cost += slope[b, r, g] * math.sqrt(sq)
                        if quadratic:
                            for i in range(n_e):
                                acc = 0.0
                                for j in range(n_e):
                                    acc += hessian[b, r, g, i, j] * move[b, r, k, j]
                                cost += (gradient[b, r, g, i] + 0.5 * acc) * move[b, r, k, i]
                        logits[g] = -beta * (cost - from_s[b, p, g])
                        top = max(top, logits[g])
                    _tally(logits, ok, top, prob, valid[p], t, math.isfinite(from_s[b, p, t]), n_k, penalty,
                           post[b, p, f], leg[b, p], right[b, p], f)
    return post, leg, right
