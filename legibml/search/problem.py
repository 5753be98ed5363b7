"""The search problem: objective, measures and their Jacobians for pyribs solution vectors.

Values stored in the archive are the task legibility objective (seed, eq. 4,
or its expectation over the human model's variable trajectories) under the
human model, and the exact measures. Gradients, for the
gradient-arborescence emitters (CMA-MEGA, CMA-MAEGA), are those of the
smooth surrogates: the smooth EnvLegibility at a temperature, minus a
weighted constraint penalty, and each measure's smooth surrogate. A layout
that breaks a constraint, whose planned trajectories leave the model's
training domain (``domain = "inside"``), or with a goal item the seated
person's arm does not reach (``reach = "inside"``), scores below the
archive's threshold, so it is never stored (docs/architecture.md, ideas 5
and 12).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from legibml.human import HumanModel
from legibml.legibility import TaskObjective
from legibml.scene import Scene, SceneBatch
from legibml.search.encoding import LayoutEncoding
from legibml.search.measures import measure_values


class ReplayMismatch(RuntimeError):
    """A replayed call asks for other solutions than the record holds (another search, or an altered record)."""


class LayoutProblem:
    """Objective and measures of layouts of one scene.

    Args:
        scene: The scene (its task and legibility settings).
        model: The human motion model.
        encoding: Solution vectors ↔ layouts.
        measures: Measure names.
        temperature: τ of the smooth EnvLegibility used for gradients.
        constraint_weight: Weight of the constraint penalty in gradients.
        chunk_size: Layouts per tensor computation (``None``: a whole batch
            at once); what a Dask evaluator sends to each task.
        beta: The goal posterior's rationality (a :class:`~legibml.human.HumanSetup`'s);
            ``None`` takes the scene's ``[legibility] beta``.
        objective: The objective scored (``None``: the scene's whole
            objective at ``beta``); e.g. one task state's terms
            (:meth:`~legibml.legibility.TaskObjective.for_states`).
        replay: Recorded calls to serve, in order, instead of evaluating
            them (a resumed search's checkpoint record).
        evaluator: Evaluates the calls that are not replayed instead of
            this process (see the attribute).
        domain: ``"inside"``: a layout whose planned trajectories leave the
            model's training domain (:meth:`~legibml.legibility.TaskObjective.outside_domain`)
            is infeasible; ``"warn"`` and ``"ignore"`` keep it.
        reach: ``"inside"``: a layout with a goal item the seated person's arm
            does not reach (:meth:`~legibml.legibility.TaskObjective.out_of_reach`)
            is infeasible; ``"warn"`` and ``"ignore"`` keep it.

    Attributes:
        floor: A value below every feasible objective; infeasible layouts
            score ``floor - 1`` and the archive's threshold is ``floor``.
        evaluations: Number of layouts evaluated so far.
        log: Every call's solutions and results, in order (what a
            checkpoint stores).
        replay: Recorded calls still to be served instead of evaluated
            (a resumed search replays its checkpoint through them).
        evaluator: Evaluates the calls that are not replayed instead of
            this process: ``evaluator(solutions, jacobian)`` returns what
            :meth:`compute` does (e.g. a
            :class:`~legibml.search.distributed.DaskEvaluator`); ``None``
            evaluates here, as one batched tensor computation.
    """

    def __init__(
        self,
        scene: Scene,
        model: HumanModel,
        encoding: LayoutEncoding,
        measures: list[str],
        temperature: float = 0.05,
        constraint_weight: float = 100.0,
        chunk_size: int | None = None,
        beta: float | None = None,
        objective: TaskObjective | None = None,
        replay: Sequence[dict[str, torch.Tensor]] = (),
        evaluator: Callable[[np.ndarray, bool], dict[str, np.ndarray]] | None = None,
        domain: str = "inside",
        reach: str = "inside",
    ) -> None:
        for name, value in (("domain", domain), ("reach", reach)):
            if value not in ("inside", "warn", "ignore"):
                raise ValueError(f"{name} must be 'inside', 'warn' or 'ignore', got {value!r}")
        self.domain = domain
        self.reach = reach
        self.scene = scene
        self.beta = beta
        self.model = model
        self.gradient_model = model.for_gradients()
        self.encoding = encoding
        self.measures = list(measures)
        self.objective = TaskObjective.from_scene(scene, beta) if objective is None else objective
        self.temperature = float(temperature)
        self.constraint_weight = float(constraint_weight)
        if chunk_size is not None and chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self.chunk_size = chunk_size
        worst = sum(g.weight * len(g.valid) for g in self.objective.groups) * len(self.objective.fractions)
        self.floor = -self.objective.penalty * worst - 1.0
        self.evaluations = 0
        self.log: list[dict[str, torch.Tensor]] = []
        self.replay: list[dict[str, torch.Tensor]] = list(replay)
        self.evaluator = evaluator

    def definition(self) -> LayoutProblem:
        """A new problem with this one's definition and no record, replay or evaluator (what Dask workers get)."""
        return self.running()

    def running(self, replay: Sequence[dict[str, torch.Tensor]] = (),
                evaluator: Callable[[np.ndarray, bool], dict[str, np.ndarray]] | None = None) -> LayoutProblem:
        """A new problem with this one's definition, an empty record, and the given replay and evaluator."""
        return LayoutProblem(self.scene, self.model, self.encoding, self.measures, self.temperature,
                             self.constraint_weight, self.chunk_size, self.beta, self.objective, replay, evaluator,
                             self.domain, self.reach)

    def _model_constraints(self) -> list[Callable[[SceneBatch, HumanModel], torch.Tensor]]:
        """The constraints of the human model in force, each a layout's share ``(B,)`` that breaks it: the
        planned reaches outside the model's domain, the goal items beyond the arm's reach."""
        constraints: list[Callable[[SceneBatch, HumanModel], torch.Tensor]] = []
        if self.domain == "inside" and self.model.domain is not None:
            constraints.append(self.objective.outside_domain)
        if self.reach == "inside" and self.model.has_arm:
            constraints.append(self.objective.out_of_reach)
        return constraints

    def _replayed(self, solutions: np.ndarray, jacobian: bool) -> dict[str, torch.Tensor] | None:
        """The next recorded call, checked against ``solutions``; ``None`` once the record is used up."""
        if not self.replay:
            return None
        call = self.replay.pop(0)
        recorded = call["solutions"].numpy()
        if recorded.shape != solutions.shape or not np.allclose(recorded, solutions, rtol=0, atol=1e-12) or \
                (jacobian != ("jacobian" in call)):
            raise ReplayMismatch("the checkpoint does not match this search (another config, seed or version)")
        return call

    def _record(self, solutions: np.ndarray, results: dict[str, np.ndarray]) -> None:
        self.evaluations += len(solutions)
        # Copies: pyribs normalises Jacobians in place, and the record must hold what was computed.
        entry = {"solutions": torch.as_tensor(solutions).clone()}
        entry.update({k: torch.as_tensor(v).clone() for k, v in results.items()})
        self.log.append(entry)

    def _call(self, solutions: np.ndarray, jacobian: bool) -> dict[str, np.ndarray]:
        """Results of a call: replayed from the record, else from the evaluator or this process; recorded."""
        solutions = np.asarray(solutions, dtype=np.float64)
        call = self._replayed(solutions, jacobian)
        if call is not None:
            results = {k: v.numpy().copy() for k, v in call.items() if k != "solutions"}
        elif self.evaluator is not None:
            results = self.evaluator(solutions, jacobian)
        else:
            results = self.compute(solutions, jacobian)
        self._record(solutions, results)
        return results

    def values(self, solutions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact objective ``(B,)``, measures ``(B, m)`` and feasibility ``(B,)`` of solutions ``(B, n)``."""
        r = self._call(solutions, jacobian=False)
        return r["objective"], r["measures"], r["feasible"]

    def values_and_jacobians(self, solutions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`values`, plus ``(B, 1 + m, n)`` Jacobians of :meth:`smooth_values`."""
        r = self._call(solutions, jacobian=True)
        return r["objective"], r["measures"], r["jacobian"], r["feasible"]

    def compute(self, solutions: np.ndarray, jacobian: bool = False) -> dict[str, np.ndarray]:
        """Evaluate solutions in this process, without replaying or recording.

        The batch is computed in pieces of :attr:`chunk_size` layouts (all
        at once when it is ``None``). A layout's results depend on the
        piece it is computed with only through batch-wide padding (node
        and edge counts), at the last bit; the shortest-path model's results
        stay within 1e-12, but a learned model's optimiser can carry such a
        bit to another local optimum, so equal pieces give equal results
        (:mod:`legibml.search.distributed`).

        Args:
            solutions: ``(B, n)`` solution vectors.
            jacobian: Also compute the Jacobians of :meth:`smooth_values`.

        Returns:
            ``objective`` ``(B,)``, ``measures`` ``(B, m)``, ``feasible``
            ``(B,)`` and, with ``jacobian``, ``jacobian`` ``(B, 1 + m, n)``.
        """
        parts = [self._compute(piece, jacobian) for piece in self.pieces(solutions)]
        if len(parts) == 1:
            return parts[0]
        return {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}

    def pieces(self, solutions: np.ndarray) -> list[np.ndarray]:
        """The contiguous pieces of :attr:`chunk_size` rows that :meth:`compute` computes one at a time.

        Args:
            solutions: ``(B, n)`` solution vectors.

        Returns:
            The whole batch as one piece when ``chunk_size`` is ``None``.
        """
        solutions = np.asarray(solutions, dtype=np.float64)
        size = self.chunk_size
        if size is None or len(solutions) <= size:
            return [solutions]
        return [solutions[i:i + size] for i in range(0, len(solutions), size)]

    def _compute(self, solutions: np.ndarray, jacobian: bool) -> dict[str, np.ndarray]:
        """:meth:`compute` of one piece, as one tensor computation."""
        x = torch.as_tensor(solutions, dtype=torch.float64)
        feasible = self.encoding.feasible(x.numpy())
        objective = np.full(len(x), self.floor - 1.0)
        rows = np.flatnonzero(feasible)
        with torch.no_grad():
            layouts = self.encoding.decode(x)  # row by row: a selection of it is the selected rows' decoding
            for share in self._model_constraints():  # infeasible where any share is above 0
                if not len(rows):
                    break
                broken = share(layouts.select(torch.as_tensor(rows)), self.model).numpy() > 0
                feasible[rows[broken]] = False
                rows = rows[~broken]
            measures = measure_values(self.measures, layouts, x, smooth=False).numpy()
            if len(rows):  # infeasible layouts score floor - 1 without the human model
                objective[rows] = self.objective(layouts.select(torch.as_tensor(rows)), self.model).numpy()
        objective = np.where(np.isfinite(objective), objective, self.floor - 1.0)
        results = {"objective": objective, "measures": measures, "feasible": feasible}
        if jacobian:
            results["jacobian"] = self._jacobian(x)
        return results

    def smooth_values(self, solutions: torch.Tensor) -> torch.Tensor:
        """``(B, 1 + m)``: the smooth objective minus the constraint penalty, and the smooth measures.

        Differentiable in ``solutions`` ``(B, n)``; these are what the
        gradient emitters follow, computed with the model's
        :meth:`~legibml.human.HumanModel.for_gradients` (for a learned
        model, an optimiser run to convergence).
        """
        batch = self.encoding.decode(solutions)
        smooth = self.objective(batch, self.gradient_model, temperature=self.temperature)
        smooth = smooth - self.constraint_weight * self.encoding.violation(batch)
        measures = measure_values(self.measures, batch, solutions, smooth=True)
        return torch.cat([smooth[:, None], measures], 1)

    def _jacobian(self, solutions: torch.Tensor) -> np.ndarray:
        """``(B, 1 + m, n)`` Jacobians of :meth:`smooth_values` (zero where a value is not finite)."""
        x = solutions.clone().requires_grad_(True)
        rows = self.smooth_values(x).unbind(-1)
        jac = []
        for k, row in enumerate(rows):
            safe = torch.where(torch.isfinite(row), row, torch.zeros_like(row))
            (grad,) = torch.autograd.grad(safe.sum(), x, retain_graph=k < len(rows) - 1, allow_unused=True)
            jac.append(torch.zeros_like(x) if grad is None else grad)
        return np.nan_to_num(torch.stack(jac, 1).detach().numpy())
