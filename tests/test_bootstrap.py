"""Paired bootstrap intervals of one model's goal prediction against another's (``legibml.evaluation``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from legibml.bootstrap import paired_bootstrap, resample_counts, resampled_ece
from legibml.evaluation import expected_calibration_error


def _predictions(seed: int, walks: int = 40, fractions: int = 4, goals: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    logits = rng.normal(scale=2.0, size=(walks, fractions, goals))
    logp = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    return logp, rng.integers(0, goals, size=walks)


def _figures(logp: np.ndarray, truth: np.ndarray) -> dict[str, np.ndarray]:
    """Accuracy, mean log P and ECE per fraction and the pooled ECE, the slow way (the library's ECE)."""
    true = logp[np.arange(len(truth)), :, truth]                                   # (N, F)
    correct = np.array([[logp[i, j].argmax() == truth[i] and (logp[i, j] < true[i, j]).sum() == logp.shape[2] - 1
                         for j in range(logp.shape[1])] for i in range(len(truth))])
    confidence = torch.as_tensor(np.exp(logp).max(-1))
    hits = torch.as_tensor(correct)
    return {
        "accuracy": correct.mean(0),
        "log_p": true.mean(0),
        "ece": np.array([expected_calibration_error(confidence[:, j], hits[:, j]) for j in range(logp.shape[1])]),
        "pooled": np.array(expected_calibration_error(confidence.reshape(-1), hits.reshape(-1))),
    }


def _looped(first: np.ndarray, second: np.ndarray, truth: np.ndarray, rows: list[np.ndarray],
            q: list[float]) -> dict[str, np.ndarray]:
    """Quantiles of second − first over resamples given as trajectory indices."""
    gaps: dict[str, list] = {"accuracy": [], "log_p": [], "ece": [], "pooled": []}
    for r in rows:
        a, b = _figures(first[r], truth[r]), _figures(second[r], truth[r])
        for key in gaps:
            gaps[key].append(b[key] - a[key])
    return {key: np.quantile(np.array(v), q, axis=0).T for key, v in gaps.items()}


def _check(got, want: dict[str, np.ndarray]) -> None:
    np.testing.assert_allclose(got.accuracy, want["accuracy"], atol=1e-12)
    np.testing.assert_allclose(got.mean_log_prob, want["log_p"], atol=1e-12)
    np.testing.assert_allclose(got.ece, want["ece"], atol=1e-12)
    np.testing.assert_allclose(got.pooled_ece, want["pooled"], atol=1e-12)


@given(st.integers(0, 10_000))
@settings(max_examples=25, deadline=None)
def test_resampled_ece_of_each_trajectory_once_is_the_library_ece(seed: int) -> None:
    logp, truth = _predictions(seed)
    slow = _figures(logp, truth)
    confidence = np.exp(logp).max(-1)
    correct = logp.argmax(-1) == truth[:, None]
    counts = np.ones((1, len(truth)), dtype=np.int64)
    assert resampled_ece(confidence, correct, counts)[0] == pytest.approx(float(slow["pooled"]), abs=1e-12)


def test_intervals_over_trajectories_match_a_loop_over_resamples() -> None:
    first, truth = _predictions(1)
    second, _ = _predictions(2)
    got = paired_bootstrap(first, second, truth, resamples=200, level=0.9, seed=3)
    rows = list(np.random.default_rng(3).integers(0, len(truth), size=(200, len(truth))))
    _check(got, _looped(first, second, truth, rows, [0.05, 0.95]))
    assert got.units == len(truth) and got.resamples == 200 and got.level == 0.9


def test_intervals_over_blocks_resample_whole_blocks() -> None:
    first, truth = _predictions(6, walks=30)
    second, _ = _predictions(7, walks=30)
    people = np.array(["c", "a", "b", "a", "c", "d"] * 5)          # 4 blocks of unequal size, interleaved
    got = paired_bootstrap(torch.as_tensor(first), torch.as_tensor(second), torch.as_tensor(truth), blocks=people,
                           resamples=150, seed=8)
    labels = np.array(["a", "b", "c", "d"])                         # np.unique's order
    draws = np.random.default_rng(8).integers(0, 4, size=(150, 4))
    rows = [np.concatenate([np.flatnonzero(people == labels[k]) for k in d]) for d in draws]
    _check(got, _looped(first, second, truth, rows, [0.025, 0.975]))
    assert got.units == 4


def test_block_counts_draw_as_many_blocks_as_there_are() -> None:
    blocks = np.array([0, 0, 0, 1, 2, 2])
    counts = resample_counts(blocks, 500, seed=0)
    assert counts.shape == (500, 6)
    assert np.all(counts[:, 0] == counts[:, 1]) and np.all(counts[:, 4] == counts[:, 5])   # whole blocks
    per_block = counts[:, [0, 3, 4]]
    assert np.all(per_block.sum(1) == 3)                                                    # 3 draws of 3 blocks


def test_a_model_against_itself_and_against_an_always_wrong_one() -> None:
    logp, truth = _predictions(4)
    same = paired_bootstrap(logp, logp, truth, resamples=100)
    assert np.all(np.array(same.accuracy) == 0.0) and np.all(np.array(same.mean_log_prob) == 0.0)
    assert same.pooled_ece == (0.0, 0.0)
    sure = np.log(np.full_like(logp, 1e-9))
    sure[np.arange(len(truth)), :, truth] = 0.0
    wrong = np.roll(sure, 1, axis=-1)
    d = paired_bootstrap(wrong, sure, truth, resamples=100)
    np.testing.assert_allclose(d.accuracy, 1.0)
    assert d.pooled_ece[1] < -0.99                           # sure and right against sure and wrong


def test_an_impossible_true_goal_gives_no_log_p_interval_at_its_fraction() -> None:
    logp, truth = _predictions(9)
    broken = logp.copy()
    broken[0, 2, truth[0]] = -np.inf
    d = paired_bootstrap(logp, broken, truth, resamples=50)
    assert d.mean_log_prob[2] is None
    assert all(span is not None and np.isfinite(span).all() for j, span in enumerate(d.mean_log_prob) if j != 2)


def test_refuses_predictions_of_different_trajectories_and_bad_settings() -> None:
    logp, truth = _predictions(5)
    with pytest.raises(ValueError, match="different trajectories"):
        paired_bootstrap(logp, logp[:-1], truth)
    with pytest.raises(ValueError, match="different trajectories"):
        paired_bootstrap(logp, logp, truth[:-1])
    with pytest.raises(ValueError, match="different trajectories"):
        paired_bootstrap(logp, logp, truth, blocks=np.zeros(len(truth) + 1))
    with pytest.raises(ValueError, match="different trajectories"):
        paired_bootstrap(logp[:, 0], logp[:, 0], truth)
    with pytest.raises(ValueError, match="level"):
        paired_bootstrap(logp, logp, truth, level=1.0)
    with pytest.raises(ValueError, match="resamples"):
        paired_bootstrap(logp, logp, truth, resamples=0)
