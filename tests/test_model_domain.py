"""A learned model knows the extent of its training data and says when it is used outside it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from legibml.datasets import Trajectory, TrajectoryDataset
from legibml.human import ModelDomain


def _dataset(goals: dict[str, list[float]], starts: list[list[float]]) -> TrajectoryDataset:
    trajs = []
    names = list(goals)
    for i, s in enumerate(starts):
        g = np.asarray(goals[names[i % len(names)]])
        line = np.linspace(s, g, 6)
        trajs.append(Trajectory(f"t{i}", np.arange(6) * 0.1, line, names[i % len(names)], f"g{i}"))
    return TrajectoryDataset("toy", tuple(trajs), {k: np.asarray(v) for k, v in goals.items()}, "f", "<memory>")


def test_domain_records_the_training_extent() -> None:
    data = _dataset({"a": [1.0, 0.0], "b": [0.0, 2.0]}, [[0.0, 0.0], [0.0, 0.0]])
    domain = ModelDomain.of(data)
    assert domain.distance == [1.0, 2.0]
    assert domain.offset == [[0.0, 1.0], [0.0, 2.0]]
    assert domain.speed[-1] == pytest.approx(4.0)  # 2 m in 0.5 s
    assert domain.direction == [0.0, 90.0]
    assert ModelDomain.from_json(domain.to_json()) == domain


def test_pairs_outside_the_extent_are_flagged() -> None:
    data = _dataset({"a": [1.0, 0.0], "b": [0.0, 2.0]}, [[0.0, 0.0], [0.0, 0.0]])
    domain = ModelDomain.of(data)
    sources = torch.zeros((4, 2), dtype=torch.float64)
    targets = torch.tensor([[0.7, 0.7], [5.0, 0.0], [0.05, 0.0], [-1.0, -1.0]], dtype=torch.float64)
    assert domain.outside(sources, targets).tolist() == [False, True, True, True]


def test_reach_from_the_shoulder_is_checked() -> None:
    goals = {"a": [0.3, 0.3, 0.0], "b": [-0.2, 0.35, 0.0]}
    data = _dataset(goals, [[0.0, 0.0, 0.0]] * 2)
    domain = ModelDomain.of(data, (0.1, -0.1, 0.3))
    shoulder = torch.tensor([0.1, -0.1, 0.3], dtype=torch.float64)
    inside = torch.tensor([0.25, 0.3, 0.0], dtype=torch.float64)
    assert not domain.outside(torch.zeros(3, dtype=torch.float64), inside, shoulder)
    assert domain.outside(torch.zeros(3, dtype=torch.float64), inside, shoulder + torch.tensor([0.0, -0.3, 0.0],
                                                                                                dtype=torch.float64))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=2, max_size=8))
def test_every_training_pair_is_inside(points) -> None:
    goals = {f"g{i}": list(p) for i, p in enumerate(points) if np.hypot(*p) > 1e-3}
    if not goals:
        return
    data = _dataset(goals, [[0.0, 0.0]] * len(goals))
    domain = ModelDomain.of(data)
    targets = torch.tensor([goals[t.goal] for t in data], dtype=torch.float64)
    assert not domain.outside(torch.zeros_like(targets), targets).any()
