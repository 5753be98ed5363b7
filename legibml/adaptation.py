"""A belief over human models that adapts to the person it watches.

People differ: one model fitted once is right for some of them and wrong
for others. An :class:`AdaptivePredictor` holds one
:class:`~legibml.predictor.GoalPredictor` per human model (the learned cost
and the straight line, say), each with its own confidence-aware belief over
(goal, β), and predicts with their mixture

    P(G | ξ) = Σ_m w_m P_m(G | ξ).

**Learning from a person.** Once a reach's goal is known (:meth:`AdaptivePredictor.learn`,
which :meth:`~AdaptivePredictor.complete` calls), each model's weight is
multiplied by ``exp`` of the mean log-probability its own belief gave that
goal at :data:`~legibml.predictor.LEARN_FRACTIONS` of the reach (its
predictive likelihood: the mixture is Bayes' over the models' predictions,
whose cumulative log-loss is within ``log 1/w_m`` of the best model's), and
each model's belief over its β grid learns from the reach as
:meth:`GoalPredictor.learn <legibml.predictor.GoalPredictor.learn>` says
(β per person, after Fisac et al. 2018). :meth:`~AdaptivePredictor.new_person`
returns to the prior; :meth:`~AdaptivePredictor.reset` keeps the belief.

**The prior** over models is fitted, not set by hand: by leaving people
out on a model's training data (:func:`fit_model_prior`, which the script
``scripts/fit_predictor_prior.py`` runs), recorded with each model's β in
``models/predictor-prior.json`` (:func:`load_prior`).

:func:`adaptive_log_posteriors` is the same predictor on the costs
``legibml evaluate`` computes (:class:`~legibml.evaluation.GoalCosts`): each
group's trajectories in recorded order, each predicted with the belief from
that group's earlier trajectories only, then learned from.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from legibml.datasets import TrajectoryDataset
from legibml.errors import ConfigError
from legibml.evaluation import GoalCosts
from legibml.human import HumanModel, load_model
from legibml.predictor import (
    BETA_FACTORS,
    LEARN_FRACTIONS,
    Belief,
    GoalPredictor,
    _Observed,
    check_completion,
    commitment,
    joint_posterior,
)
from legibml.resources import shipped
from legibml.scene import Scene

#: Version of ``models/predictor-prior.json``.
PRIOR_VERSION = 1

#: The prior weights :func:`fit_model_prior` tries for each model but the last (which takes the rest).
PRIOR_WEIGHTS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99)


def model_key(name: str | Path) -> str:
    """A model's name in the prior file: a checkpoint's stem (``models/walking.pt`` → ``walking``), else the name."""
    text = str(name)
    return Path(text).stem if text.endswith(".pt") else text


@dataclass(frozen=True)
class ModelPrior:
    """A prior over a set of models, with each model's β, as ``models/predictor-prior.json`` records it.

    Attributes:
        weights: Model key (:func:`model_key`) to prior probability (they sum to 1).
        betas: Model key to the β its predictor is centred on.
        source: Where the prior came from, for reports.
        beta_priors: Model key to a new person's prior over its β grid
            (one probability per :data:`~legibml.predictor.BETA_FACTORS`);
            a model without one starts flat.
    """

    weights: dict[str, float]
    betas: dict[str, float]
    source: str
    beta_priors: dict[str, list[float]] = field(default_factory=dict)

    @classmethod
    def uniform(cls, keys: Sequence[str]) -> ModelPrior:
        """Equal weights, no β (each model's own): the prior when none is recorded for a set."""
        return cls({k: 1.0 / len(keys) for k in keys}, {}, "uniform (none recorded for this set of models)")

    def options(self, key: str, options: Mapping[str, object]) -> dict[str, object]:
        """A model's :class:`~legibml.predictor.GoalPredictor` options: ``options`` with this prior's β and β prior
        where it records them and ``options`` does not set them."""
        out = dict(options)
        if key in self.betas:
            out.setdefault("beta", self.betas[key])
        if key in self.beta_priors:
            out.setdefault("beta_prior", self.beta_priors[key])
        return out


def load_prior(keys: Sequence[str], path: Path | None = None) -> ModelPrior:
    """The recorded prior over exactly the models ``keys`` (in any order), else the uniform one.

    Args:
        keys: The models' keys (:func:`model_key`).
        path: The prior file (default the shipped ``models/predictor-prior.json``).

    Raises:
        ConfigError: The file is missing, not JSON, of another version, or
            an entry is malformed (naming the file and the field).
    """
    path = shipped("models", "predictor-prior.json") if path is None else Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read the predictor prior ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(path, "", f"not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict) or data.get("version") != PRIOR_VERSION:
        raise ConfigError(path, "version", f"expected {PRIOR_VERSION}, got {data.get('version') if isinstance(data, dict) else data!r}")
    for i, entry in enumerate(data.get("sets", [])):
        field = f"sets[{i}].models"
        models = entry.get("models") if isinstance(entry, dict) else None
        if not isinstance(models, list) or not all(isinstance(m, dict) and isinstance(m.get("model"), str) for m in models):
            raise ConfigError(path, field, 'expected a list of {"model": name, "prior": p, "beta": b}')
        if sorted(m["model"] for m in models) != sorted(keys):
            continue
        weights, betas, beta_priors = {}, {}, {}
        for j, m in enumerate(models):
            prior, beta, grid = m.get("prior"), m.get("beta"), m.get("beta_prior")
            if not isinstance(prior, (int, float)) or not 0 < prior < 1:
                raise ConfigError(path, f"{field}[{j}].prior", f"expected a probability in (0, 1), got {prior!r}")
            if not isinstance(beta, (int, float)) or not 0 < beta < math.inf:
                raise ConfigError(path, f"{field}[{j}].beta", f"expected a positive number, got {beta!r}")
            if grid is not None:
                if (not isinstance(grid, list) or len(grid) != len(BETA_FACTORS)
                        or not all(isinstance(q, (int, float)) and q > 0 for q in grid) or abs(sum(grid) - 1) > 1e-6):
                    raise ConfigError(path, f"{field}[{j}].beta_prior", f"expected {len(BETA_FACTORS)} positive "
                                      f"probabilities summing to 1 (one per beta factor {BETA_FACTORS}), got {grid!r}")
                beta_priors[m["model"]] = [float(q) for q in grid]
            weights[m["model"]], betas[m["model"]] = float(prior), float(beta)
        total = sum(weights.values())
        if abs(total - 1.0) > 1e-6:
            raise ConfigError(path, field, f"the priors must sum to 1, got {total:g}")
        return ModelPrior(weights, betas, f"{path.name}, set {i} (fitted by leaving people out)", beta_priors)
    return ModelPrior.uniform(keys)


class AdaptivePredictor:
    """Online goal prediction with a belief over human models (see the module docstring).

    Its stream methods are :class:`~legibml.predictor.GoalPredictor`'s, and
    its beliefs carry ``models``, the belief over models.

    Args:
        predictors: One predictor per model, over the same goals, task and
            thresholds (at least two).
        names: Each model's name (in beliefs and reports).
        prior: Prior probability of each model (default uniform).
    """

    def __init__(self, predictors: Sequence[GoalPredictor], names: Sequence[str],
                 prior: Sequence[float] | None = None) -> None:
        if len(predictors) < 2:
            raise ValueError(f"a belief over models needs at least two models, got {len(predictors)}")
        if len(names) != len(predictors) or len(set(names)) != len(names):
            raise ValueError(f"expected one distinct name per model, got {list(names)}")
        first = predictors[0]
        for name, p in zip(names[1:], predictors[1:]):
            if p.goal_ids != first.goal_ids or p.task is not first.task:
                raise ValueError(f"model {name!r}: its predictor has other goals or another task than {names[0]!r}'s")
            if p.dim != first.dim:
                raise ValueError(f"model {name!r} predicts {p.dim}-D positions, {names[0]!r} {first.dim}-D")
        weights = np.full(len(predictors), 1.0 / len(predictors)) if prior is None else np.asarray(prior, float)
        if weights.shape != (len(predictors),) or not (weights > 0).all() or abs(weights.sum() - 1) > 1e-6:
            raise ValueError(f"expected a prior of {len(predictors)} positive probabilities summing to 1, "
                             f"got {list(np.atleast_1d(weights))}")
        self.predictors = tuple(predictors)
        self.names = tuple(names)
        self.prior = weights / weights.sum()
        self.commit_threshold = first.commit_threshold
        self.release_threshold = first.release_threshold
        self.goal_ids = first.goal_ids
        self.new_person()

    @classmethod
    def load(cls, models: Sequence[str | Path | HumanModel], scene: str | Path | Scene, prior: ModelPrior | None = None,
             **options: object) -> AdaptivePredictor:
        """A predictor over ``models`` for a scene file (:meth:`GoalPredictor.load`), its prior recorded or given.

        Args:
            models: Trained models' paths or ``"shortest-path"`` (at least two).
            scene: The scene file (or scene).
            prior: The prior over the models and their β (default :func:`load_prior`).
            options: Further :class:`~legibml.predictor.GoalPredictor` arguments.
        """
        keys = [m.name if isinstance(m, HumanModel) else model_key(m) for m in models]
        prior = load_prior(keys) if prior is None else prior
        scene = scene if isinstance(scene, Scene) else Scene.from_file(scene)
        loaded = [m if isinstance(m, HumanModel) else load_model(m) for m in models]
        dims = {int(d) for d in (getattr(m, "dim", None) for m in loaded) if d}
        if len(dims) > 1:
            raise ValueError(f"the models predict positions of different dimensions ({sorted(dims)})")
        if dims:
            options = {"dim": dims.pop(), **options}
        predictors = [GoalPredictor.load(m, scene, **prior.options(k, options)) for m, k in zip(loaded, keys)]
        return cls(predictors, keys, [prior.weights[k] for k in keys])

    @classmethod
    def for_dataset(cls, models: Sequence[HumanModel], names: Sequence[str], dataset: TrajectoryDataset,
                    prior: ModelPrior | None = None, **options: object) -> AdaptivePredictor:
        """A predictor over a dataset's goals (:meth:`GoalPredictor.for_dataset`), the dataset in every model's frame."""
        prior = ModelPrior.uniform(list(names)) if prior is None else prior
        predictors = [GoalPredictor.for_dataset(m, dataset, **prior.options(k, options)) for m, k in zip(models, names)]
        return cls(predictors, names, [prior.weights[k] for k in names])

    # ---------------------------------------------------------------- belief
    @property
    def model_belief(self) -> dict[str, float]:
        """Model name to probability, from this person's reaches so far."""
        return dict(zip(self.names, self._weights.tolist()))

    @property
    def goals(self) -> tuple[str, ...]:
        """The goals valid now (the task's state)."""
        return self.predictors[0].goals

    def new_person(self) -> None:
        """A new person: the belief over models returns to the prior, each model's β belief to its own."""
        self._weights = self.prior.copy()
        for p in self.predictors:
            p.new_person()
        self._committed: str | None = None
        self._last: Belief | None = None  # the belief after the last used observation

    def learn(self, goal: str) -> dict[str, float] | None:
        """The current (or last ended) reach went to ``goal``: the belief over models and each β belief learn.

        Returns:
            Model name to the mean log-probability its belief gave ``goal``
            (:meth:`GoalPredictor.learn`), or ``None`` when a model had nothing
            to learn from (nothing changes then).
        """
        scores = [p.learn(goal) for p in self.predictors]
        if any(s is None for s in scores):
            return None
        log_w = np.log(self._weights) + np.asarray(scores, dtype=float)
        if np.isfinite(log_w).any():
            log_w = np.where(np.isfinite(log_w), log_w - log_w.max(), -np.inf)
            self._weights = np.exp(log_w) / np.exp(log_w).sum()
        return dict(zip(self.names, [float(s) for s in scores]))  # type: ignore[arg-type]

    # ---------------------------------------------------------------- stream
    def reset(self, start: np.ndarray | list[float] | None = None, t: float | None = None) -> None:
        """Begin a new reach in every model's predictor (:meth:`GoalPredictor.reset`); the beliefs stay."""
        for p in self.predictors:
            p.reset(start, t)
        self._committed = None
        self._last = None

    def complete(self, goal: str) -> None:
        """A subtask is done: the beliefs learn that the reach went there, then every predictor moves on.

        Raises:
            ValueError: ``goal`` is unknown or not valid now (nothing changes).
        """
        check_completion(goal, self.goal_ids, self.goals)
        self.learn(goal)
        for p in self.predictors:
            p.complete(goal)
        self._committed = None
        self._last = None

    def update(self, t: float, position: np.ndarray | list[float]) -> Belief:
        """Observe the position at time ``t``: the mixture of the models' beliefs.

        Raises:
            ValueError: As :meth:`GoalPredictor.update` (no predictor's state changes).
        """
        first = self.predictors[0]
        t = float(t)
        point = first._checked(position)
        observed = [first._advance(t, point)]  # raises before any state changes
        observed += [p._advance(t, point) for p in self.predictors[1:]]
        if observed[0] is None:  # the last belief, flagged (the first predictor ignored the observation)
            last = self._last if self._last is not None else \
                dataclasses.replace(first._last_belief(t), models=self.model_belief)
            return dataclasses.replace(last, t=t, flags=("outside the workspace",))
        # A predictor that ignored the point (outside its workspace) gives its belief at its last point.
        seen = [o if o is not None else _Observed(*p._marginal(), False) for p, o in zip(self.predictors, observed)]
        for p, o in zip(self.predictors, seen):
            if o.ended:
                p._end_reach()
        weights = self._weights.tolist()
        reaching = seen[0].reaching
        valid = first.goals
        beta = float(sum(w * o.beta for w, o in zip(weights, seen)))
        if not valid:
            self._last = Belief(t, {}, None, 0.0, None, beta, reaching, (), self.model_belief)
            return self._last
        # Every predictor lists the same valid goals in the same order (one task, one set of goals).
        mixed = sum(w * o.marginal for w, o in zip(weights, seen))
        probabilities = dict(zip(valid, mixed.tolist()))  # type: ignore[union-attr]
        best = max(probabilities, key=probabilities.__getitem__)
        committed = commitment(self._committed, probabilities, self.commit_threshold, self.release_threshold)
        self._last = Belief(t, probabilities, best, probabilities[best], committed, beta, reaching, (),
                            self.model_belief)
        self._committed = None if seen[0].ended else committed  # a reach that ended ends its commitment
        return self._last


# ------------------------------------------------------------------ offline
def excess_costs(costs: GoalCosts) -> np.ndarray:
    """``(N, F, G)`` ``e_G = C(ξ_{S→Q}) + C*(Q→G) − C*(S→G)`` of precomputed costs (``inf`` where not finite)."""
    e = (costs.prefix[..., None] + costs.from_q - costs.from_s).detach().numpy().astype(np.float64)
    return np.where(np.isfinite(e), e, np.inf)


@dataclass(frozen=True)
class AdaptiveRun:
    """The adaptive predictor on recorded trajectories (:func:`adaptive_log_posteriors`).

    Attributes:
        log_posterior: ``(N, F, G)`` log of the mixture's goal posterior at each reported fraction.
        earlier: ``(N,)`` how many earlier trajectories of its group each was predicted after.
        model_belief: Group to (model name to probability): the belief after the group's last trajectory.
        order: ``(N,)`` the trajectories' indices in the order they were predicted.
    """

    log_posterior: np.ndarray
    earlier: np.ndarray
    model_belief: dict[str, dict[str, float]]
    order: np.ndarray


def adaptive_log_posteriors(costs: Sequence[GoalCosts], betas: Sequence[float], dim: int, groups: Sequence[str],
                            names: Sequence[str], prior: Sequence[float], report: Sequence[int],
                            learn: Sequence[int], beta_priors: Sequence[Sequence[float] | None] | None = None) -> AdaptiveRun:
    """The adaptive predictor, trajectory by trajectory within each group, on ``legibml evaluate``'s costs.

    Each model's belief is the joint belief over (β, goal) of its
    :class:`~legibml.predictor.GoalPredictor` (the grid ``β × BETA_FACTORS``)
    under the group's β prior so far; the mixture weighs them by the
    group's belief over models. After each trajectory both learn from its
    goal at the ``learn`` fractions, as :meth:`AdaptivePredictor.learn` does.

    Args:
        costs: One :class:`~legibml.evaluation.GoalCosts` per model, of the
            same ``N`` trajectories (recorded order) at the same fractions.
        betas: Each model's β (the centre of its grid).
        dim: The positions' dimension.
        groups: ``(N,)`` each trajectory's group (person, session); groups
            learn independently, in order of their first trajectory.
        names: Each model's name.
        prior: Each model's prior probability.
        report: Indices of the fractions whose posteriors are returned.
        learn: Indices of the fractions the beliefs learn from
            (:data:`~legibml.predictor.LEARN_FRACTIONS`).
        beta_priors: Each model's new-person prior over its β grid (``None``: flat).
    """
    excess = [excess_costs(c) for c in costs]
    truth = costs[0].truth.numpy()
    n, g = len(truth), excess[0].shape[-1]
    grids = [float(b) * np.asarray(BETA_FACTORS) for b in betas]
    flat = np.full(len(BETA_FACTORS), 1.0 / len(BETA_FACTORS))
    starts = [np.log(np.asarray(flat if q is None else q, dtype=float)) for q in (beta_priors or [None] * len(costs))]
    logp = np.zeros((n, len(report), g))
    earlier = np.zeros(n, dtype=np.int64)
    belief: dict[str, dict[str, float]] = {}
    order = []
    for group in dict.fromkeys(groups):
        members = [i for i, name in enumerate(groups) if name == group]
        order += members
        weights = np.asarray(prior, dtype=float)
        weights = weights / weights.sum()
        log_prior = [start.copy() for start in starts]
        for count, i in enumerate(members):
            marginals = [joint_posterior(e[i], grid, dim, lp) for e, grid, lp in zip(excess, grids, log_prior)]
            mixture = np.einsum("m,mfg->fg", weights, np.stack([m[0] for m in marginals]))
            with np.errstate(divide="ignore"):
                logp[i] = np.log(mixture[list(report)])
            earlier[i] = count
            scores = []
            for m, (marginal, by_beta) in enumerate(marginals):
                with np.errstate(divide="ignore"):
                    scores.append(float(np.log(marginal[list(learn), truth[i]]).mean()))
                by = by_beta[list(learn), :, truth[i]].mean(0)
                if np.isfinite(by).any():
                    lp = log_prior[m] + by
                    log_prior[m] = lp - (lp.max() + math.log(np.exp(lp - lp.max()).sum()))
            log_w = np.log(weights) + np.asarray(scores)
            if np.isfinite(log_w).any():
                log_w = np.where(np.isfinite(log_w), log_w - log_w.max(), -np.inf)
                weights = np.exp(log_w) / np.exp(log_w).sum()
        belief[group] = dict(zip(names, weights.tolist()))
    return AdaptiveRun(logp, earlier, belief, np.asarray(order))


def fraction_indices(report: Sequence[float], learn: Sequence[float] = LEARN_FRACTIONS) -> tuple[list[float], list[int], list[int]]:
    """The fractions to compute costs at (the reported then the learning ones, each once) and both index lists."""
    every = list(dict.fromkeys([*map(float, report), *map(float, learn)]))
    return every, [every.index(float(f)) for f in report], [every.index(float(f)) for f in learn]


def shrunk_beta_prior(mass: float) -> list[float]:
    """A new person's prior over the β grid with ``mass`` on the model's own β (factor 1), the rest spread evenly."""
    others = len(BETA_FACTORS) - 1
    return [mass if f == 1.0 else (1.0 - mass) / others for f in BETA_FACTORS]


#: The new-person β priors :func:`fit_model_prior` chooses among: the mass on the model's own β (a quarter: flat).
BETA_PRIOR_MASSES = (0.25, 0.5, 0.75, 0.9, 0.97, 0.99)


def fit_model_prior(costs: Sequence[GoalCosts], betas: Sequence[float], dim: int, groups: Sequence[str],
                    names: Sequence[str], learn: Sequence[int], weights: Sequence[float] = PRIOR_WEIGHTS,
                    masses: Sequence[float] = BETA_PRIOR_MASSES) -> tuple[list[float], list[list[float]], float]:
    """The prior over models, and each model's new-person β prior, under which the adaptive predictor best
    predicts held-out people (empirical Bayes).

    Every prior whose weights, but the last model's, come from ``weights``
    (the last takes the rest, more than 0), with every choice of each model's β prior among
    :func:`shrunk_beta_prior` of ``masses``, is scored by the mean
    log-probability of the true goal at the ``learn`` fractions that
    :func:`adaptive_log_posteriors` gives, each group predicted from its own
    earlier trajectories; the costs are those of people the models were not
    trained on (leaving them out).

    Returns:
        The best prior (one weight per model), each model's β prior, and its mean log-probability.
    """
    truth = costs[0].truth.numpy()
    best: tuple[list[float], list[list[float]], float] = ([], [], -math.inf)
    for parts in itertools.product(weights, repeat=len(costs) - 1):
        if sum(parts) >= 1:
            continue
        prior = [*parts, 1.0 - sum(parts)]
        for choice in itertools.product(masses, repeat=len(costs)):
            grids = [shrunk_beta_prior(m) for m in choice]
            run = adaptive_log_posteriors(costs, betas, dim, groups, names, prior, learn, learn, grids)
            score = float(np.take_along_axis(run.log_posterior, truth[:, None, None].repeat(len(learn), 1), -1).mean())
            if score > best[2]:
                best = (prior, grids, score)
    return best



def leave_out_costs(config: Path, dataset: TrajectoryDataset, folds: Sequence[Sequence[str]],
                    fractions: Sequence[float] = LEARN_FRACTIONS) -> tuple[list[GoalCosts], list[float], list[str]]:
    """The learned model's and the straight line's costs on people neither was fitted on, fold by fold.

    For each fold the training ``config`` is trained
    (:func:`legibml.training.train`) on the trajectories of the other
    groups, and the straight line (:class:`~legibml.human.ShortestPathModel`)
    gets β fitted on the same (:func:`~legibml.evaluation.fit_beta`); both
    then cost the fold's trajectories.

    Args:
        config: A training config.
        dataset: The trajectories (a model's training split), in the frame the config trains in.
        folds: The groups held out by each fold.
        fractions: Fractions observed.

    Returns:
        Each model's costs over all folds' held-out trajectories (``[learned, straight line]``),
        the mean β of each, and each trajectory's fold label (``"fold K"``).
    """
    import tempfile

    from legibml.evaluation import fit_beta, goal_costs
    from legibml.observation import DEFAULT_FRACTIONS
    from legibml.human import ShortestPathModel
    from legibml.training import train

    learned, straight, labels, betas = [], [], [], []
    for k, held in enumerate(folds):
        fold = TrajectoryDataset(dataset.name, dataset.trajectories, dataset.goals, dataset.frame, dataset.source,
                                 frozenset(held))
        with tempfile.TemporaryDirectory() as tmp:
            model = train(config, output=tmp, dataset=fold, progress=False, log=lambda _: None).model
        baseline = ShortestPathModel()
        baseline.beta = fit_beta(goal_costs(fold.split("train"), baseline, list(DEFAULT_FRACTIONS)))
        test = fold.split("test")
        learned.append(goal_costs(test, model, fractions))
        straight.append(goal_costs(test, baseline, fractions))
        labels += [f"fold {k}"] * len(test)
        betas.append((model.beta, baseline.beta))
    return ([GoalCosts.concatenate(learned), GoalCosts.concatenate(straight)],
            [float(np.mean([b[0] for b in betas])), float(np.mean([b[1] for b in betas]))], labels)
