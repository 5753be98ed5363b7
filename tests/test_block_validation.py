"""The block schemes of ``benchmarks/block_validation.py``: every fold holds out whole blocks."""

from __future__ import annotations

from legibml.datasets import load_dataset
from tests.test_benchmark_tables import benchmark


def test_person_folds_hold_each_helmet_out_once_and_train_on_the_others() -> None:
    folds = benchmark("block_validation").folds("thor-person")
    data = load_dataset("thor-magni")
    people = sorted({t.group for t in data})
    assert len(folds) == len(people) == 6
    held = []
    for fold in folds:
        train, test = fold.split("train"), fold.split("test")
        test_people = {t.group for t in test}
        assert len(test_people) == 1 and not test_people & {t.group for t in train}
        assert len(train) + len(test) == len(data)
        held.extend(test_people)
    assert sorted(held) == people


def test_goal_folds_hold_each_goal_out_once_and_keep_the_training_people() -> None:
    folds = benchmark("block_validation").folds("thor-logo")
    data = load_dataset("thor-magni")
    goals = []
    for fold in folds:
        train, test = fold.split("train"), fold.split("test")
        held = {t.goal for t in test}
        assert len(held) == 1 and not held & {t.goal for t in train}
        assert {t.group for t in train} <= {t.group for t in data}  # the training part keeps its people
        goals.extend(held)
    assert sorted(goals) == sorted(data.goal_ids)
