"""The learned model's costs for a point that moves among fixed goals: warm-started, compiled, no tensors.

A robot's goal predictor asks the same question many times a second: from
the hand's position ``Q`` now, moving along ``h``, what is the optimal cost
to each goal, and what did the path so far cost? Between two updates ``Q``
moves a few millimetres, so each goal's optimal trajectory barely changes.
In a layout without obstacles a :class:`CostTracker` keeps every goal's
last optimum and starts the next solve from it, shifted to the new ``Q``
(each waypoint ``x_k`` by ``(1 − k/L)`` of the move, so the goal end stays
put), for a few L-BFGS iterations instead of tens. Among obstacles every
solve starts from the shortest path, as
:meth:`legibml.human.LearnedModel.cost_to_go` does. Either way the solve
is one compiled call (the learned cost and gradient of
:mod:`legibml.human.kernel`, the L-BFGS of :mod:`legibml.human.optimiser`,
the preconditioner's Cholesky factor), with no tensor operation on the way.

A cold solve's costs are :meth:`~legibml.human.LearnedModel.cost_to_go`'s
to rounding; a warm solve stops by the same tolerances or after
``warm_iterations``, continuing from where the last one stopped. How close
the predictor's posterior stays to the exact one is measured by
``benchmarks/predictor.py`` and tested.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from legibml.compiled import njit
from legibml.geometry import _arc_length_loop
from legibml.human.features import TABLE_TOLERANCE
from legibml.human.kernel import PackedContext, pack_context, row_cost, workspace_size
from legibml.human.learned import LearnedModel
from legibml.human.optimiser import ARMIJO, BACKTRACKS, MEMORY, RELATIVE_TOLERANCE, TOLERANCE, lbfgs, preconditioner
from legibml.scene import SceneBatch


class CostTracker:
    """Costs-to-go from a moving point to fixed goals, and costs of observed paths, in one layout.

    Args:
        model: The learned model.
        scene: One layout (``B = 1``).
        goals: ``(G, D)`` goal points in the model's frame.
        warm_iterations: L-BFGS iterations of a warm solve (a cold one runs the model's own).

    Attributes:
        warm: Whether solves start warm: in a layout without obstacles. Among
            obstacles every solve starts cold, from the shortest path, as
            :meth:`LearnedModel.cost_to_go` does (a small move of ``Q`` can
            change which way round an obstacle the optimum goes, and whether
            a goal is reachable, which a shifted old optimum does not follow).
    """

    def __init__(self, model: LearnedModel, scene: SceneBatch, goals: np.ndarray, warm_iterations: int = 40) -> None:
        self.warm_iterations = int(warm_iterations)
        if scene.size != 1:
            raise ValueError(f"a cost tracker works in one layout, got {scene.size}")
        self.model = model
        self.scene = scene
        self.goals = np.ascontiguousarray(np.asarray(goals, dtype=np.float64))
        if self.goals.ndim != 2 or self.goals.shape[1] != model.dim:
            raise ValueError(f"goals must be (G, {model.dim}), got {self.goals.shape}")
        self._scene_context = model.context(scene)  # the tensors a cold solve's shortest path starts from
        self.context: PackedContext = pack_context(self._scene_context, 1, model.dim)
        self.warm = int(self.context.n_edges[0]) == 0
        self.coefficients = np.ascontiguousarray(model.coefficients.numpy())
        segments = model.waypoints
        self.metric = {heading: model.metric_terms(segments, heading) for heading in (False, True)}
        self.paths: np.ndarray | None = None  # (G, L + 1, D): each goal's last optimum
        self.converged = False  # whether every goal's last solve stopped by its tolerance, before the cap
        self._memory: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (source, paths, reachable)
        self.reachable = np.ones(len(self.goals), dtype=np.bool_)
        self._work = np.empty(workspace_size(segments + 1, model.dim))
        self._fractions = torch.linspace(0.0, 1.0, segments + 1, dtype=torch.float64).numpy()  # as resample_polyline

    def remember(self, source: np.ndarray, capacity: int = 16) -> None:
        """Keep the last optima as those from ``source`` (the ``capacity`` latest sources are kept)."""
        if self.paths is None:
            return
        self._memory = [(s, p, r) for s, p, r in self._memory if not np.array_equal(s, source)][-(capacity - 1):]
        self._memory.append((np.array(source, dtype=np.float64), self.paths.copy(), self.reachable.copy()))

    def recall(self, source: np.ndarray) -> None:
        """Start the next solves from the remembered optima of the source nearest ``source`` (if any)."""
        if self._memory:
            _, paths, reachable = min(self._memory, key=lambda entry: float(np.linalg.norm(entry[0] - source)))
            self.paths, self.reachable = paths.copy(), reachable.copy()

    def forget(self) -> None:
        """Start the next solve cold, as :meth:`LearnedModel.cost_to_go` does (its last optima are stale)."""
        self.paths = None

    def follow(self, other: CostTracker) -> None:
        """Start the next solves from another tracker's last optima (e.g. the start's, when ``Q`` leaves it)."""
        self.paths = None if other.paths is None else other.paths.copy()
        self.reachable = other.reachable.copy()

    def cost_to_go(self, source: np.ndarray, heading: np.ndarray | None) -> np.ndarray:
        """``(G,)`` optimal costs from ``source`` ``(D,)``, moving along ``heading`` (``None``: none), to each goal.

        Warm-started from the last call's optima (or those :meth:`recall` or
        :meth:`follow` set) with ``warm_iterations``; the first call, and
        every call among obstacles, starts as
        :meth:`LearnedModel.cost_to_go` does (with the model's heading
        continuation, if it has one), with the model's own iterations.
        Goals the shortest path cannot reach cost ``inf``.
        """
        model = self.model
        source = np.asarray(source, dtype=np.float64)
        cold = self.paths is None or not self.warm
        if cold:
            with torch.no_grad():
                src = torch.as_tensor(source)[None, None]
                init, reachable = model._initial(self.scene, self._scene_context, src, torch.as_tensor(self.goals)[None])
            self.paths = np.ascontiguousarray(init[0, 0].numpy())
            self.reachable = np.ones(len(self.goals), dtype=np.bool_) if reachable is None else \
                reachable[0, 0].numpy().copy()
        a, b = self.metric[heading is not None]
        head = np.zeros(model.dim) if heading is None else np.asarray(heading, dtype=np.float64)
        iterations = model.iterations if cold else min(self.warm_iterations, model.iterations)
        if cold and heading is not None and model.heading_continuation:  # as LearnedModel.optimise: first without it
            _track(self.paths, source, np.zeros(model.dim), False, *self.metric[False], self.coefficients,
                   *self.context, self._work, iterations)
        costs, taken = _track(self.paths, source, head, heading is not None, a, b, self.coefficients, *self.context,
                              self._work, iterations)
        self.converged = bool((taken < iterations).all())
        return np.where(self.reachable, costs, np.inf)

    def path_cost(self, points: np.ndarray) -> float:
        """The cost of an observed path ``(K, D)``, resampled to ``L + 1`` waypoints by arc length.

        As :meth:`LearnedModel.trajectory_cost` computes it, without a tensor.
        """
        return _path_cost(np.ascontiguousarray(np.asarray(points, dtype=np.float64)), self._fractions,
                          self.coefficients, *self.context, self._work)

    @property
    def fractions(self) -> np.ndarray:
        """``(L + 1,)`` the fractions of arc length :meth:`path_cost` resamples a path at."""
        return self._fractions

    def resampled_cost(self, path: np.ndarray) -> float:
        """The cost of a path already resampled at :attr:`fractions`, ``(L + 1, D)``: :meth:`path_cost` after its
        resampling (for a caller that keeps a growing path's arc lengths, :class:`~legibml.predictor.GoalPredictor`)."""
        return _resampled_cost(np.ascontiguousarray(np.asarray(path, dtype=np.float64)), self.coefficients,
                               *self.context, self._work)


def admissible(model: LearnedModel, point: np.ndarray) -> np.ndarray:
    """:meth:`LearnedModel.admissible` for one point: a 3-D point under the table is lifted onto its tolerance."""
    if model.dim == 3 and point[2] < -TABLE_TOLERANCE:
        point = point.copy()
        point[2] = -TABLE_TOLERANCE
    return point


@njit()
def _track(paths, source, head, has_heading, a, b, coef, edges, n_edges, bounds, items, shoulder, has_bounds,
           has_shoulder, scales, work, iterations):  # pragma: no cover (compiled)
    """Shift each goal's path to start at ``source``, re-optimise it in place: the optimal costs and iterations."""
    n_g, n, d = paths.shape
    segs = n - 1
    costs = np.empty(n_g)
    taken = np.empty(n_g, dtype=np.int64)
    move = np.empty(d)
    for g in range(n_g):
        for j in range(d):
            move[j] = source[j] - paths[g, 0, j]
        for k in range(n):
            for j in range(d):
                paths[g, k, j] += (1.0 - k / segs) * move[j]
        for j in range(d):
            paths[g, 0, j] = source[j]
        sq = 0.0
        for j in range(d):
            sq += (paths[g, segs, j] - paths[g, 0, j]) ** 2
        unscale = preconditioner(max(math.sqrt(sq), 1e-3), a, b)
        taken[g], costs[g] = lbfgs(paths[g], unscale, head, has_heading, 0, coef, edges, n_edges, bounds, items,
                                   shoulder, has_bounds, has_shoulder, scales, work, iterations, MEMORY, TOLERANCE,
                                   RELATIVE_TOLERANCE, ARMIJO, BACKTRACKS)
    return costs, taken


@njit()
def _path_cost(points, fractions, coef, edges, n_edges, bounds, items, shoulder, has_bounds, has_shoulder, scales,
               work):  # pragma: no cover (compiled)
    """The cost of ``points`` ``(K, D)`` resampled at ``fractions`` of its arc length (no heading)."""
    d = points.shape[1]
    resampled, _ = _arc_length_loop(points.reshape((1, points.shape[0], d)), fractions)
    return _resampled_cost(resampled[0], coef, edges, n_edges, bounds, items, shoulder, has_bounds, has_shoulder,
                           scales, work)


@njit()
def _resampled_cost(path, coef, edges, n_edges, bounds, items, shoulder, has_bounds, has_shoulder, scales,
                    work):  # pragma: no cover (compiled)
    """The cost of a resampled path ``(L + 1, D)`` (no heading)."""
    n, d = path.shape
    grad = np.zeros((n, d))
    return row_cost(path, grad, np.zeros(d), False, coef, 0, edges, n_edges, bounds, items, shoulder, has_bounds,
                    has_shoulder, scales, work)
