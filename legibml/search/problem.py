"""The search problem: objective, measures and their Jacobians for pyribs solution vectors.

Values stored in the archive are exact: the task legibility objective (seed,
eq. 4) under the human model, and the exact measures. Gradients, for the
gradient-arborescence emitters (CMA-MEGA, CMA-MAEGA), are those of the
smooth surrogates: the smooth EnvLegibility at a temperature, minus a
weighted constraint penalty, and each measure's smooth surrogate. A layout
that breaks a constraint scores below the archive's threshold, so it is
never stored (DESIGN.md, idea 5).
"""

from __future__ import annotations

import numpy as np
import torch

from legibml.human import HumanModel
from legibml.legibility import TaskObjective
from legibml.scene import Scene
from legibml.search.encoding import LayoutEncoding
from legibml.search.measures import measure_values


class LayoutProblem:
    """Objective and measures of layouts of one scene.

    Args:
        scene: The scene (its task and legibility settings).
        model: The human motion model.
        encoding: Solution vectors ↔ layouts.
        measures: Measure names.
        temperature: τ of the smooth EnvLegibility used for gradients.
        constraint_weight: Weight of the constraint penalty in gradients.

    Attributes:
        floor: A value below every feasible objective; infeasible layouts
            score ``floor - 1`` and the archive's threshold is ``floor``.
        evaluations: Number of layouts evaluated so far.
        log: Every call's solutions and results, in order (what a
            checkpoint stores).
        replay: Recorded calls still to be served instead of evaluated
            (a resumed search replays its checkpoint through them).
    """

    def __init__(
        self,
        scene: Scene,
        model: HumanModel,
        encoding: LayoutEncoding,
        measures: list[str],
        temperature: float = 0.05,
        constraint_weight: float = 100.0,
    ) -> None:
        self.scene = scene
        self.model = model
        self.encoding = encoding
        self.measures = list(measures)
        self.objective = TaskObjective.from_scene(scene)
        self.temperature = float(temperature)
        self.constraint_weight = float(constraint_weight)
        worst = sum(g.weight * len(g.valid) for g in self.objective.groups) * len(self.objective.fractions)
        self.floor = -self.objective.penalty * worst - 1.0
        self.evaluations = 0
        self.log: list[dict[str, torch.Tensor]] = []
        self.replay: list[dict[str, torch.Tensor]] = []

    def _replayed(self, solutions: np.ndarray, jacobian: bool) -> dict[str, torch.Tensor] | None:
        """The next recorded call, checked against ``solutions``; ``None`` once the record is used up."""
        if not self.replay:
            return None
        call = self.replay.pop(0)
        recorded = call["solutions"].numpy()
        if recorded.shape != solutions.shape or not np.allclose(recorded, solutions, rtol=0, atol=1e-12) or \
                (jacobian != ("jacobian" in call)):
            raise RuntimeError("the checkpoint does not match this search (another config, seed or version)")
        return call

    def _record(self, solutions: np.ndarray, **results: np.ndarray | torch.Tensor) -> None:
        self.evaluations += len(solutions)
        # Copies: pyribs normalises Jacobians in place, and the record must hold what was computed.
        entry = {"solutions": torch.as_tensor(np.asarray(solutions, dtype=np.float64)).clone()}
        entry.update({k: torch.as_tensor(v).clone() for k, v in results.items()})
        self.log.append(entry)

    def values(self, solutions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact objective ``(B,)``, measures ``(B, m)`` and feasibility ``(B,)`` of solutions ``(B, n)``."""
        call = self._replayed(np.asarray(solutions, dtype=np.float64), jacobian=False)
        if call is not None:
            self._record(solutions, objective=call["objective"], measures=call["measures"], feasible=call["feasible"])
            return call["objective"].numpy().copy(), call["measures"].numpy().copy(), call["feasible"].numpy().copy()
        objective, measures, feasible = self._evaluate(solutions)
        self._record(solutions, objective=objective, measures=measures, feasible=feasible)
        return objective, measures, feasible

    def _evaluate(self, solutions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = torch.as_tensor(solutions, dtype=torch.float64)
        feasible = self.encoding.feasible(np.asarray(solutions, dtype=np.float64))
        with torch.no_grad():
            batch = self.encoding.decode(x)
            objective = self.objective(batch, self.model).numpy()
            measures = measure_values(self.measures, batch, x, smooth=False).numpy()
        objective = np.where(feasible & np.isfinite(objective), objective, self.floor - 1.0)
        return objective, measures, feasible

    def smooth_values(self, solutions: torch.Tensor) -> torch.Tensor:
        """``(B, 1 + m)``: the smooth objective minus the constraint penalty, and the smooth measures.

        Differentiable in ``solutions`` ``(B, n)``; these are what the
        gradient emitters follow.
        """
        batch = self.encoding.decode(solutions)
        smooth = self.objective(batch, self.model, temperature=self.temperature)
        smooth = smooth - self.constraint_weight * self.encoding.violation(batch)
        measures = measure_values(self.measures, batch, solutions, smooth=True)
        return torch.cat([smooth[:, None], measures], 1)

    def values_and_jacobians(self, solutions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`values`, plus ``(B, 1 + m, n)`` Jacobians of :meth:`smooth_values`."""
        call = self._replayed(np.asarray(solutions, dtype=np.float64), jacobian=True)
        if call is not None:
            self._record(solutions, **{k: v for k, v in call.items() if k != "solutions"})
            return (call["objective"].numpy().copy(), call["measures"].numpy().copy(),
                    call["jacobian"].numpy().copy(), call["feasible"].numpy().copy())
        objective, measures, feasible = self._evaluate(solutions)
        x = torch.as_tensor(solutions, dtype=torch.float64).clone().requires_grad_(True)
        rows = self.smooth_values(x).unbind(-1)
        jac = []
        for k, row in enumerate(rows):
            safe = torch.where(torch.isfinite(row), row, torch.zeros_like(row))
            (grad,) = torch.autograd.grad(safe.sum(), x, retain_graph=k < len(rows) - 1, allow_unused=True)
            jac.append(torch.zeros_like(x) if grad is None else grad)
        jacobian = np.nan_to_num(torch.stack(jac, 1).detach().numpy())
        self._record(solutions, objective=objective, measures=measures, feasible=feasible, jacobian=jacobian)
        return objective, measures, jacobian, feasible
