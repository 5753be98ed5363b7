"""The heading of a recorded trajectory, and its lead at the current turn rate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legibml.observation import LEAD_TURN_LIMIT, recorded_heading

STEP = 0.4  # seconds between samples (THÖR-MAGNI's 2.5 Hz)


def _arc(radius: float, turn: float, start: float, n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """``n`` samples walked along a circle, turning by ``turn`` radians a step (signed)."""
    angles = start + turn * np.arange(n)
    centre = np.array([1.0, -2.0])
    points = centre + radius * np.stack([np.sin(angles), -np.cos(angles)], 1)
    return STEP * np.arange(n), points


def _angle(u: np.ndarray, v: np.ndarray) -> float:
    return math.atan2(u[0] * v[1] - u[1] * v[0], float(u @ v))


@settings(max_examples=60, deadline=None)
@given(radius=st.floats(1.0, 20.0), turn=st.floats(0.02, math.radians(18)), sign=st.sampled_from([-1.0, 1.0]),
       start=st.floats(-math.pi, math.pi), k=st.integers(4, 7))
def test_a_lead_of_one_step_on_a_circle_gives_the_next_steps_heading(radius, turn, sign, start, k) -> None:
    t, p = _arc(radius, sign * turn, start)
    led = recorded_heading(t, p, k, STEP, 0.0, lead=STEP)
    assert np.linalg.norm(led) == pytest.approx(1.0)
    np.testing.assert_allclose(led, recorded_heading(t, p, k + 1, STEP, 0.0), atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(turn=st.floats(math.radians(25), math.radians(80)), sign=st.sampled_from([-1.0, 1.0]))
def test_the_lead_turns_at_most_the_limit_and_the_same_way(turn, sign) -> None:
    t, p = _arc(3.0, sign * turn, 0.3)
    plain = recorded_heading(t, p, 5, STEP, 0.2)
    led = recorded_heading(t, p, 5, STEP, 0.2, lead=2 * STEP)
    assert _angle(plain, led) == pytest.approx(sign * LEAD_TURN_LIMIT)


def test_no_lead_without_a_turn_at_rest_or_from_the_first_step() -> None:
    t = STEP * np.arange(6)
    straight = np.stack([1.3 * t, 0.5 * t], 1)
    np.testing.assert_allclose(recorded_heading(t, straight, 5, STEP, 0.2, lead=1.0),
                               recorded_heading(t, straight, 5, STEP, 0.2), atol=1e-12)
    still = np.zeros((6, 2))
    assert not recorded_heading(t, still, 5, STEP, 0.2, lead=1.0).any()
    tt, arc = _arc(2.0, 0.2, 0.0)
    # At k = 3 the earlier heading is the first step, from rest: no turn is taken from it.
    np.testing.assert_array_equal(recorded_heading(tt, arc, 3, STEP, 0.2, lead=1.0),
                                  recorded_heading(tt, arc, 3, STEP, 0.2))
    assert not np.allclose(recorded_heading(tt, arc, 4, STEP, 0.2, lead=1.0), recorded_heading(tt, arc, 4, STEP, 0.2))
    # A person who was at rest one window before moves along the plain heading.
    paused = np.concatenate([arc[:1].repeat(5, 0), arc[1:2]])
    np.testing.assert_array_equal(recorded_heading(t, paused, 6, STEP, 0.2, lead=1.0),
                                  recorded_heading(t, paused, 6, STEP, 0.2))


def test_the_lead_turns_in_the_plane_of_a_3d_turn() -> None:
    t, flat = _arc(1.5, 0.1, 0.4)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(0.7), math.sin(0.7)]])  # the plane's basis, rows
    points = flat @ tilt
    led = recorded_heading(t, points, 5, STEP, 0.2, lead=STEP)
    np.testing.assert_allclose(led, recorded_heading(t, flat, 5, STEP, 0.2, lead=STEP) @ tilt, atol=1e-12)
    np.testing.assert_allclose(led, recorded_heading(t, points, 6, STEP, 0.2), atol=1e-9)


def test_fast_samples_measure_the_turn_over_a_window() -> None:
    """At 30 Hz the turn rate comes from headings a window apart, not from neighbouring samples."""
    rate = 1.0  # rad/s
    t = np.arange(0, 2.0, 1 / 30)
    points = 2.0 * np.stack([np.sin(rate * t), 1 - np.cos(rate * t)], 1)
    k = len(t) - 10
    led = recorded_heading(t, points, k, 0.2, 0.2, lead=0.2)
    plain = recorded_heading(t, points, k, 0.2, 0.2)
    assert _angle(plain, led) == pytest.approx(rate * 0.2, rel=0.02)
