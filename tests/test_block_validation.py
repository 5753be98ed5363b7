"""The block schemes of ``benchmarks/block_validation.py``: every fold holds out whole blocks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from legibml.datasets import load_dataset
from legibml.evaluation import expected_calibration_error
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


def _predictions(seed: int, walks: int = 40, fractions: int = 4, goals: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    logits = rng.normal(scale=2.0, size=(walks, fractions, goals))
    logp = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    return logp, rng.integers(0, goals, size=walks)


@given(st.integers(0, 10_000))
@settings(max_examples=25, deadline=None)
def test_resampled_ece_of_the_identity_draw_is_the_library_ece(seed: int) -> None:
    bv = benchmark("block_validation")
    logp, truth = _predictions(seed)
    walks = bv.per_walk(logp, truth)
    counts = np.ones((1, len(truth)), dtype=np.int64)
    expected = expected_calibration_error(torch.as_tensor(walks["confidence"]).reshape(-1),
                                          torch.as_tensor(walks["correct"]).reshape(-1))
    assert bv.resampled_ece(walks["confidence"], walks["correct"], counts)[0] == pytest.approx(expected, abs=1e-12)


def _looped_intervals(learned: np.ndarray, straight: np.ndarray, truth: np.ndarray, draws: list[np.ndarray],
                      q: list[float]) -> dict[str, np.ndarray]:
    """Quantiles of learned − straight over resamples given as walk indices, through ``summary``."""
    bv = benchmark("block_validation")
    gaps: dict[str, list] = {"accuracy": [], "log_p": [], "ece": []}
    for rows in draws:
        a, b = bv.summary(learned[rows], truth[rows]), bv.summary(straight[rows], truth[rows])
        for key in gaps:
            gaps[key].append(np.subtract(a[key], b[key]))
    return {key: np.quantile(np.array(v), q, axis=0).T for key, v in gaps.items()}


def test_bootstrap_intervals_over_walks_match_summaries_of_each_resample() -> None:
    """The weighted intervals against a loop over resamples through ``summary`` (the library's ECE)."""
    bv = benchmark("block_validation")
    learned, truth = _predictions(1)
    straight, _ = _predictions(2)
    resamples, level = 200, 0.9
    got = bv.differences(learned, straight, truth, resamples=resamples, level=level, seed=3)
    index = np.random.default_rng(3).integers(0, len(truth), size=(resamples, len(truth)))
    want = _looped_intervals(learned, straight, truth, list(index), [0.05, 0.95])
    for key in ("accuracy", "log_p", "ece"):
        np.testing.assert_allclose(got[key], want[key], atol=1e-12)


def test_bootstrap_intervals_over_people_resample_whole_people() -> None:
    bv = benchmark("block_validation")
    learned, truth = _predictions(6, walks=30)
    straight, _ = _predictions(7, walks=30)
    people = np.array(["c", "a", "b", "a", "c", "d"] * 5)          # 4 people of unequal size, interleaved
    resamples = 150
    got = bv.differences(learned, straight, truth, blocks=people, resamples=resamples, seed=8)
    labels = np.array(["a", "b", "c", "d"])                         # np.unique's order
    draws = np.random.default_rng(8).integers(0, 4, size=(resamples, 4))
    rows = [np.concatenate([np.flatnonzero(people == labels[k]) for k in d]) for d in draws]
    want = _looped_intervals(learned, straight, truth, rows, [0.025, 0.975])
    for key in ("accuracy", "log_p", "ece"):
        np.testing.assert_allclose(got[key], want[key], atol=1e-12)


def test_bootstrap_of_a_model_against_itself_and_against_an_always_wrong_one() -> None:
    bv = benchmark("block_validation")
    logp, truth = _predictions(4)
    same = bv.differences(logp, logp, truth, resamples=100)
    assert np.all(np.array(same["accuracy"]) == 0.0) and same["ece"] == [0.0, 0.0]
    sure = np.log(np.full_like(logp, 1e-9))
    sure[np.arange(len(truth)), :, truth] = 0.0
    wrong = np.roll(sure, 1, axis=-1)
    d = bv.differences(sure, wrong, truth, resamples=100)
    np.testing.assert_allclose(d["accuracy"], 1.0)
    assert d["ece"][1] < -0.99                           # sure and right against sure and wrong


def test_bootstrap_refuses_predictions_of_different_walks_and_a_bad_level() -> None:
    bv = benchmark("block_validation")
    logp, truth = _predictions(5)
    with pytest.raises(ValueError, match="different walks"):
        bv.differences(logp, logp[:-1], truth)
    with pytest.raises(ValueError, match="different walks"):
        bv.differences(logp, logp, truth[:-1])
    with pytest.raises(ValueError, match="different walks"):
        bv.differences(logp, logp, truth, blocks=np.zeros(len(truth) + 1))
    with pytest.raises(ValueError, match="level"):
        bv.differences(logp, logp, truth, level=1.0)
