"""The task objective when the barriers change with the task's progress (a scene's ``[[schedule]]``).

A state's barriers change only that state's terms of the objective (seed,
eq. 4): EnvLegibility at a state depends on its start, its valid goals and
the obstacles shown while the human moves from there. So the objective of a
schedule splits over the sets of completed subtasks: the sets are
partitioned by the barriers they show (:meth:`legibml.scene.Schedule.classes`),
each part is scored by :meth:`TaskObjective.for_states` with its own
barriers, and the parts add (docs/architecture.md, idea 9). A schedule
whose every state shows the same barriers is one part, the static
objective itself.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence

from torch import Tensor

from legibml.human import HumanModel, PlannedTrajectories
from legibml.legibility.objective import Evaluation, TaskObjective
from legibml.scene import Scene, SceneBatch


class ScheduleObjective:
    """The task objective with each part of the task states scored under its own barriers.

    Args:
        objective: The objective over every task state.
        parts: Disjoint collections of sets of completed subtasks (bitmasks)
            covering every task state; part ``i`` is scored on batch ``i``.
    """

    def __init__(self, objective: TaskObjective, parts: Sequence[Collection[int]]) -> None:
        everything = set(objective.task.down_sets())
        seen: set[int] = set()
        for part in parts:
            if seen & set(part):
                raise ValueError("the parts of a schedule objective must be disjoint")
            seen |= set(part)
        if seen != everything:
            raise ValueError(f"the parts cover {len(seen)} of the task's {len(everything)} sets of completed subtasks")
        self.objective = objective
        self._done = [frozenset(part) for part in parts]
        self.parts = [objective if set(part) == everything else objective.for_states(part) for part in parts]

    def with_draws(self, draws: int | None, draw_seed: int | None = None) -> ScheduleObjective:
        """This objective with other draws (``None``: the exact objective) and, if given, another seed
        (:meth:`TaskObjective.with_draws`)."""
        return ScheduleObjective(self.objective.with_draws(draws, draw_seed), self._done)

    @classmethod
    def from_scene(cls, scene: Scene, beta: float | None = None) -> tuple[ScheduleObjective, list[SceneBatch]]:
        """The objective of a scene's schedule and one batch of one layout per part.

        Args:
            scene: The scene (its ``[[schedule]]``; without one, a single part).
            beta: As :meth:`TaskObjective.from_scene`.

        Returns:
            The objective and, per part, the scene showing that part's barriers as a batch.
        """
        classes = scene.schedule.classes()
        objective = cls(TaskObjective.from_scene(scene, beta), [done for done, _ in classes])
        return objective, [shown.to_batch() for _, shown in classes]

    def evaluate(
        self,
        batches: Sequence[SceneBatch],
        model: HumanModel,
        temperature: float | None = None,
        observed: Callable[[PlannedTrajectories], PlannedTrajectories] | None = None,
    ) -> Evaluation:
        """Score layouts whose barriers change with the task state.

        Args:
            batches: Per part, the ``B`` layouts showing that part's barriers
                (the same items in every batch).
            model: As :meth:`TaskObjective.evaluate`.
            temperature: As :meth:`TaskObjective.evaluate`.
            observed: As :meth:`TaskObjective.evaluate`.

        Returns:
            The parts' evaluations concatenated (:meth:`Evaluation.concat`):
            the objective is their sum, the breakdown lists every part's
            state groups. Parts without a scored state (only the finished
            task, or only the robot's turns) are left out.
        """
        if len(batches) != len(self.parts):
            raise ValueError(f"expected {len(self.parts)} batches, one per part, got {len(batches)}")
        scored = [(part, batch) for part, batch in zip(self.parts, batches) if part.groups]
        return Evaluation.concat([part.evaluate(batch, model, temperature, observed) for part, batch in scored])

    def __call__(self, batches: Sequence[SceneBatch], model: HumanModel) -> Tensor:
        """``(B,)`` the objective (see :meth:`evaluate`)."""
        return self.evaluate(batches, model).objective
