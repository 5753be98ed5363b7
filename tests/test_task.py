"""Tasks: precedence validation, valid goals, and the state weights against enumeration."""

from __future__ import annotations

import itertools
from fractions import Fraction
from math import factorial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legibml.errors import ConfigError
from legibml.task import StartMode, Task, TurnTaking, mask_indices


def random_dag(rng: np.random.Generator, m: int, p: float) -> list[list[str]]:
    """Edges of a random DAG over subtasks 't0'..'t{m-1}' (edges go forward in a random order)."""
    order = rng.permutation(m)
    return [[f"t{order[i]}", f"t{order[j]}"] for i in range(m) for j in range(i + 1, m) if rng.random() < p]


def brute_orderings(task: Task) -> list[tuple[int, ...]]:
    """Valid orderings by filtering all permutations (the seed's indicator read literally)."""
    pos = lambda perm: {x: i for i, x in enumerate(perm)}  # noqa: E731
    return [perm for perm in itertools.permutations(range(task.size))
            if all(pos(perm)[a] < pos(perm)[b] for a, b in task.edges)]


def test_three_chains_of_four_count() -> None:
    names = [f"s{i}" for i in range(12)]
    task = Task(names, [names[0:4], names[4:8], names[8:12]])
    assert task.count_orderings() == factorial(12) // factorial(4) ** 3 == 34650
    assert len(task.down_sets()) == 5 ** 3


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(st.integers(1, 7), st.floats(0.0, 0.6), st.integers(0, 2**31 - 1))
def test_weights_equal_enumeration(m: int, p: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    task = Task([f"t{i}" for i in range(m)], random_dag(rng, m, p))
    orderings = brute_orderings(task)
    assert sorted(task.orderings()) == sorted(orderings)
    assert task.count_orderings() == len(orderings)
    for mode in StartMode:
        counts: dict[tuple[int, int], int] = {}
        for perm in orderings:
            done, last = 0, -1
            for x in perm:
                key = (done, last if mode is StartMode.PREVIOUS_GOAL else -1)
                counts[key] = counts.get(key, 0) + 1
                done |= 1 << x
                last = x
        states = {(s.done, s.last): s for s in task.states(mode)}
        assert {k: s.weight for k, s in states.items()} == counts
        for s in states.values():
            assert s.valid == task.valid_goals(s.done) != 0


def test_valid_goals() -> None:
    task = Task(["a", "b", "c"], [["a", "b", "c"]])
    assert mask_indices(task.valid_goals(0)) == [0]
    assert mask_indices(task.valid_goals(0b001)) == [1]
    assert task.valid_goals(0b111) == 0


def test_cycle_is_named() -> None:
    with pytest.raises(ConfigError, match=r"scene.toml: task.precedence: precedence cycle a -> b -> c -> a"):
        Task(["a", "b", "c"], [["a", "b"], ["b", "c"], ["c", "a"]], source="scene.toml")


@pytest.mark.parametrize(
    ("subtasks", "precedence", "pattern"),
    [
        (["a", "a"], [], r"task.subtasks\[1\]: duplicate subtask 'a'"),
        (["a", "b"], [["a", "x"]], r"task.precedence\[0\]\[1\]: unknown subtask 'x' \(expected one of: 'a', 'b'\)"),
        (["a", "b"], [["a"]], r"task.precedence\[0\]: expected a chain of at least 2"),
        (["a", "b"], [["a", "a"]], r"cannot precede itself"),
        ([], [], r"task.subtasks: expected at least one subtask"),
    ],
)
def test_bad_tasks(subtasks: list[str], precedence: list[list[str]], pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        Task(subtasks, precedence)


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("first", ["human", "robot"])
@pytest.mark.parametrize("policy", ["any", "uniform"])
def test_turn_taking_weights_equal_brute_force(seed: int, first: str, policy: str) -> None:
    """Σ weight × f over the DP's states equals Σ over orderings of P(robot's choices) × f at the human's steps."""
    rng = np.random.default_rng(100 + seed)
    m = int(rng.integers(2, 7))
    task = Task([f"t{i}" for i in range(m)], random_dag(rng, m, 0.3))
    turns = TurnTaking("alternate", first, policy)
    for mode in StartMode:
        expected: dict[tuple[int, int], Fraction] = {}
        for perm in brute_orderings(task):
            done, last, weight, human_steps = 0, -1, Fraction(1), []
            for step, x in enumerate(perm):
                human = (step % 2 == 0) == (first == "human")
                if human:
                    human_steps.append((done, last if mode is StartMode.PREVIOUS_GOAL else -1))
                elif policy == "uniform":
                    weight /= task.valid_goals(done).bit_count()
                done |= 1 << x
                last = x
            for key in human_steps:
                expected[key] = expected.get(key, Fraction(0)) + weight
        states = {(s.done, s.last): s.weight for s in task.states(mode, turns)}
        assert set(states) == set(expected)
        for key, value in expected.items():
            assert states[key] == pytest.approx(float(value), rel=1e-12)


def test_every_step_the_humans_is_the_plain_count() -> None:
    task = Task(["a", "b", "c", "d"], [["a", "c"], ["b", "d"]])
    plain = task.states()
    assert task.states(turns=TurnTaking()) == plain
    assert task.states(turns=TurnTaking("human", "robot", "uniform")) == plain
    with pytest.raises(ValueError, match="first must be 'human' or 'robot'"):
        TurnTaking("alternate", "nobody")


def test_a_task_with_too_many_states_is_refused_before_any_work() -> None:
    names = [f"t{i}" for i in range(13)]
    with pytest.raises(ConfigError, match=r"x.toml: task.precedence: the task has more than 4096 sets"):
        Task(names, [], source="x.toml")  # 2^13 down-sets
    assert Task(names[:12], []).count_orderings() == factorial(12)  # 2^12: at the limit
    chain = [f"c{i}" for i in range(40)]
    assert Task(chain, [chain]).count_orderings() == 1  # long, but 41 down-sets
