"""The online goal predictor for robot controllers: which goal is this person reaching for, now?

A :class:`GoalPredictor` holds a human model (the same one that shapes the
workspace), the goals of a scene and the task's state. A controller feeds it
one observed position at a time; each :meth:`GoalPredictor.update` returns a
:class:`Belief` over the goals valid now.

**The posterior.** For a reach that began at ``S`` and is now at ``Q``
(moving along the heading ``h`` of its last ``heading_window`` seconds,
turned on by the model's ``heading_lead`` at its turn rate:
:func:`~legibml.observation.recorded_heading`),
Dragan's posterior with rationality β is

    P(G | ξ_{S→Q}, β) ∝ exp(−β e_G),   e_G = C(ξ_{S→Q}) + C*(Q→G; h) − C*(S→G),

the same quantities ``legibml evaluate`` uses. The predictor is
*confidence-aware* (after Fisac et al., RSS 2018): it keeps a joint belief
over (goal, β) on a grid of β around the model's fitted β, with the
likelihood ``β^{k/2} exp(−β e_G)`` (a Laplace approximation of the
normaliser over trajectories, ``k`` = the positions' dimension), so that when
a person moves unlike the model (every ``e_G`` large) the belief moves to a
small β and the goal posterior flattens instead of committing wrongly.

**Amortised.** With a learned reaching model whose cost splits at its
first free waypoint, in a layout without obstacles, the predictor
tabulates each goal's cost-to-go on load
(:class:`~legibml.human.cost_to_go.CostToGoTable`): an update minimises a
closed-form first segment plus an interpolated table over three
variables per goal, warm from the last update's minimum, with no
trajectory optimisation. While the hand rests, each update also looks up
the costs from where it rests, so that the onset of a reach finds its
start's costs ready. Elsewhere (among obstacles, off the table's grid,
for walking) each update's costs come from a
:class:`~legibml.human.tracker.CostTracker` per layout: compiled solves,
warm-started in free space from the last update's optima, and the start's
costs from the optima of the nearest earlier start; each solve runs at
most ``warm_iterations`` L-BFGS iterations, and the start's costs go on
converging over the next updates. ``amortised=False`` plans every update
from scratch as ``legibml evaluate`` does.

**Reaches.** :meth:`GoalPredictor.reset` with a start begins a reach there;
with ``None`` the predictor waits for an onset: the speed over the heading
window above ``onset_speed`` for ``hold`` seconds (the reach starts at the
last position before that). A reach ends when the speed stays below
``rest_speed`` for ``hold`` seconds; the predictor then waits for the next
onset by itself.

**Per person.** Once a reach's goal is known (:meth:`GoalPredictor.learn`,
which :meth:`GoalPredictor.complete` calls), the belief over β becomes
the prior of the next reach (Fisac et al. 2018): each β of the grid is
weighed by how well it predicted that goal, ``exp`` of the mean
log-probability it gave the goal at :data:`LEARN_FRACTIONS` of the reach.
:meth:`GoalPredictor.new_person` forgets it (back to ``beta_prior``, flat
by default, as at load); :meth:`GoalPredictor.reset` keeps it. A belief
over several models is :class:`~legibml.adaptation.AdaptivePredictor`.

**Commitment.** The belief commits to a goal once its probability reaches
``commit_threshold`` and stays committed while that goal's probability is
at least ``release_threshold``; it switches only to another goal that
reaches ``commit_threshold`` after the committed one fell below the
release level (hysteresis).

**Bad input.** A position that is not finite, has the wrong dimension, or
arrives at a time not after the last one raises ``ValueError``; a position
farther than ``max_distance`` outside the workspace gives a flagged belief
(``flags``) and is not used. The workspace is the layout's bounds and, for a
3-D model, the heights above the table of its training domain (the table up
to the workspace's larger side without a domain). Neither changes the
predictor's state; nor does a reset whose start lies outside the workspace
(``ValueError``).

**Cost per update.** The reach keeps its samples with their running arc
lengths, so an update's cost does not grow with the reach's length (the
observed path's cost is that of its resampling by arc length, or its length);
the samples' memory does, 40 bytes each.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from legibml.compiled import njit
from legibml.observation import DEFAULT_FRACTIONS, data_scene, observed_samples, recorded_heading
from legibml.datasets import TrajectoryDataset
from legibml.human import HumanModel, LearnedModel, ShortestPathModel, load_model, resolve_human
from legibml.human.cost_to_go import CostToGoTable, tabulable
from legibml.human.tracker import CostTracker, admissible
from legibml.scene import Scene, SceneBatch
from legibml.task import Task

if TYPE_CHECKING:
    from legibml.adaptation import AdaptivePredictor

#: A cost-to-go table's warm-start slots: the reach's start, and its current point.
_START, _NOW = 1, 0

#: β grid of the confidence-aware belief, as multiples of the model's β: the belief can grow less sure
#: than the model (a person moving unlike it), never surer.
BETA_FACTORS = (0.03, 0.1, 0.3, 1.0)

#: Fractions of a completed reach at which :meth:`GoalPredictor.learn` scores the belief in its goal.
LEARN_FRACTIONS = DEFAULT_FRACTIONS


@dataclass(frozen=True)
class Belief:
    """The predictor's belief after an observation.

    Attributes:
        t: Time of the observation, seconds.
        probabilities: Goal id to probability, over the goals valid now
            (uniform before a reach has begun).
        most_likely: The most probable goal (``None`` with no valid goal).
        confidence: Its probability.
        committed: The goal committed to (the commit rule), or ``None``.
        beta: Posterior mean of the rationality β.
        reaching: Whether a reach is under way.
        flags: Why an observation was not used (e.g. ``"outside the workspace"``).
        models: Model name to probability, the belief over models of an
            :class:`~legibml.adaptation.AdaptivePredictor` (``None`` for one model).
    """

    t: float
    probabilities: dict[str, float]
    most_likely: str | None
    confidence: float
    committed: str | None
    beta: float
    reaching: bool
    flags: tuple[str, ...] = ()
    models: dict[str, float] | None = None

    def to_json(self) -> dict:
        """The stream's belief message (``legibml predict``); ``"models"`` only with a belief over models."""
        message = {"t": self.t, "probabilities": self.probabilities, "most_likely": self.most_likely,
                   "confidence": self.confidence, "committed": self.committed, "beta": self.beta,
                   "reaching": self.reaching, "flags": list(self.flags)}
        if self.models is not None:
            message["models"] = self.models
        return message


class _Observed(NamedTuple):
    """What one used observation gives (:meth:`GoalPredictor._advance`).

    Attributes:
        marginal: ``(V,)`` the goal marginal over the goals valid now.
        beta: The posterior-mean β.
        reaching: Whether a reach was under way.
        ended: Whether it has ended (the hand came to rest): the caller then calls
            :meth:`GoalPredictor._end_reach`.
    """

    marginal: np.ndarray
    beta: float
    reaching: bool
    ended: bool


class _Reach:
    """A reach under way: its samples so far (in growing arrays) with their arc lengths, its costs from the
    start, whether it moved.

    The arc lengths are a running sum, so that an update resamples the observed path (:meth:`resampled`) at a
    cost that does not grow with the reach's length.
    """

    def __init__(self, t: float, start: np.ndarray) -> None:
        self._times = np.empty(64)
        self._points = np.empty((64, start.shape[0]))
        self._arcs = np.empty(64)
        self.count = 0
        self.last_moved = 0  # the last segment of positive length (0 while there is none)
        self.from_start: np.ndarray | None = None  # (G,) C*(S→G) over all goals
        self.tabulated = False  # whether from_start came from the layout's cost-to-go table (it is then final)
        self.source = start  # S as the model plans from it (lifted onto the table's tolerance)
        self.moving = False  # the speed has exceeded the onset speed (only then can the reach end)
        self.valid: tuple[str, ...] = ()  # the goals valid during the reach (set by _begin)
        self.excess: list[tuple[int, np.ndarray]] = []  # (samples observed, e over the valid goals) of each posterior
        self.learned = False  # whether learn() has used the reach
        self.append(t, start)

    def append(self, t: float, point: np.ndarray) -> None:
        if self.count == len(self._times):
            self._times = np.concatenate([self._times, np.empty(self.count)])
            self._points = np.concatenate([self._points, np.empty_like(self._points)])
            self._arcs = np.concatenate([self._arcs, np.empty(self.count)])
        arc = 0.0
        if self.count:
            sq = 0.0
            for a, b in zip(point.tolist(), self._points[self.count - 1].tolist()):  # as _arc_length_loop sums
                sq += (a - b) * (a - b)
            step = math.sqrt(sq)
            arc = float(self._arcs[self.count - 1]) + step
            if step > 0:
                self.last_moved = self.count - 1
        self._times[self.count] = t
        self._points[self.count] = point
        self._arcs[self.count] = arc
        self.count += 1

    @property
    def times(self) -> np.ndarray:
        """``(K,)`` sample times, seconds (a view)."""
        return self._times[:self.count]

    @property
    def points(self) -> np.ndarray:
        """``(K, D)`` sample positions (a view)."""
        return self._points[:self.count]

    @property
    def length(self) -> float:
        """The observed path's length, metres."""
        return float(self._arcs[self.count - 1])

    def resampled(self, fractions: np.ndarray) -> np.ndarray:
        """``(F, D)`` the points at ``fractions`` ``(F,)`` of the observed path's arc length.

        The values :func:`~legibml.geometry.points_at_arc_length` gives for :attr:`points`, in
        ``O(F log K)``.
        """
        return _resampled(self.points, self._arcs[:self.count], self.last_moved, fractions)


@njit()
def _resampled(points, arcs, last_moved, fractions):  # pragma: no cover (compiled)
    """Points ``(F, D)`` at ``fractions`` of a polyline ``(K, D)`` with running arc lengths ``arcs`` ``(K,)``.

    The segment and the point on it are those of :func:`~legibml.geometry._arc_length_loop`, found by
    bisection: the last segment starting at or before the target (a zero-length one stepped back to
    ``last_moved``, the last of positive length).
    """
    n, d = points.shape
    out = np.empty((fractions.shape[0], d))
    if n == 1:
        for f in range(fractions.shape[0]):
            out[f] = points[0]
        return out
    total = arcs[n - 1]
    for f in range(fractions.shape[0]):
        target = fractions[f] * total
        index = np.searchsorted(arcs[:n - 1], target, side="right") - 1
        index = min(max(index, 0), n - 2)
        sq = 0.0
        for j in range(d):
            step = points[index + 1, j] - points[index, j]
            sq += step * step
        if math.sqrt(sq) <= 0:
            index = min(index, last_moved)
            sq = 0.0
            for j in range(d):
                step = points[index + 1, j] - points[index, j]
                sq += step * step
        local = min(max((target - arcs[index]) / max(math.sqrt(sq), 1e-12), 0.0), 1.0)
        for j in range(d):
            out[f, j] = points[index, j] + local * (points[index + 1, j] - points[index, j])
    return out


class GoalPredictor:
    """Online goal prediction from a stream of positions (see the module docstring).

    Args:
        model: The human model (its ``beta`` is the centre of the β grid).
        goals: Goal id to position in the model's frame (planar goals lie on
            the table, ``z = 0``, for a 3-D model).
        scene: The layout the person moves in: one layout (its bounds,
            obstacles and start; for reaching, the hand rest that places the
            shoulder).
        task: The task whose state decides the valid goals (``None``: every
            goal is always valid).
        beta: The rationality at the centre of the β grid (default the model's).
        commit_threshold: Probability at which the belief commits.
        release_threshold: Probability below which a commitment may switch.
        onset_speed: m/s above which a reach starts (default the model's
            rest speed).
        rest_speed: m/s below which a reach ends (default half the onset speed).
        hold: Seconds a speed must hold for an onset or an end.
        max_distance: Metres outside the workspace bounds beyond which an
            observation is flagged and ignored.
        detect_end: Whether a reach ends by itself when the hand comes to rest
            (a replay of segmented recordings turns it off).
        states: For a scene whose barriers change with the task (a
            ``[[schedule]]``): the layout shown once exactly the subtasks in
            a bitmask (over ``task.subtasks``) are done; states without one
            show ``scene``.
        amortised: For a learned model: solve each update warm, from the
            last update's optima (:class:`~legibml.human.tracker.CostTracker`);
            ``False`` plans every update from scratch as ``legibml evaluate``
            does (the reference the amortised belief is measured against).
        warm_iterations: L-BFGS iterations of each of an amortised update's solves (from the
            start and from ``Q``, at an onset too).
        tables: For an amortised learned reaching model whose cost splits at
            its first free waypoint, in a layout without obstacles: tabulate
            each goal's cost-to-go on load
            (:class:`~legibml.human.cost_to_go.CostToGoTable`), so that an
            update is a lookup; the solves above answer only where a table
            does not (a point off its grid, beyond the arm's reach).
        beta_prior: A new person's prior over the β grid (one probability
            per :data:`BETA_FACTORS`; default flat).
        dim: The positions' dimension for a model without one of its own
            (the straight line; default the goals'): 3 predicts reaches
            over a table's planar goals as a 3-D model does.
    """

    _last_t: float | None  # time of the last used observation (set by _reset_state)

    def __init__(
        self,
        model: HumanModel,
        goals: Mapping[str, np.ndarray | list[float]],
        scene: SceneBatch,
        task: Task | None = None,
        beta: float | None = None,
        commit_threshold: float = 0.85,
        release_threshold: float = 0.6,
        onset_speed: float | None = None,
        rest_speed: float | None = None,
        hold: float = 0.1,
        max_distance: float = 0.5,
        detect_end: bool = True,
        states: Mapping[int, SceneBatch] | None = None,
        amortised: bool = True,
        warm_iterations: int = 10,
        tables: bool = True,
        beta_prior: Sequence[float] | None = None,
        dim: int | None = None,
    ) -> None:
        if not goals:
            raise ValueError("a predictor needs at least one goal")
        if not 0 < release_threshold <= commit_threshold <= 1:
            raise ValueError("expected 0 < release_threshold <= commit_threshold <= 1")
        self.model = model
        self.dim = int(getattr(model, "dim", None) or dim or len(next(iter(goals.values()))))
        # Whether the model's costs are plain lengths of 3-D straight lines (the straight line's for 3-D points,
        # which go straight whatever the layout): they are then computed here, with no tensors.
        self._straight = self.dim == 3 and isinstance(model, ShortestPathModel)
        self.goal_ids = tuple(goals)
        self._goal_index = {g: i for i, g in enumerate(self.goal_ids)}
        points = np.stack([np.asarray(p, dtype=np.float64) for p in goals.values()])
        if points.shape[1] == 2 and self.dim == 3:
            points = np.concatenate([points, np.zeros((len(points), 1))], 1)
        if points.shape[1] != self.dim:
            raise ValueError(f"goals are {points.shape[1]}-D, the model is {self.dim}-D")
        self.goal_points = torch.as_tensor(points)
        self._goal_array = points
        self._base = scene
        self._states = dict(states or {})
        if task is not None and set(task.subtasks) - set(self.goal_ids):
            raise ValueError(f"the task's subtasks {sorted(set(task.subtasks) - set(self.goal_ids))} are not goals")
        self.task = task
        centre = float(model.beta if beta is None else beta)
        self.betas = np.array([centre * f for f in BETA_FACTORS])
        prior = np.full(len(self.betas), 1.0 / len(self.betas)) if beta_prior is None else np.asarray(beta_prior, float)
        if prior.shape != self.betas.shape or not (prior > 0).all() or abs(prior.sum() - 1) > 1e-6:
            raise ValueError(f"beta_prior: expected {len(self.betas)} positive probabilities summing to 1, "
                             f"got {list(np.atleast_1d(prior))}")
        self._person_prior = np.log(prior / prior.sum())  # a new person's, over the grid
        self.beta_log_prior = self._person_prior.copy()  # this person's
        self._ended: _Reach | None = None  # the last reach that ended (learn() may still use it)
        self.commit_threshold = float(commit_threshold)
        self.release_threshold = float(release_threshold)
        self.onset_speed = float(model.rest_speed if onset_speed is None else onset_speed)
        self.rest_speed = float(0.5 * self.onset_speed if rest_speed is None else rest_speed)
        self.hold = float(hold)
        self.max_distance = float(max_distance)
        self.detect_end = bool(detect_end)
        self.heading_window = float(model.heading_window or 0.0) or None
        self._heights = self._height_range(scene)
        self._done: set[str] = set()
        self.amortised = bool(amortised)
        self.warm_iterations = int(warm_iterations)
        self.tables = bool(tables)
        # By layout (the id of its SceneBatch: the base's or a state's): the trackers from the start and from Q,
        # and the cost-to-go table (None where there is none).
        self._trackers: dict[int, tuple[CostTracker, CostTracker]] = {}
        self._tables: dict[int, CostToGoTable | None] = {}
        self._task_state()
        self._reset_state()
        self._trackers_now()  # the base layout's, at load

    # ------------------------------------------------------------ construction
    @classmethod
    def load(cls, model: str | Path | HumanModel, scene: str | Path | Scene, **options: object) -> GoalPredictor:
        """A predictor for a scene file: its items as goals, its task's precedence, the scene's β policy.

        With a ``[[schedule]]`` the predictor plans in each task state's
        barriers (they change as :meth:`complete` reports subtasks done).

        Args:
            model: A trained model's path, ``"shortest-path"``, or a model.
            scene: The scene file (or scene).
            options: Further :class:`GoalPredictor` arguments.
        """
        scene = scene if isinstance(scene, Scene) else Scene.from_file(scene)
        setup = resolve_human(scene, model if isinstance(model, HumanModel) else load_model(model))
        goals = {name: scene.item_positions[i] for i, name in enumerate(scene.item_ids)}
        options.setdefault("beta", setup.beta)
        states = {entry.done: entry.scene.to_batch() for entry in scene.schedule.entries}
        return cls(setup.model, goals, scene.to_batch(), scene.task, states=states, **options)  # type: ignore[arg-type]

    @classmethod
    def for_dataset(cls, model: HumanModel, dataset: TrajectoryDataset, **options: object) -> GoalPredictor:
        """A predictor over a dataset's goals in the scene they imply (:func:`~legibml.observation.data_scene`).

        The dataset must already be in the model's frame.
        """
        goals = {g: dataset.goals[g] for g in dataset.goal_ids}
        return cls(model, goals, data_scene(dataset), None, **options)  # type: ignore[arg-type]

    # ------------------------------------------------------------------- task
    @property
    def scene(self) -> SceneBatch:
        """The layout shown now: the current task state's (a schedule's) or the scene's."""
        return self._states.get(self._mask, self._base)

    @property
    def tabulated(self) -> bool:
        """Whether the layout shown now has a cost-to-go table (the ``tables`` option)."""
        self._trackers_now()
        return self._tables.get(id(self.scene)) is not None

    def _done_mask(self) -> int:
        if self.task is None:
            return 0
        return sum(1 << i for i, name in enumerate(self.task.subtasks) if name in self._done)

    @property
    def goals(self) -> tuple[str, ...]:
        """The goals valid now: the task's subtasks whose predecessors are done (every goal without a task)."""
        return self._valid

    def _task_state(self) -> None:
        """Cache what the task's state decides (the done mask, the valid goals, the layout's bounds)."""
        self._mask = self._done_mask()
        if self.task is None:
            self._valid = self.goal_ids
        else:
            valid = self.task.valid_goals(self._mask)
            self._valid = tuple(name for i, name in enumerate(self.task.subtasks) if (valid >> i) & 1)
        self._valid_index = np.array([self._goal_index[g] for g in self._valid], dtype=np.int64)
        self._valid_points = self._goal_array[self._valid_index]  # (V, D)
        (low_x, low_y), (high_x, high_y) = self.scene.bounds[0].tolist()
        margin = self.max_distance
        self._bounds = (low_x - margin, low_y - margin, high_x + margin, high_y + margin)  # beyond: outside

    def _height_range(self, scene: SceneBatch) -> tuple[float, float]:
        """The heights above the table (m) a 3-D observation may have: the model's training domain's sample
        heights (relative to their start, on the table), or without a domain from the table up to the
        workspace's larger side; widened by ``max_distance``."""
        domain = getattr(self.model, "domain", None)
        if domain is not None and len(domain.positions) == 3:
            low, high = domain.positions[2]
        else:
            (low_x, low_y), (high_x, high_y) = scene.bounds[0].tolist()
            low, high = 0.0, max(high_x - low_x, high_y - low_y)
        return float(low) - self.max_distance, float(high) + self.max_distance

    def complete(self, goal: str) -> None:
        """A subtask is done: the valid goals follow the precedence, and the current reach ends.

        Raises:
            ValueError: ``goal`` is unknown or not valid now (nothing changes).
        """
        check_completion(goal, self.goal_ids, self.goals)
        self.learn(goal)
        self._done.add(goal)
        self._task_state()
        self._reset_state()

    def restart_task(self) -> None:
        """Begin the task again: no subtask done, every first goal valid, no reach under way (the person's β
        belief stays: :meth:`new_person` clears it)."""
        self._done.clear()
        self._task_state()
        self._reset_state()

    def learn(self, goal: str, fractions: tuple[float, ...] = LEARN_FRACTIONS) -> float | None:
        """The current (or last ended) reach went to ``goal``: this person's β belief learns from it.

        Each β of the grid is weighed by ``exp`` of the mean, over
        ``fractions`` of the reach, of the log-probability it gave ``goal``
        (:func:`reach_log_likelihood`); the result is the prior over β of
        the following reaches. A reach is learned from at most once.

        Args:
            goal: The goal the reach went to.
            fractions: Fractions observed (as ``legibml evaluate`` counts samples) at which it is scored.

        Returns:
            The mean log-probability the predictor's goal marginal gave ``goal``
            at those fractions (before learning), or ``None`` when there is
            nothing to learn from (no reach with a posterior, already learned,
            or ``goal`` not valid during it).
        """
        reach = self._reach if self._reach is not None else self._ended
        if reach is None or reach.learned or goal not in reach.valid or not reach.excess:
            return None
        counts = [count for count, _ in reach.excess]
        rows = []
        for f in fractions:
            at = int(np.searchsorted(counts, observed_samples(reach.count, f), side="right")) - 1
            if at >= 0:
                rows.append(reach.excess[at][1])
        if not rows:
            return None
        reach.learned = True
        marginal, by_beta = reach_log_likelihood(np.stack(rows), reach.valid.index(goal), self.betas, self.dim,
                                                 self.beta_log_prior)
        if np.isfinite(by_beta).any():
            log_prior = self.beta_log_prior + by_beta
            top = log_prior.max()
            self.beta_log_prior = log_prior - (top + math.log(np.exp(log_prior - top).sum()))
        return marginal

    def new_person(self) -> None:
        """A new person: the β belief returns to a new person's prior, ``beta_prior`` (the reach goes on)."""
        self.beta_log_prior = self._person_prior.copy()
        self._ended = None

    # ---------------------------------------------------------------- stream
    def reset(self, start: np.ndarray | list[float] | None = None, t: float | None = None) -> None:
        """Begin a new reach at ``start`` (at time ``t``; without one, ``hold`` before the next observation),
        or with ``None`` wait for its onset in the stream.

        Raises:
            ValueError: ``start`` is not a finite point of the model's dimension, lies outside the workspace
                (as a flagged observation would), or ``t`` is not finite (nothing changes).
        """
        point = None if start is None else self._checked(start)
        if t is not None and not math.isfinite(float(t)):
            raise ValueError(f"time must be finite, got {float(t)}")
        if point is not None and self._outside(point):
            raise ValueError(f"start {point.tolist()} lies outside the workspace (more than max_distance = "
                             f"{self.max_distance:g} m beyond its bounds{' or heights' if self.dim == 3 else ''})")
        self._reset_state()
        if point is not None:
            self._begin(point, -math.inf if t is None else float(t))

    def update(self, t: float, position: np.ndarray | list[float]) -> Belief:
        """Observe the position at time ``t`` and return the belief.

        Raises:
            ValueError: The position is not finite or of the wrong dimension,
                or ``t`` is not after the last observation's time.
        """
        t = float(t)
        observed = self._advance(t, self._checked(position))
        if observed is None:  # the last belief, flagged: nothing is planned for an unused observation
            return dataclasses.replace(self._last_belief(t), t=t, flags=("outside the workspace",))
        belief = self._belief(t, observed.marginal, observed.beta, observed.reaching)
        if observed.ended:
            self._end_reach()
        return belief

    def _advance(self, t: float, point: np.ndarray) -> _Observed | None:
        """Observe ``point`` (checked, ``(D,)``) at ``t`` (s): the stream's state moves on.

        Returns:
            What the observation gives, or ``None`` for a point outside the workspace (unused: nothing
            changes).

        Raises:
            ValueError: ``t`` is not finite, or not after the last observation's time (nothing changes).
        """
        if not math.isfinite(t):
            raise ValueError(f"time must be finite, got {t}")
        if self._last_t is not None and t <= self._last_t:
            raise ValueError(f"time must increase: got {t} after {self._last_t}")
        if self._outside(point):
            return None
        self._last_t = t
        self._recent.append((t, point))
        while len(self._recent) > 2 and self._recent[1][0] <= t - max(self.hold, self.heading_window or 0.0):
            self._recent.pop(0)
        reach = self._reach
        if reach is None:
            speed = self._speed()
            if speed is not None and speed > self.onset_speed:
                reach = self._begin(self._recent[0][1], self._recent[0][0])
                for tt, pp in self._recent[1:]:
                    reach.append(tt, pp)
                reach.moving = True
            else:
                self._rest_at(point)
            return _Observed(*self._marginal(), False)
        if reach.times[0] == -math.inf:
            reach.times[0] = t - self.hold  # a start given without a time: observed `hold` before this
        reach.append(t, point)
        marginal = self._marginal()
        speed = self._speed()
        reach.moving = reach.moving or (speed is not None and speed > self.onset_speed)
        return _Observed(*marginal, self.detect_end and reach.moving and speed is not None and speed < self.rest_speed)

    def _end_reach(self) -> None:
        """The reach has ended: wait for the next onset."""
        self._reset_state(keep_time=True)
        table = self._tables.get(id(self.scene))
        if table is not None:  # the hand rests where the reach ended: solve from there as Q was
            table.follow(_START, _NOW)

    # --------------------------------------------------------------- internals
    def _reset_state(self, keep_time: bool = False) -> None:
        last: float | None = getattr(self, "_last_t", None) if keep_time else None
        ended = getattr(self, "_reach", None)
        if ended is not None:
            self._ended = ended
        self._reach: _Reach | None = None
        self._recent: list[tuple[float, np.ndarray]] = []
        self._at_rest: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # id → (point, costs, answered)
        self._committed: str | None = None
        self._previous: Belief | None = None
        self._last_t = last

    def _rest_at(self, point: np.ndarray) -> None:
        """With a cost-to-go table, solve the costs from a point where the hand rests, as a reach starting
        there will need them: the onset's update then only looks them up (by the point's identity)."""
        table = self._tables.get(id(self.scene)) if self._trackers_now() is not None else None
        if table is None:
            return
        recent = {id(p) for _, p in self._recent}
        self._at_rest = {key: entry for key, entry in self._at_rest.items() if key in recent}
        costs, answered = table.cost_to_go(admissible(self.model, point), None, _START)  # type: ignore[arg-type]
        self._at_rest[id(point)] = (point, costs, answered)

    def _checked(self, position: np.ndarray | list[float]) -> np.ndarray:
        point = np.array(position, dtype=np.float64).reshape(-1)  # a copy: a caller may reuse its buffer
        if point.shape != (self.dim,):
            raise ValueError(f"expected a {self.dim}-D position, got {point.shape[0]} values")
        values = point.tolist()
        if not all(map(math.isfinite, values)):
            raise ValueError(f"position must be finite, got {values}")
        return point

    def _outside(self, point: np.ndarray) -> bool:
        low_x, low_y, high_x, high_y = self._bounds
        x, y = float(point[0]), float(point[1])
        if x < low_x or y < low_y or x > high_x or y > high_y:
            return True
        return self.dim == 3 and not self._heights[0] <= float(point[2]) <= self._heights[1]

    def _speed(self) -> float | None:
        """m/s over the recent window, once it spans ``hold`` seconds (``None`` before)."""
        if len(self._recent) < 2 or self._recent[-1][0] - self._recent[0][0] < self.hold:
            return None
        (t0, p0), (t1, p1) = self._recent[0], self._recent[-1]
        step = p1 - p0
        return math.sqrt(step.dot(step)) / (t1 - t0)

    def _trackers_now(self) -> tuple[CostTracker, CostTracker] | None:
        """The layout shown now's cost trackers, (from the start, from ``Q``); ``None`` when not amortised."""
        if not (self.amortised and isinstance(self.model, LearnedModel)):
            return None
        scene = self.scene
        key = id(scene)
        if key not in self._trackers:
            model, goals = self.model, self.goal_points.numpy()
            self._tables[key] = CostToGoTable(model, scene, goals) if self.tables and tabulable(model, scene) else None
            from_start = CostTracker(model, scene, goals, warm_iterations=self.warm_iterations)
            rest = scene.start[0].numpy()
            if model.dim == 3:
                rest = np.append(rest, 0.0)
            from_start.cost_to_go(rest, None)  # solved cold once, at the layout's start: later reaches start warm
            from_start.remember(rest)
            self._trackers[key] = (from_start, CostTracker(model, scene, goals, warm_iterations=self.warm_iterations))
        return self._trackers[key]

    def _begin(self, start: np.ndarray, t: float) -> _Reach:
        reach = self._reach = _Reach(t, start)
        reach.valid = self.goals
        trackers = self._trackers_now()
        if trackers is not None:
            assert isinstance(self.model, LearnedModel)
            from_start, from_q = trackers
            source = admissible(self.model, start)
            reach.source = source
            table = self._tables[id(self.scene)]
            if table is not None:
                rested = self._at_rest.get(id(start))  # solved while the hand rested there (update)
                costs, answered = rested[1:] if rested is not None and rested[0] is start else \
                    table.cost_to_go(source, None, _START)
                if answered.all():
                    table.follow(_NOW, _START)
                    reach.from_start, reach.tabulated = costs, True
                    return reach
            from_start.recall(source)  # reaches start where earlier ones did: from their optima
            reach.from_start = from_start.cost_to_go(source, None)
            if from_start.converged:  # (otherwise remembered once the next updates' solves converge)
                from_start.remember(source)
            from_q.follow(from_start)  # Q starts at S: its solves start from the start's optima
            return reach
        if self._straight:
            reach.from_start = np.sqrt(((self._goal_array - start) ** 2).sum(-1))
            return reach
        with torch.no_grad():
            lifted, _ = self.model.admissible(torch.tensor(start)[None, None])
            reach.from_start = self.model.cost_to_go(self.scene, lifted, self.goal_points[None])[0, 0].numpy()
        return reach

    def _last_belief(self, t: float) -> Belief:
        """The belief after the last used observation (the prior one when there is none yet)."""
        if self._previous is not None:
            return self._previous
        valid = self.goals
        p = 1.0 / len(valid) if valid else 0.0
        probabilities = {g: p for g in valid}
        return Belief(t, probabilities, valid[0] if valid else None, p, None, float(self.betas[-1]),
                      self._reach is not None)

    def _marginal(self) -> tuple[np.ndarray, float, bool]:
        """The goal marginal ``(V,)`` over the goals valid now (uniform until a reach has two points), the
        posterior-mean β and whether a reach is under way."""
        reach, count = self._reach, len(self._valid)
        if not count or reach is None or reach.count < 2:
            return np.full(count, 1.0 / max(count, 1)), float(self.betas[-1]), reach is not None
        p, beta = self._posterior(reach, self._valid_index)
        return p, beta, True

    def _belief(self, t: float, p: np.ndarray, beta: float, reaching: bool) -> Belief:
        """The belief at ``t`` of a marginal :meth:`_marginal` gave, with its commitment."""
        valid = self._valid
        if not valid:
            self._previous = Belief(t, {}, None, 0.0, None, beta, reaching)
            return self._previous
        probabilities = dict(zip(valid, p.tolist()))
        best = max(probabilities, key=probabilities.__getitem__)
        committed = self._committed = commitment(self._committed, probabilities, self.commit_threshold,
                                                 self.release_threshold)
        self._previous = Belief(t, probabilities, best, probabilities[best], committed, beta, reaching)
        return self._previous

    def _posterior(self, reach: _Reach, index: np.ndarray) -> tuple[np.ndarray, float]:
        """Goal marginal ``(V,)`` and posterior-mean β of the joint belief at the reach's last point."""
        times, points = reach.times, reach.points
        assert reach.from_start is not None  # set by _begin, which makes every reach
        if self._straight:  # the straight line in 3-D: lengths
            from_q = np.sqrt(((self._valid_points - points[-1]) ** 2).sum(-1))
            return self._joint(reach, reach.length, from_q, reach.from_start[index])
        heading = None
        if self.heading_window is not None:
            heading = recorded_heading(times, points, len(points), self.heading_window, self.model.rest_speed,
                                       self.model.heading_lead)
        trackers = self._trackers_now()
        if trackers is not None:  # a learned model: warm-started compiled solves, no tensors
            assert isinstance(self.model, LearnedModel)
            from_start, tracker = trackers
            if not (reach.tabulated or from_start.converged):  # the start's solves go on, a few iterations an update
                reach.from_start = from_start.cost_to_go(reach.source, None)
                if from_start.converged:
                    from_start.remember(reach.source)
            here = admissible(self.model, points[-1])
            table = self._tables[id(self.scene)]
            answered = None
            if table is not None:
                costs, answered = table.cost_to_go(here, heading, _NOW)
            if answered is not None and (answered.all() or answered[index].all()):
                from_q = costs[index]
                tracker.forget()  # should a later update need the solves, they start afresh
            else:
                from_q = tracker.cost_to_go(here, heading)[index]
            prefix = tracker.resampled_cost(reach.resampled(tracker.fractions))
        else:
            with torch.no_grad():
                q, _ = self.model.admissible(torch.as_tensor(points[-1])[None, None])
                head = None if heading is None else torch.as_tensor(heading)[None, None]
                from_q = self.model.cost_to_go(self.scene, q, self.goal_points[index][None], heading=head)[0, 0].numpy()
                prefix = self._prefix_cost(reach)
        return self._joint(reach, float(prefix), np.ascontiguousarray(from_q, dtype=np.float64),
                           np.ascontiguousarray(reach.from_start[index], dtype=np.float64))

    def _prefix_cost(self, reach: _Reach) -> float:
        """``C(ξ_{S→Q})`` of the reach so far, as the model's ``trajectory_cost`` gives it.

        A learned model's cost is that of the path resampled to ``L + 1`` waypoints by arc length, the
        shortest-path model's the path's length: both from the reach's running arc lengths, at a cost that
        does not grow with the reach. Another model costs the whole path.
        """
        model = self.model
        if isinstance(model, LearnedModel):
            fractions = torch.linspace(0.0, 1.0, model.waypoints + 1, dtype=torch.float64)  # as resample_polyline
            path = torch.from_numpy(reach.resampled(fractions.numpy()))
            return float(model.cost(path[None, None], model.context(self.scene))[0, 0])
        if isinstance(model, ShortestPathModel):
            return reach.length
        return float(model.trajectory_cost(self.scene, torch.as_tensor(reach.points)[None, None])[0, 0])

    def _joint(self, reach: _Reach, prefix: float, from_q: np.ndarray, from_start: np.ndarray) -> tuple[np.ndarray, float]:
        """:func:`_joint_belief` under this person's β prior, its ``e_G`` kept with the reach (for :meth:`learn`)."""
        reach.excess.append((reach.count, from_q + prefix - from_start))
        return _joint_belief(prefix, from_q, from_start, self.betas, self.dim, self.beta_log_prior)


def check_completion(goal: str, known: Sequence[str], valid: Sequence[str]) -> None:
    """Refuse a completed goal that is not one of ``known``, or not one of the goals ``valid`` now.

    Raises:
        ValueError: Naming the goals expected.
    """
    if goal not in known:
        raise ValueError(f"unknown goal {goal!r} (expected one of {', '.join(known)})")
    if goal not in valid:
        raise ValueError(f"goal {goal!r} is not valid now (valid: {', '.join(valid) or 'none'})")


def commitment(committed: str | None, probabilities: Mapping[str, float], commit_threshold: float,
               release_threshold: float) -> str | None:
    """The goal committed to after a belief, by the commit rule (the module docstring), given the last one."""
    best = max(probabilities, key=probabilities.__getitem__)
    committed = committed if committed in probabilities else None
    if committed is None:
        return best if probabilities[best] >= commit_threshold else None
    if probabilities[committed] < release_threshold and probabilities[best] >= commit_threshold:
        return best  # the belief has clearly turned
    return committed


@njit()
def _joint_belief(prefix, from_q, from_start, betas, dim, log_prior):  # pragma: no cover (compiled)
    """The goal marginal ``(V,)`` and posterior-mean β of the joint belief over (β, G).

    ``e_G = prefix + from_q − from_start`` (goals with a non-finite ``e_G``
    get probability 0; all uniform when none is finite). A learned cost is
    not exactly additive along a path (headings, squared terms), so the best
    goal's excess can dip below 0; it is floored there, which shifts every
    goal alike (the goal posterior at one β is unchanged). The joint belief
    has the prior ``exp(log_prior)`` over β, uniform over goals, and the
    likelihood ``β^{k/2} exp(−β e_G)``, ``k`` = the positions' dimension
    ``dim`` (:func:`joint_posterior` is the same, vectorised).
    """
    n_v, n_b = from_q.shape[0], betas.shape[0]
    excess = from_q + prefix - from_start
    low = math.inf
    for v in range(n_v):
        if math.isfinite(excess[v]):
            low = min(low, excess[v])
    if low == math.inf:
        return np.full(n_v, 1.0 / n_v), betas[-1]
    low = min(low, 0.0)
    log_joint = np.full((n_b, n_v), -math.inf)
    top = -math.inf
    for b in range(n_b):
        for v in range(n_v):
            if math.isfinite(excess[v]):
                log_joint[b, v] = log_prior[b] + 0.5 * dim * math.log(betas[b]) - betas[b] * (excess[v] - low)
                top = max(top, log_joint[b, v])
    marginal = np.zeros(n_v)
    by_beta = np.zeros(n_b)
    total = 0.0
    for b in range(n_b):
        for v in range(n_v):
            weight = math.exp(log_joint[b, v] - top)
            marginal[v] += weight
            by_beta[b] += weight
            total += weight
    mean_beta = 0.0
    for b in range(n_b):
        mean_beta += by_beta[b] / total * betas[b]
    return marginal / total, mean_beta


def joint_posterior(excess: np.ndarray, betas: np.ndarray, dim: int,
                    log_prior: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The joint belief over (β, goal) of :func:`_joint_belief`, for many observed parts at once.

    Args:
        excess: ``(..., V)`` ``e_G`` of each observed part over the valid
            goals (non-finite: the goal is impossible).
        betas: ``(B,)`` the β grid.
        dim: The positions' dimension ``k`` of the likelihood ``β^{k/2} exp(−β e_G)``.
        log_prior: ``(B,)`` log prior over β (default flat).

    Returns:
        ``(..., V)`` the goal marginal and ``(..., B, V)`` the log goal
        posterior at each β (``-inf`` for an impossible goal; uniform
        where no goal is possible).
    """
    excess = np.asarray(excess, dtype=np.float64)
    betas = np.asarray(betas, dtype=np.float64)
    log_prior = np.full(len(betas), -math.log(len(betas))) if log_prior is None else np.asarray(log_prior)
    finite = np.isfinite(excess)
    none = ~finite.any(-1, keepdims=True)
    low = np.minimum(np.where(finite, excess, np.inf).min(-1, keepdims=True), 0.0)
    shifted = np.where(finite, excess - np.where(none, 0.0, low), 0.0)[..., None, :]       # (..., 1, V)
    logits = np.where(finite[..., None, :], -betas[:, None] * shifted, -np.inf)           # (..., B, V)
    logits = np.where(none[..., None, :], 0.0, logits)
    top = logits.max(-1, keepdims=True)
    log_mass = top + np.log(np.exp(logits - top).sum(-1, keepdims=True))                  # (..., B, 1)
    by_beta = logits - log_mass
    log_beta = log_prior[:, None] + np.where(none[..., None, :], 0.0, 0.5 * dim * np.log(betas)[:, None] + log_mass)
    log_beta = log_beta - log_beta.max(-2, keepdims=True)
    weight = np.exp(log_beta) / np.exp(log_beta).sum(-2, keepdims=True)                   # (..., B, 1)
    return (weight * np.exp(by_beta)).sum(-2), by_beta


def reach_log_likelihood(excess: np.ndarray, goal: int, betas: np.ndarray, dim: int,
                         log_prior: np.ndarray) -> tuple[float, np.ndarray]:
    """How well a reach's belief predicted the goal it went to, at some fractions of it.

    Args:
        excess: ``(F, V)`` ``e_G`` over the valid goals at ``F`` fractions observed.
        goal: Index of the goal reached among the ``V``.
        betas: ``(B,)`` the β grid.
        dim: The positions' dimension.
        log_prior: ``(B,)`` the log prior over β the belief had.

    Returns:
        The mean over the fractions of the goal marginal's log-probability
        of ``goal``, and ``(B,)`` the same of the goal posterior at each β.
    """
    marginal, by_beta = joint_posterior(excess, betas, dim, log_prior)
    with np.errstate(divide="ignore"):
        return float(np.log(marginal[:, goal]).mean()), by_beta[:, :, goal].mean(0)


@dataclass(frozen=True)
class ReplayResult:
    """Goal prediction of a predictor streamed through recorded trajectories.

    Attributes:
        n: Trajectories.
        results: Per fraction observed (as ``legibml evaluate`` counts
            samples): ``fraction``, ``accuracy`` (the true goal the strict
            most likely), ``mean_log_prob`` of the true goal.
        commit: Each trajectory's first commitment: ``threshold``, counts
            ``correct``, ``wrong`` and ``none``, and the median fraction of
            the samples and seconds observed at a correct commitment.
        beliefs: Per trajectory, ``(t, probabilities in goal order)`` after every sample.
        model_belief: With a belief over models that adapts: group (``"all"``
            for the whole file) to the belief over models after its last
            trajectory; else ``None``.
    """

    n: int
    results: list[dict[str, float]]
    commit: dict[str, float | int | None]
    beliefs: list[tuple[np.ndarray, np.ndarray]]
    model_belief: dict[str, dict[str, float]] | None = None

    def to_json(self) -> dict:
        """``{"n", "results", "commit"}`` and, adapting over models, ``"model_belief"``: the replay's ``--json`` output."""
        out: dict = {"n": self.n, "results": self.results, "commit": self.commit}
        if self.model_belief is not None:
            out["model_belief"] = self.model_belief
        return out


def replay(predictor: GoalPredictor | AdaptivePredictor, dataset: TrajectoryDataset, fractions: list[float],
           adapt_by: str | None = None) -> ReplayResult:
    """Stream every trajectory sample by sample through the predictor.

    Each trajectory starts a reach at its first sample
    (:meth:`GoalPredictor.reset`); the belief after its ``k``-th sample is
    the one scored at the fraction that observes ``k`` samples
    (:func:`~legibml.observation.observed_samples`).

    Args:
        predictor: Over the dataset's goals, every goal valid (no task).
        dataset: Recorded trajectories in the predictor's model frame.
        fractions: Fractions observed, in (0, 1].
        adapt_by: ``None``: every trajectory is predicted by the belief of a
            new person. ``"file"``: the whole file is one person, its
            trajectories in recorded order, each learned from
            (:meth:`GoalPredictor.learn`) once predicted. ``"group"``: so
            for each group (person, session) apart, in the order of their
            first trajectories, as ``legibml evaluate --adapt`` counts.

    Raises:
        ValueError: ``adapt_by`` is none of those.
    """
    if adapt_by not in (None, "file", "group"):
        raise ValueError(f"adapt_by must be None, 'file' or 'group', got {adapt_by!r}")
    ids = predictor.goal_ids
    correct = np.zeros((len(dataset), len(fractions)), dtype=bool)
    logp = np.zeros((len(dataset), len(fractions)))
    first: list[tuple[str, float, float] | None] = [None] * len(dataset)
    beliefs: list[tuple[np.ndarray, np.ndarray]] = [(np.zeros(0), np.zeros((0, len(ids))))] * len(dataset)
    labels = [t.group if adapt_by == "group" else "all" for t in dataset]
    order = [i for group in dict.fromkeys(labels) for i, label in enumerate(labels) if label == group]
    model_belief: dict[str, dict[str, float]] = {}
    for position, i in enumerate(order):
        traj = dataset.trajectories[i]
        if adapt_by is None or position == 0 or labels[i] != labels[order[position - 1]]:
            predictor.new_person()
        predictor.reset(traj.positions[0], float(traj.t[0]))
        truth = ids.index(traj.goal)
        probs = np.zeros((len(traj), len(ids)))
        probs[0] = 1.0 / len(ids)
        commit = None
        for k in range(1, len(traj)):
            belief = predictor.update(float(traj.t[k]), traj.positions[k])
            probs[k] = [belief.probabilities.get(g, 0.0) for g in ids]
            if commit is None and belief.committed is not None:
                commit = (belief.committed, k / (len(traj) - 1), float(traj.t[k] - traj.t[0]))
        for j, f in enumerate(fractions):
            row = probs[observed_samples(len(traj), f) - 1]
            rivals = np.delete(row, truth)
            correct[i, j] = row[truth] > rivals.max(initial=-np.inf)
            logp[i, j] = math.log(row[truth]) if row[truth] > 0 else -math.inf
        first[i] = commit
        beliefs[i] = (traj.t.copy(), probs)
        if adapt_by is not None:
            predictor.learn(traj.goal)
            if hasattr(predictor, "model_belief"):
                model_belief[labels[i]] = predictor.model_belief
    right = [c for c, t in zip(first, dataset) if c is not None and c[0] == t.goal]
    wrong = sum(1 for c, t in zip(first, dataset) if c is not None and c[0] != t.goal)
    results = [{"fraction": float(f), "accuracy": float(correct[:, j].mean()), "mean_log_prob": float(logp[:, j].mean())}
               for j, f in enumerate(fractions)]
    summary: dict[str, float | int | None] = {
        "threshold": predictor.commit_threshold,
        "correct": len(right),
        "wrong": wrong,
        "none": sum(1 for c in first if c is None),
        "median_fraction_at_correct_commit": float(np.median([c[1] for c in right])) if right else None,
        "median_seconds_at_correct_commit": float(np.median([c[2] for c in right])) if right else None,
    }
    return ReplayResult(len(dataset), results, summary, beliefs, model_belief or None)
