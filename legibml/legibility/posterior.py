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


@numba.njit(cache=True, parallel=True)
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
