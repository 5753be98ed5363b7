"""The search algorithms, each one ``step()`` = one batch of evaluations.

* ``cma-mega`` / ``cma-maega``: pyribs' gradient-arborescence emitters
  (Differentiable Quality Diversity) with the smooth objective's and
  measures' Jacobians; CMA-MAEGA anneals the archive threshold
  (``learning_rate`` α) and keeps a separate result archive. With barrier
  slots, one :class:`SwitchingEmitter` runs beside them: the objective has
  no gradient in a barrier's on/off switch, and it toggles switches of
  elites. The gradient emitters' first results fill the archive before that
  emitter first asks, so the first step adds its random initial layouts to
  the archive itself.
* ``cma-me``: pyribs' CMA-ES emitters with improvement ranking.
* ``map-elites``: pyribs' Gaussian emitters (isotropic mutation of elites).
* ``random``: random layouts (:class:`RandomEmitter`).
* ``tung2023``: Algorithms 1 and 2 of Tung et al. (VAM-HRI 2023), the paper
  this project implements: random initial layouts,
  then from a random elite, greedy hill climbing over perturbations — a
  Gaussian move of each movable item, switching each barrier on
  (at a random place) or off — until no perturbation improves, and the
  result goes into the archive.

Every algorithm but ``tung2023`` is pyribs' scheduler over emitters, built
by name (:data:`SCHEDULERS`), one ask–tell a step. ``tung2023`` runs its own
loop (:meth:`Searcher.step`): its hill climbing evaluates perturbations that
it does not archive, and pyribs' scheduler adds every solution it is told.

The first CMA emitter starts at the scene's own layout, the others at
random feasible layouts; each Gaussian emitter gets its own random initial
layouts.

Every archive refuses layouts that break a constraint: they score below the
threshold (:class:`~legibml.search.problem.LayoutProblem`).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable

import numpy as np
from ribs.archives import GridArchive
from ribs.emitters import EmitterBase, EvolutionStrategyEmitter, GaussianEmitter, GradientArborescenceEmitter
from ribs.schedulers import Scheduler

from legibml.search.config import AlgorithmSpec
from legibml.search.problem import LayoutProblem

#: Spread of random layouts in the (unbounded) solution space.
RANDOM_SPREAD = 1.5


class SwitchingEmitter(GaussianEmitter):
    """A Gaussian emitter that also toggles barriers: pyribs' isotropic mutation of elites, plus switch flips.

    The continuous variables get Gaussian noise as in pyribs'
    :class:`~ribs.emitters.GaussianEmitter`; the switches get none, and
    with probability :attr:`toggle_probability` a child toggles one of them
    (shown ↔ hidden), chosen uniformly, as each of Tung et al.'s
    perturbations toggles one barrier. Switches are set to ±1. (With
    switches at ±1, noise of σ = 0.5 alone flips a switch in 2 % of
    children.)

    Args:
        archive: The archive elites are drawn from.
        switches: The solution columns of the ``K ≥ 1`` switches.
        sigma: Standard deviation of the noise on the other variables.
        x0: Mutated while the archive is empty.
        batch_size: Children per :meth:`ask`.
        seed: Random seed.
    """

    #: Share of children that toggle a barrier.
    toggle_probability = 0.5

    def __init__(self, archive: GridArchive, switches: slice, sigma: float, x0: np.ndarray, batch_size: int,
                 seed: int) -> None:
        sigmas = np.full(archive.solution_dim, float(sigma))
        sigmas[switches] = 0.0  # pyribs' diagonal noise: none on the switches, which ask() toggles
        super().__init__(archive, sigma=sigmas, x0=x0, batch_size=batch_size, seed=seed)
        self.switches = switches

    def ask(self) -> np.ndarray:
        """``(batch_size, n)`` children of random elites (of ``x0`` while the archive is empty)."""
        children = super().ask()
        shown = children[:, self.switches] > 0  # the parents' switches: no noise there
        toggle = np.zeros_like(shown)
        rows = np.flatnonzero(self._rng.uniform(size=len(shown)) < self.toggle_probability)
        toggle[rows, self._rng.integers(0, shown.shape[1], len(rows))] = True
        children[:, self.switches] = np.where(shown ^ toggle, 1.0, -1.0)
        return children


class RandomEmitter(EmitterBase):
    """Random layouts, ``batch_size`` an ask: random search as an emitter on pyribs' scheduler.

    Args:
        archive: The archive the scheduler adds the layouts to.
        sample: ``sample(n)`` gives ``(n, solution_dim)`` random solutions
            (:meth:`~legibml.search.encoding.LayoutEncoding.sample`).
        batch_size: Layouts per :meth:`ask`.
    """

    def __init__(self, archive: GridArchive, sample: Callable[[int], np.ndarray], batch_size: int) -> None:
        super().__init__(archive, solution_dim=archive.solution_dim, bounds=None, lower_bounds=None,
                         upper_bounds=None)
        self._sample = sample
        self.batch_size = int(batch_size)

    def ask(self) -> np.ndarray:
        """``(batch_size, solution_dim)`` random layouts."""
        return self._sample(self.batch_size)


class Searcher:
    """One algorithm over one archive.

    Args:
        spec: The algorithm's settings.
        problem: Objective and measures.
        archive: Where elites go (the archive reported on).
        x0: The first CMA emitter's starting solution (the scene's own layout).
        seed: Random seed.
        train_archive: CMA-MAEGA's annealed archive (``None`` otherwise).

    Raises:
        ValueError: CMA-MAEGA without a ``train_archive``.
    """

    def __init__(
        self,
        spec: AlgorithmSpec,
        problem: LayoutProblem,
        archive: GridArchive,
        x0: np.ndarray,
        seed: int,
        train_archive: GridArchive | None = None,
    ) -> None:
        self.spec = spec
        self.problem = problem
        self.archive = archive
        self.x0 = np.asarray(x0, dtype=np.float64)
        self.rng = np.random.default_rng(seed)
        self._fill: np.ndarray | None = None
        self._archives = [archive] if train_archive is None else [train_archive, archive]
        self._train_archive = train_archive
        self._gradients = spec.name in GRADIENT_ALGORITHMS  # each step asks the gradient emitters first
        seeds = self.rng.integers(0, 2**31 - 1, spec.emitters)
        build = SCHEDULERS.get(spec.name)
        self.scheduler: Scheduler | None = None if build is None else build(self, seeds)

    # ------------------------------------------------- pyribs' schedulers, by name
    def _gradient_scheduler(self, seeds: np.ndarray) -> Scheduler:
        """CMA-MEGA and CMA-MAEGA: gradient arborescence emitters (and the barrier switching emitter)."""
        spec = self.spec
        starts = self._starts(spec.emitters)
        annealed = spec.name == "cma-maega"
        if annealed and self._train_archive is None:
            raise ValueError("cma-maega needs a train_archive (its annealed archive)")
        main = self._train_archive if annealed and self._train_archive is not None else self.archive
        emitters: list[EmitterBase] = [
            GradientArborescenceEmitter(
                main, x0=x, sigma0=spec.sigma0, lr=spec.lr, grad_opt="gradient_ascent",
                ranker="imp" if annealed else "2imp", selection_rule="mu",
                restart_rule="basic" if annealed else "no_improvement",
                batch_size=spec.batch_size, seed=int(s),
            )
            for x, s in zip(starts, seeds)
        ]
        if self.problem.encoding.barriers:
            # The objective has no gradient in a barrier's on/off switch: an emitter beside the gradient
            # emitters mutates elites and toggles their barriers. The gradient emitters' first tell fills
            # the archive before it first asks, so the first step adds its random initial layouts (`_fill`).
            emitters.append(SwitchingEmitter(main, self.problem.encoding.switch_slice, spec.sigma0, self.x0,
                                             spec.batch_size, int(self.rng.integers(2**31 - 1))))
            self._fill = self._random(spec.initial)
        return Scheduler(main, emitters, result_archive=self.archive if annealed else None)

    def _cma_me_scheduler(self, seeds: np.ndarray) -> Scheduler:
        """CMA-ME: evolution strategy emitters with two-stage improvement ranking."""
        spec = self.spec
        emitters: list[EmitterBase] = [
            EvolutionStrategyEmitter(self.archive, x0=x, sigma0=spec.sigma0, ranker="2imp",
                                     batch_size=spec.batch_size, seed=int(s))
            for x, s in zip(self._starts(spec.emitters), seeds)
        ]
        return Scheduler(self.archive, emitters)

    def _map_elites_scheduler(self, seeds: np.ndarray) -> Scheduler:
        """MAP-Elites: Gaussian emitters, each from its own random initial layouts (a shared array would make
        the emitters' first batches equal)."""
        spec = self.spec
        emitters: list[EmitterBase] = [
            GaussianEmitter(self.archive, sigma=spec.sigma0, initial_solutions=self._random(spec.initial),
                            batch_size=spec.batch_size, seed=int(s))
            for s in seeds
        ]
        return Scheduler(self.archive, emitters)

    def _random_scheduler(self, seeds: np.ndarray) -> Scheduler:
        """Random search: one emitter of random layouts, ``batch_size`` per emitter of the spec an ask."""
        return Scheduler(self.archive, [RandomEmitter(self.archive, self._random,
                                                      self.spec.batch_size * self.spec.emitters)])

    def _starts(self, count: int, tries: int = 64) -> list[np.ndarray]:
        """Where ``count`` emitters start: the baseline, then random feasible layouts (the baseline if none is found).

        Random layouts are drawn in batches of ``tries`` and tested with the
        encoding's exact feasibility (no human model is run).
        """
        starts = [self.x0]
        while len(starts) < count:
            draws = self._random(tries)
            ok = draws[self.problem.encoding.feasible(draws)]
            starts.extend(ok[: count - len(starts)] if len(ok) else [self.x0] * (count - len(starts)))
        return starts

    def _random(self, count: int) -> np.ndarray:
        return self.problem.encoding.sample(count, self.rng)

    def _add(self, solutions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Evaluate solutions and add them to the archive (CMA-MAEGA: its annealed archive too)."""
        objective, measures, _ = self.problem.values(solutions)
        for archive in self._archives:
            archive.add(solutions, objective, measures)
        return objective, measures

    def step(self, deadline: float | None = None) -> None:
        """One iteration: one ask–tell of pyribs' scheduler (the gradient emitters' ask_dqd–tell_dqd first),
        or for ``tung2023`` one climb.

        Args:
            deadline: ``time.perf_counter()`` value after which tung2023's
                hill climbing stops early (the other algorithms do one batch).
        """
        if self.scheduler is None:
            self._tung2023_step(deadline)
            return
        if self._fill is not None:  # the switching emitter's random initial layouts, before the gradients
            self._add(self._fill)
            self._fill = None
        with warnings.catch_warnings():
            # pyribs warns when a tell leaves an empty archive (or result archive) empty: a batch of infeasible
            # layouts does, scoring below the threshold on purpose.
            warnings.filterwarnings("ignore", message=".* was empty before adding solutions", category=UserWarning)
            if self._gradients:
                sols = self.scheduler.ask_dqd()
                obj, meas, jac, _ = self.problem.values_and_jacobians(sols)
                self.scheduler.tell_dqd(obj, meas, jac)
            sols = self.scheduler.ask()
            obj, meas, _ = self.problem.values(sols)
            self.scheduler.tell(obj, meas)

    # --------------------------------------------------- Tung et al.'s algorithm
    def _tung2023_step(self, deadline: float | None) -> None:
        """Algorithm 1: fill with random layouts, then hill-climb from random elites (Algorithm 2)."""
        if self.archive.empty or self.problem.evaluations < self.spec.initial:
            self._add(self._random(self.spec.batch_size))
            return
        start = self.archive.sample_elites(1)
        current = np.asarray(start["solution"][0], dtype=np.float64)
        best = float(start["objective"][0])
        while deadline is None or time.perf_counter() < deadline:
            candidates = self._perturbations(current)
            objective, _, _ = self.problem.values(candidates)
            k = int(np.argmax(objective))
            if objective[k] <= best:
                break
            current, best = candidates[k], float(objective[k])
        self._add(current[None])

    def _perturbations(self, solution: np.ndarray) -> np.ndarray:
        """Tung et al.'s perturbations of one layout: move each item, toggle each barrier."""
        enc = self.problem.encoding
        out = []
        extent = float(np.max(enc.scene.bounds[1] - enc.scene.bounds[0]))
        # A Gaussian move of `move_sigma` metres at the workspace's centre, in sigmoid coordinates.
        sigma_u = self.spec.move_sigma / (0.25 * extent)
        items = enc.item_slice
        for i in range(items.start, items.stop, 2):  # each moved item's (x, y)
            trial = solution.copy()
            trial[i : i + 2] += self.rng.normal(0.0, sigma_u, 2)
            out.append(trial)
        places, switches = enc.barrier_slice, enc.switch_slice
        for k in range(enc.barriers):
            switch = switches.start + k
            trial = solution.copy()
            trial[switch] = -solution[switch] if solution[switch] != 0 else 1.0
            if trial[switch] > 0:  # switched on: a random place and angle (sigmoid(N(0, 1.5)): anywhere)
                place = slice(places.start + 3 * k, places.start + 3 * k + 3)
                trial[place] = self.rng.normal(0.0, RANDOM_SPREAD, 3)
            out.append(trial)
        return np.stack(out)


#: The algorithms whose emitters follow the objective's gradient (the scheduler's ask_dqd–tell_dqd each step).
GRADIENT_ALGORITHMS = frozenset({"cma-mega", "cma-maega"})

#: The algorithms that run their own loop instead of pyribs' scheduler (:meth:`Searcher.step`).
OWN_LOOPS = ("tung2023",)

#: How each algorithm on pyribs' scheduler builds it, by name (the others are :data:`OWN_LOOPS`).
SCHEDULERS: dict[str, Callable[[Searcher, np.ndarray], Scheduler]] = {
    "cma-mega": Searcher._gradient_scheduler,
    "cma-maega": Searcher._gradient_scheduler,
    "cma-me": Searcher._cma_me_scheduler,
    "map-elites": Searcher._map_elites_scheduler,
    "random": Searcher._random_scheduler,
}
