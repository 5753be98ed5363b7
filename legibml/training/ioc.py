"""Sample-based maximum-entropy inverse optimal control (Kalakrishnan et al. 2013; Mainprice et al. 2015/16).

Each demonstration ``ξ_d`` is compared with alternatives between the same
end points: smooth perturbations of it (sums of low-frequency sine bumps that
vanish at the ends) and the current model's own optimal trajectory. Under
the maximum-entropy model ``P(ξ) ∝ exp(−C(ξ))`` with ``C = Σ_i w_i f_i / s_i``
the log-likelihood of the demonstrations against their alternatives is

    Σ_d [ −C(ξ_d) − log Σ_{ξ ∈ {ξ_d} ∪ samples(d)} exp(−C(ξ)) ],

concave in the weights, maximised here with L-BFGS and an L2 penalty.
Weights whose sign is known stay non-negative (a softplus
parameterisation).

The model's own optima, appended as alternatives after each round (``rounds
> 1``), are single points at the mode of ``exp(−C)``: no recorded, noisy
demonstration is as short or smooth as the optimum between its end points
(on the Kinect reaches none is, on length, velocity, acceleration or jerk),
so one optimum among the perturbations outweighs the demonstration by
``exp(C(ξ_d) − C(ξ*))`` and the fit can only shrink that gap by sending
those weights to zero, however the demonstrations bend. ``rounds = 1``
fits against the demonstrations' own perturbations alone (Kalakrishnan et
al.'s locally-optimal setting), which keeps them.

Features that do not vary across a demonstration's alternatives cannot be identified from the data: their weights are held at
a documented prior value (docs/architecture.md, idea 7) and reported as such.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from legibml.human.features import FEATURES, NONNEGATIVE
from legibml.human.perturbations import smooth_perturbations


@dataclass(frozen=True)
class IOCProblem:
    """Features of demonstrations and of their alternatives.

    Attributes:
        demos: ``(N, F)`` features of the demonstrations.
        samples: ``(N, K, F)`` features of ``K`` alternatives per demonstration.
    """

    demos: Tensor
    samples: Tensor

    def extended(self, more: Tensor) -> IOCProblem:
        """The problem with more alternatives ``(N, K', F)`` appended."""
        return IOCProblem(self.demos, torch.cat([self.samples, more], 1))


@dataclass
class IOCFit:
    """Result of one weight fit.

    Attributes:
        weights: ``(F,)`` fitted weights (per unit of scaled feature).
        identifiable: ``(F,)`` which features the data could identify.
        log_likelihood: Mean log-likelihood of the demonstrations.
        history: Mean log-likelihood after each outer round.
    """

    weights: Tensor
    identifiable: Tensor
    log_likelihood: float
    history: list[float] = field(default_factory=list)


def fit_weights(
    problem: IOCProblem,
    prior: Tensor,
    start: Tensor | None = None,
    l2: float = 1e-3,
    iterations: int = 200,
    tolerance: float = 1e-9,
    fixed: Tensor | None = None,
) -> IOCFit:
    """Maximise the max-ent log-likelihood of the demonstrations over the weights.

    Args:
        problem: Scaled features of demonstrations and alternatives.
        prior: ``(F,)`` weights for features the data cannot identify.
        start: ``(F,)`` starting weights of the others (default: the prior).
        l2: L2 penalty on the weights.
        iterations: L-BFGS iterations.
        tolerance: Spread below which a feature counts as unidentifiable.
        fixed: ``(F,)`` features held at the prior whatever the data (e.g.
            ones that depend on the person); reported as not identified.

    Returns:
        The fit.
    """
    demos, samples = problem.demos, problem.samples
    spread = (samples - demos[:, None]).abs().amax((0, 1))
    identifiable = spread > tolerance
    if fixed is not None:
        identifiable = identifiable & ~fixed.to(torch.bool)
    nonneg = torch.tensor([name in NONNEGATIVE for name in FEATURES])
    start = (prior if start is None else start).clone().to(demos.dtype)
    raw0 = torch.where(nonneg, torch.log(torch.expm1(start.clamp(min=1e-6))), start)
    raw = raw0.clone().requires_grad_(True)

    def weights_of(r: Tensor) -> Tensor:
        w = torch.where(nonneg, torch.nn.functional.softplus(r), r)
        return torch.where(identifiable, w, prior.to(w.dtype))

    def loss() -> Tensor:
        w = weights_of(raw)
        cost_d = demos @ w  # (N,)
        cost_all = torch.cat([cost_d[:, None], samples @ w], 1)  # (N, 1 + K)
        nll = cost_d + torch.logsumexp(-cost_all, 1)
        return nll.mean() + l2 * (w * w).sum()

    opt = torch.optim.LBFGS([raw], max_iter=iterations, tolerance_grad=1e-10, tolerance_change=1e-12,
                            line_search_fn="strong_wolfe")

    def closure() -> Tensor:
        opt.zero_grad()
        value = loss()
        value.backward()
        return value

    opt.step(closure)
    w = weights_of(raw).detach()
    cost_d = demos @ w
    ll = float((-cost_d - torch.logsumexp(-torch.cat([cost_d[:, None], samples @ w], 1), 1)).mean())
    return IOCFit(w, identifiable, ll)


def fit_ioc(
    demos: Tensor,
    featurise: Callable[[Tensor], Tensor],
    optimise: Callable[[Tensor, Tensor], Tensor],
    prior: Tensor,
    samples: int = 32,
    amplitude: tuple[float, float] = (0.01, 0.3),
    rounds: int = 3,
    l2: float = 1e-3,
    seed: int = 0,
    on_round: Callable[[int, IOCFit], None] | None = None,
    completed: list[Tensor] | None = None,
    fixed: Tensor | None = None,
    history: list[float] | None = None,
) -> IOCFit:
    """Fit weights by sample-based max-ent IOC, adding the model's optima each round.

    Args:
        demos: ``(N, L + 1, D)`` demonstrations.
        featurise: Scaled features of trajectories ``(N, K, L + 1, D) -> (N, K, F)``.
        optimise: ``(weights, demos) -> (N, L + 1, D)``: the model's optimal
            trajectories between each demonstration's end points.
        prior: ``(F,)`` prior weights (held for unidentifiable features).
        samples: Smooth perturbations per demonstration.
        amplitude: Their relative amplitude range.
        rounds: Outer rounds; each refits the weights and appends the
            current model's optima as alternatives (1: perturbations only,
            see the module's note on why optima drive weights to zero).
        l2: L2 penalty.
        seed: Seed of the perturbations.
        on_round: Called after each round with its index and fit (for
            progress and checkpoints).
        completed: Weights after each round already done (to resume); the
            rounds are replayed deterministically, not refitted.
        fixed: ``(F,)`` features held at the prior (:func:`fit_weights`).
        history: Log-likelihoods of the rounds in ``completed`` (to resume).

    Returns:
        The final fit, with the log-likelihood history.
    """
    gen = torch.Generator().manual_seed(seed)
    pert = smooth_perturbations(demos, samples, amplitude, gen)
    problem = IOCProblem(featurise(demos[:, None])[:, 0], featurise(pert))
    # A finished last round is fitted again (deterministically, to the same weights): its fit, with the
    # identifiable flags and likelihood, is the result.
    completed = list(completed or [])[: rounds - 1]
    for weights in completed:
        problem = problem.extended(featurise(optimise(weights, demos)[:, None]))
    history = list(history or [])[: len(completed)]
    fit = IOCFit(completed[-1] if completed else prior, torch.ones(len(FEATURES), dtype=torch.bool), float("nan"))
    for r in range(len(completed), rounds):
        fit = fit_weights(problem, prior, start=fit.weights, l2=l2, fixed=fixed)
        history.append(fit.log_likelihood)
        fit.history = list(history)
        if on_round is not None:
            on_round(r, fit)
        if r < rounds - 1:
            problem = problem.extended(featurise(optimise(fit.weights, demos)[:, None]))
    return fit
