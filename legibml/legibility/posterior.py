"""Dragan's goal posterior, the prediction margin and EnvLegibility (Tung et al. 2023, Sec. 3.1).

For an observed trajectory ``ξ_{S→Q}`` and valid goals 𝒢,

    P(G | ξ_{S→Q}) ∝ exp(−β [C(ξ_{S→Q}) + C(ξ*_{Q→G}) − C(ξ*_{S→G})])

normalised over 𝒢 (uniform prior); β is the rationality, per unit of cost
(per metre for path length). The margin is the difference of the two largest
probabilities (1 for a lone valid goal), and

    EnvLegibility(G_true) = margin   if G_true is the strict argmax,
                            −c       otherwise (c = the penalty).

All functions work on the last axis (the goals) and broadcast over the rest.
"""

from __future__ import annotations

import torch
from torch import Tensor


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
