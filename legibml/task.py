"""Tasks: subtasks with precedence constraints, and the states a task passes through.

A task ``T`` has ``m`` subtasks ``t_1 … t_m``, each reaching one item, and
precedence constraints ``t_i -> t_j`` (``t_i`` must be completed before ``t_j``
begins). At every point of the task the *valid goals* 𝒢 are the subtasks not
yet done whose predecessors are all done (Tung et al. 2023, Sec. 3.2).

Tung et al.'s objective (eq. 4) sums over every valid ordering of the task. This
module never enumerates orderings for that: a *state* is the set of completed
subtasks (a down-set of the precedence order, held as a bitmask), and every
valid ordering passing through a state contributes the same term there. The
number of orderings through a state is ``prefixes(done) × completions(done)``,
both counted by dynamic programming over down-sets (docs/architecture.md, idea 1). When
the human starts each subtask from the previous goal, the state also carries
the last completed subtask.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from enum import Enum
from fractions import Fraction

from legibml.errors import ConfigError


#: The most reachable sets of completed subtasks a task may have. The objective's work grows with
#: them: 2^m for m subtasks without precedence (14 took 55 s and 0.9 GB when issue 14 measured it).
MAX_DOWN_SETS = 4096

#: The most states (a set of completed subtasks, with ``previous-goal`` also the last one) a task may have:
#: 12 subtasks without precedence starting from the previous goal have 24,565, and took 42 s and 858 MB to
#: score one layout when issue 36 measured it (about 1.7 ms and 35 kB a state).
MAX_STATES = 8192

#: Seconds and megabytes that scoring one layout takes per state (as :data:`MAX_STATES` was measured).
STATE_SECONDS, STATE_MEGABYTES = 1.7e-3, 0.035


class StartMode(str, Enum):
    """Where the human starts each subtask.

    Attributes:
        FIXED: Always from the workspace start (hand rest, repository).
        PREVIOUS_GOAL: From the item reached by the previous subtask (the
            workspace start for the first subtask).
    """

    FIXED = "fixed"
    PREVIOUS_GOAL = "previous-goal"


class Turns(str, Enum):
    """Who takes the task's steps.

    Attributes:
        HUMAN: Every step is the human's (Tung et al.'s eq. 4 as written).
        ALTERNATE: The human and the robot take turns (Tung et al.'s tabletop
            study: "leader-follower, turn-taking"); only the human's steps are scored.
    """

    HUMAN = "human"
    ALTERNATE = "alternate"


class RobotPolicy(str, Enum):
    """How the robot picks its subtask on its turns, which weights the orderings.

    Attributes:
        ANY: Every valid ordering counts once, as in eq. 4.
        UNIFORM: The robot picks uniformly among the valid subtasks, so an
            ordering counts with the probability of the robot's choices in it.
    """

    ANY = "any"
    UNIFORM = "uniform"


@dataclass(frozen=True)
class TurnTaking:
    """Who acts when, and how the robot chooses.

    Attributes:
        turns: :class:`Turns`.
        first: ``"human"`` or ``"robot"``: who takes the first step (with
            alternating turns).
        robot_policy: :class:`RobotPolicy`.
    """

    turns: Turns = Turns.HUMAN
    first: str = "human"
    robot_policy: RobotPolicy = RobotPolicy.ANY

    def __post_init__(self) -> None:
        object.__setattr__(self, "turns", Turns(self.turns))
        object.__setattr__(self, "robot_policy", RobotPolicy(self.robot_policy))
        if self.first not in ("human", "robot"):
            raise ValueError(f"first must be 'human' or 'robot', got {self.first!r}")

    def human_moves(self, steps_done: int) -> bool:
        """Whether the step after ``steps_done`` completed subtasks is the human's."""
        if self.turns is Turns.HUMAN:
            return True
        return (steps_done % 2 == 0) == (self.first == "human")


@dataclass(frozen=True)
class TaskState:
    """A state of the task, with the number of valid orderings through it.

    Attributes:
        done: Bitmask of completed subtasks (bit ``i`` set when subtask ``i``
            is done).
        last: Index of the subtask completed last, or ``-1`` for the start of
            the task or when the start mode is fixed.
        valid: Bitmask of the valid goals 𝒢 at this state (never empty).
        weight: Number of valid orderings of the task that pass through this
            state (with ``last`` completed last, when it is set); with a
            robot policy other than ``any``, their total probability weight.
    """

    done: int
    last: int
    valid: int
    weight: int | float


class Task:
    """Subtasks with precedence constraints.

    Args:
        subtasks: Item ids, one per subtask, all distinct.
        precedence: Chains ``[a, b, …]`` meaning ``a`` before ``b`` before
            …; a pair is the usual constraint ``a -> b``.
        source: The file the task came from, named in errors.
        field: The field prefix of the task in that file, named in errors.

    Raises:
        ConfigError: A duplicate or unknown subtask, a chain of fewer than two
            subtasks, or a precedence cycle (the cycle is named).
    """

    def __init__(
        self,
        subtasks: Sequence[str],
        precedence: Sequence[Sequence[str]] = (),
        *,
        source: str = "<task>",
        field: str = "task",
    ) -> None:
        self.subtasks: tuple[str, ...] = tuple(subtasks)
        if not self.subtasks:
            raise ConfigError(source, f"{field}.subtasks", "expected at least one subtask")
        index: dict[str, int] = {}
        for i, name in enumerate(self.subtasks):
            if name in index:
                raise ConfigError(
                    source, f"{field}.subtasks[{i}]", f"duplicate subtask {name!r} (each item is reached once)"
                )
            index[name] = i
        self.index = index
        edges: set[tuple[int, int]] = set()
        for k, chain in enumerate(precedence):
            if len(chain) < 2:
                raise ConfigError(
                    source, f"{field}.precedence[{k}]", f"expected a chain of at least 2 subtasks, got {list(chain)!r}"
                )
            for j, name in enumerate(chain):
                if name not in index:
                    raise ConfigError(
                        source,
                        f"{field}.precedence[{k}][{j}]",
                        f"unknown subtask {name!r} (expected one of: {', '.join(map(repr, self.subtasks))})",
                    )
            for a, b in zip(chain[:-1], chain[1:]):
                if a == b:
                    raise ConfigError(source, f"{field}.precedence[{k}]", f"subtask {a!r} cannot precede itself")
                edges.add((index[a], index[b]))
        self.edges: frozenset[tuple[int, int]] = frozenset(edges)
        self.predecessors: tuple[int, ...] = tuple(
            sum(1 << a for a, b2 in edges if b2 == b) for b in range(len(self.subtasks))
        )
        cycle = self._find_cycle()
        if cycle:
            names = " -> ".join(self.subtasks[i] for i in cycle + [cycle[0]])
            raise ConfigError(source, f"{field}.precedence", f"precedence cycle {names} (expected an acyclic order)")
        self._prefixes: dict[int, int] = {}
        self._completions: dict[int, int] = {}
        down_sets = self._reachable_sets(MAX_DOWN_SETS)
        if down_sets is None:
            raise ConfigError(source, f"{field}.precedence",
                              f"the task has more than {MAX_DOWN_SETS} sets of completed subtasks (its objective "
                              f"would take minutes and gigabytes: {self.size} subtasks with this precedence; without "
                              f"any there are 2^{self.size}); add precedence or split the task")
        self._down_sets: list[int] = down_sets

    @property
    def size(self) -> int:
        """Number of subtasks ``m``."""
        return len(self.subtasks)

    @property
    def full(self) -> int:
        """Bitmask with every subtask done."""
        return (1 << self.size) - 1

    def valid_goals(self, done: int) -> int:
        """Bitmask of the subtasks not in ``done`` whose predecessors are all in ``done``."""
        return sum(
            1 << i
            for i, pred in enumerate(self.predecessors)
            if not (done >> i) & 1 and pred & ~done == 0
        )

    def _find_cycle(self) -> list[int]:
        """Return one precedence cycle as a list of subtask indices, or ``[]``."""
        successors: dict[int, list[int]] = {i: [] for i in range(self.size)}
        for a, b in sorted(self.edges):
            successors[a].append(b)
        colour = [0] * self.size  # 0 unseen, 1 on the stack, 2 finished
        stack: list[int] = []

        def visit(u: int) -> list[int]:
            colour[u] = 1
            stack.append(u)
            for v in successors[u]:
                if colour[v] == 1:
                    return stack[stack.index(v):]
                if colour[v] == 0:
                    found = visit(v)
                    if found:
                        return found
            stack.pop()
            colour[u] = 2
            return []

        for u in range(self.size):
            if colour[u] == 0:
                found = visit(u)
                if found:
                    return list(found)
        return []

    def down_sets(self) -> list[int]:
        """All reachable sets of completed subtasks, as bitmasks, in order of size."""
        return list(self._down_sets)

    def _reachable_sets(self, limit: int) -> list[int] | None:
        """The reachable sets of completed subtasks, layer by layer; ``None`` once there are more than ``limit``."""
        layer = {0}
        out: list[int] = []
        while layer:
            out.extend(sorted(layer))
            if len(out) > limit:
                return None
            layer = {done | (1 << i) for done in layer for i in mask_indices(self.valid_goals(done))}
        return out

    def prefixes(self, done: int) -> int:
        """Number of valid orderings of the subtasks in the down-set ``done``."""
        if done not in self._prefixes:
            for mask in self.down_sets():
                if mask == 0:
                    self._prefixes[0] = 1
                    continue
                self._prefixes[mask] = sum(
                    self._prefixes[mask & ~(1 << i)] for i in mask_indices(mask) if self._is_last_possible(mask, i)
                )
        return self._prefixes[done]

    def completions(self, done: int) -> int:
        """Number of valid orderings of the subtasks not in ``done``, given ``done``."""
        if done not in self._completions:
            for mask in reversed(self.down_sets()):
                valid = self.valid_goals(mask)
                self._completions[mask] = 1 if valid == 0 else sum(
                    self._completions[mask | (1 << i)] for i in mask_indices(valid)
                )
        return self._completions[done]

    def state_count(self, mode: StartMode | str = StartMode.FIXED) -> int:
        """Number of states :meth:`states` gives with the human taking every step (without building them)."""
        mode = StartMode(mode)
        count = 0
        for done in self.down_sets():
            if self.valid_goals(done) == 0:
                continue
            if mode is StartMode.FIXED or done == 0:
                count += 1
            else:
                count += sum(1 for last in mask_indices(done) if self._is_last_possible(done, last))
        return count

    def _is_last_possible(self, done: int, i: int) -> bool:
        """Whether subtask ``i`` can be the last completed of ``done`` (no successor of it is done)."""
        return all(not (done >> b) & 1 for a, b in self.edges if a == i)

    def count_orderings(self) -> int:
        """Number of valid orderings of the whole task."""
        return self.completions(0)

    def states(self, mode: StartMode | str = StartMode.FIXED, turns: TurnTaking | None = None) -> list[TaskState]:
        """The states at which the human chooses a next subtask, with weights.

        With turn-taking only the human's steps are states here; a state's
        weight counts the orderings (or, with a robot policy, their
        probability) that pass through it: a forward sum over the ways to
        reach ``done`` times a backward sum over the ways to finish, each by
        dynamic programming over down-sets, where a robot step with the
        ``uniform`` policy counts ``1 / |𝒢|``.

        Args:
            mode: Where each subtask starts; with ``previous-goal`` a state
                also records the last completed subtask.
            turns: Who takes which step (default: the human every step).

        Returns:
            One :class:`TaskState` per (down-set, last subtask) with at least
            one valid goal at a human step. Summing ``weight × f(state)`` over
            them equals summing ``weight(o) × f`` over every human step of
            every valid ordering ``o``.
        """
        mode = StartMode(mode)
        turns = TurnTaking() if turns is None else turns
        forward: Callable[[int], int | Fraction]
        backward: Callable[[int], int | Fraction]
        if turns.turns is Turns.HUMAN or turns.robot_policy is RobotPolicy.ANY:
            forward, backward = self.prefixes, self.completions
        else:
            forward, backward = self._weighted_counts(turns)
        out: list[TaskState] = []
        for done in self.down_sets():
            valid = self.valid_goals(done)
            if valid == 0 or not turns.human_moves(done.bit_count()):
                continue
            rest = backward(done)
            if mode is StartMode.FIXED or done == 0:
                out.append(TaskState(done, -1, valid, _plain(forward(done) * rest)))
                continue
            for last in mask_indices(done):
                if self._is_last_possible(done, last):
                    before = done & ~(1 << last)
                    out.append(TaskState(done, last, valid, _plain(forward(before) * self._step(before, turns) * rest)))
        return out

    def _step(self, done: int, turns: TurnTaking) -> Fraction:
        """The weight of one step taken at ``done``: ``1 / |𝒢|`` for a uniform robot's step, else 1."""
        if turns.robot_policy is RobotPolicy.UNIFORM and not turns.human_moves(done.bit_count()):
            return Fraction(1, self.valid_goals(done).bit_count())
        return Fraction(1)

    def _weighted_counts(self, turns: TurnTaking) -> tuple[Callable[[int], Fraction], Callable[[int], Fraction]]:
        """Forward and backward sums of step weights over down-sets (exact fractions)."""
        sets = self.down_sets()
        forward: dict[int, Fraction] = {0: Fraction(1)}
        for mask in sets[1:]:
            forward[mask] = sum((forward[mask & ~(1 << i)] * self._step(mask & ~(1 << i), turns)
                                 for i in mask_indices(mask) if self._is_last_possible(mask, i)), Fraction(0))
        backward: dict[int, Fraction] = {}
        for mask in reversed(sets):
            valid = self.valid_goals(mask)
            backward[mask] = Fraction(1) if valid == 0 else self._step(mask, turns) * sum(
                (backward[mask | (1 << i)] for i in mask_indices(valid)), Fraction(0))
        return forward.__getitem__, backward.__getitem__

    def orderings(self) -> Iterator[tuple[int, ...]]:
        """Every valid ordering, as tuples of subtask indices (exponential: for references and tests)."""

        def extend(done: int, prefix: tuple[int, ...]) -> Iterator[tuple[int, ...]]:
            valid = self.valid_goals(done)
            if valid == 0:
                yield prefix
                return
            for i in mask_indices(valid):
                yield from extend(done | (1 << i), prefix + (i,))

        yield from extend(0, ())

    def __repr__(self) -> str:
        pairs = ", ".join(f"{self.subtasks[a]}->{self.subtasks[b]}" for a, b in sorted(self.edges))
        return f"Task({list(self.subtasks)!r}, [{pairs}])"


def _plain(weight: int | Fraction) -> int | float:
    """A weight as an ``int`` when whole, else a ``float``."""
    weight = Fraction(weight)
    return int(weight) if weight.denominator == 1 else float(weight)


def mask_indices(mask: int) -> list[int]:
    """Indices of the set bits of a subtask bitmask, ascending."""
    out = []
    i = 0
    while mask:
        if mask & 1:
            out.append(i)
        mask >>= 1
        i += 1
    return out
