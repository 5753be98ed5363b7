"""The tabulated cost-to-go: the split at the first free waypoint, the interpolant, and the table against the
converged optimiser."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legibml.human import LearnedModel, ShortestPathModel
from legibml.human.cost_to_go import CostToGoTable, _first_segment, _interpolate, decomposable, tabulable
from legibml.human.kernel import pack_context, row_cost, waypoint_terms, workspace_size
from legibml.human.tracker import CostTracker
from legibml.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
TABLETOP = ROOT / "search" / "scenes" / "tabletop.toml"
BARRIERS = ROOT / "search" / "scenes" / "tabletop-barriers.toml"


@cache
def _model() -> LearnedModel:
    return LearnedModel.load(ROOT / "models" / "reaching.pt")


@cache
def _table() -> CostToGoTable:
    """A table for two of the tabletop's cubes."""
    batch = Scene.from_file(TABLETOP).to_batch()
    goals = np.concatenate([batch.items[0, [1, 4]].numpy(), np.zeros((2, 1))], 1)
    return CostToGoTable(_model(), batch, goals)


def test_which_models_and_layouts_tabulate() -> None:
    model = _model()
    free, barriers = (Scene.from_file(path).to_batch() for path in (TABLETOP, BARRIERS))
    assert decomposable(model) and tabulable(model, free)
    assert not tabulable(model, barriers)  # obstacles: the solves answer
    assert not tabulable(ShortestPathModel(0.02), free)
    weights = model.weights.clone()
    weights[2] = 1.0  # acceleration couples three waypoints: the split no longer holds
    assert not decomposable(model.with_weights(weights, model.scales))
    assert not decomposable(LearnedModel.load(ROOT / "models" / "walking.pt"))  # planar
    with pytest.raises(ValueError, match="obstacles"):
        CostToGoTable(model, barriers, np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"\(G, 3\)"):
        CostToGoTable(model, free, np.zeros((2, 2)))


def _terms(context, coef, p: np.ndarray, arm: bool, limit: float) -> tuple[tuple[float, float, float], np.ndarray]:
    """:func:`waypoint_terms` at ``p``: (features, flexion, penalty) and the elbow."""
    elbow = np.empty(3)
    terms = waypoint_terms(p, np.empty(3), np.zeros(3), elbow, np.empty((3, 3)), np.empty(3), np.empty((3, 3, 3)),
                           0.0, coef, 0, context.edges, context.n_edges, context.bounds, context.items,
                           np.zeros(0, dtype=np.bool_), context.shoulder[0], context.has_bounds, arm, limit,
                           context.scales)
    return terms, elbow


def _first(context, coef, big: float, q, x1, heading, has_heading: bool, goal, limit: float):
    """``D(Q, x_1; h)`` and its gradient in ``x_1``."""
    (point, flexion, penalty), elbow = _terms(context, coef, q, True, limit)
    grad, hess = np.zeros(3), np.zeros((3, 3))
    scratch = (np.empty(3), np.empty(3), np.empty(3), np.empty((3, 3)), np.empty(3), np.empty((3, 3, 3)))
    value = _first_segment(q, x1, heading, has_heading, goal, coef, big, point, penalty, elbow, flexion,
                           context.edges, context.n_edges, context.bounds, context.items, np.zeros(0, dtype=np.bool_),
                           context.shoulder[0], context.has_bounds, limit, context.scales, grad, hess, *scratch)
    return value, grad


def test_the_first_segment_and_the_tail_sum_to_the_trajectorys_cost() -> None:
    """D(Q, x_1) + cost(x_1, x_1, x_2 …) = cost(Q, x_1, x_2 …) on random trajectories (less the tail's
    penalties at x_1, which the tables leave out), and D's gradient is its finite differences."""
    model = _model()
    batch = Scene.from_file(TABLETOP).to_batch()
    context = pack_context(model.context(batch), 1, 3)._replace(items=np.zeros((1, 0, 3)))
    coef = model.coefficients.double().numpy()
    n, big = model.waypoints + 1, float(model.waypoints)
    work, grad = np.empty(workspace_size(n, 3)), np.zeros((n, 3))
    rng = np.random.default_rng(0)
    shoulder = context.shoulder[0]
    for trial in range(20):
        goal = np.array([rng.uniform(0.05, 0.55), rng.uniform(0.2, 0.3), 0.0])
        q = np.array([rng.uniform(0.1, 0.4), rng.uniform(0.02, 0.15), rng.uniform(-0.03, 0.08)])  # some under
        path = q + np.linspace(0, 1, n)[:, None] * (goal - q) + rng.normal(0, 0.01, (n, 3))
        path[0], path[-1] = q, goal
        heading = rng.normal(size=3)
        heading /= np.linalg.norm(heading)
        has_heading = trial % 2 == 0
        limit = max(context.scales[2] + context.scales[3], float(np.linalg.norm(goal - shoulder)))
        whole = row_cost(path, grad, heading, has_heading, coef, 0, *context, work)
        tail = row_cost(np.concatenate([path[1:2], path[1:]]), grad, heading, False, coef, 0, *context, work)
        x1 = path[1]
        tail_penalty = _terms(context, coef, x1, False, 0.0)[0][2]
        value, gradient = _first(context, coef, big, q, x1, heading, has_heading, goal, limit)
        assert value + tail - 2 * 1e4 * tail_penalty == pytest.approx(whole, rel=1e-9, abs=1e-9), trial
        step = 1e-6
        numeric = np.array([(_first(context, coef, big, q, x1 + step * e, heading, has_heading, goal, limit)[0]
                             - _first(context, coef, big, q, x1 - step * e, heading, has_heading, goal, limit)[0])
                            / (2 * step) for e in np.eye(3)])
        assert np.allclose(gradient, numeric, rtol=1e-5, atol=1e-4), (trial, gradient, numeric)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=10, max_size=10), st.tuples(*[st.floats(1.0, 4.99)] * 3))
def test_the_interpolant_reproduces_quadratics_with_their_gradient_and_hessian(coefficients, point) -> None:
    """Catmull-Rom has quadratic precision: on a table of a quadratic the interpolant is that quadratic."""
    c = np.array(coefficients)
    grid = np.stack(np.meshgrid(*[np.arange(7.0) * 0.5] * 3, indexing="ij"), -1)  # spacing 0.5, origin 0

    def quadratic(x):
        return (c[0] + c[1:4] @ x + c[4] * x[0] ** 2 + c[5] * x[1] ** 2 + c[6] * x[2] ** 2 + c[7] * x[0] * x[1]
                + c[8] * x[0] * x[2] + c[9] * x[1] * x[2])

    table = np.apply_along_axis(quadratic, -1, grid)
    x = np.array(point) * 0.5  # in grid units, within [1, n − 2): the stencil inside the grid
    grad, hess = np.zeros(3), np.zeros((3, 3))
    value = _interpolate(table, np.zeros(3), 0.5, x, grad, hess)
    h = np.array([[2 * c[4], c[7], c[8]], [c[7], 2 * c[5], c[9]], [c[8], c[9], 2 * c[6]]])
    assert value == pytest.approx(quadratic(x), abs=1e-9)
    assert np.allclose(grad, c[1:4] + h @ x, atol=1e-9)
    assert np.allclose(hess, h, atol=1e-9)
    assert np.isnan(_interpolate(table, np.zeros(3), 0.5, np.array([0.2, 1.5, 1.5]), grad, hess))  # off the stencil


def test_the_table_agrees_with_the_converged_optimiser_along_reaches() -> None:
    """Costs-to-go of points along reaches (with and without a heading) within 0.005 of 1,000 L-BFGS
    iterations; a point above the grid is left to the solves."""
    table = _table()
    model = _model()
    converged = model.with_weights(model.weights, model.scales)
    converged.iterations = 1000
    batch = Scene.from_file(TABLETOP).to_batch()
    tracker = CostTracker(converged, batch, table.goals)
    start = np.array([0.2, 0.04, 0.0])
    rng = np.random.default_rng(1)
    worst = 0.0
    for goal in table.goals:
        for s in np.linspace(0.05, 0.95, 7):
            q = start + s * (goal - start) + np.array([0.0, 0.0, 0.08 * np.sin(np.pi * s)]) + rng.normal(0, 0.003, 3)
            direction = goal - start + np.array([0.0, 0.0, 0.08 * np.pi * np.cos(np.pi * s)])
            for heading in (None, direction / np.linalg.norm(direction)):
                costs, answered = table.cost_to_go(q, heading)
                tracker.paths = None  # cold: from the straight line, to convergence
                exact = tracker.cost_to_go(q, heading)
                assert answered.all()
                worst = max(worst, float(np.abs(costs - exact).max()))
    assert worst <= 0.005, worst
    _, answered = table.cost_to_go(np.array([0.2, 0.1, 0.5]), None)  # 0.5 m up: off the grid
    assert not answered.any()


def test_the_predictor_solves_where_the_table_does_not_answer() -> None:
    """A reach that rises above the table's grid: the updates there fall back to the solves, and the belief
    stays that of the exact predictor."""
    from legibml.predictor import GoalPredictor

    model = _model()
    amortised, exact = (GoalPredictor.load(model, TABLETOP, amortised=flag) for flag in (True, False))
    assert any(table is not None for table in amortised._tables.values())
    goal = np.append(np.asarray(amortised.goal_points[2][:2]), 0.0)
    start = np.array([0.2, 0.04, 0.0])
    for predictor in (amortised, exact):
        predictor.reset(start, 0.0)
    for k in range(10):
        s = (k + 1) / 11
        point = start + s * (goal - start) + np.array([0.0, 0.0, 0.6 * s * (1 - s)])  # up to 15 cm: above the top
        a, e = (p.update(0.05 * (k + 1), point) for p in (amortised, exact))
        assert max(abs(a.probabilities[g] - e.probabilities[g]) for g in a.probabilities) <= 0.01, k


def test_a_reused_position_buffer_gives_the_same_beliefs() -> None:
    """A controller that writes each position into one buffer gets the beliefs of fresh arrays."""
    from legibml.predictor import GoalPredictor

    model = _model()
    fresh, reused = (GoalPredictor.load(model, TABLETOP) for _ in range(2))
    buffer = np.zeros(3)
    goal = np.append(np.asarray(fresh.goal_points[4][:2]), 0.0)
    start = np.array([0.2, 0.04, 0.0])
    points = [start] * 5 + [start + (k + 1) / 12 * (goal - start) for k in range(12)]
    for k, point in enumerate(points):
        buffer[:] = point
        a, b = fresh.update(0.05 * (k + 1), point.copy()), reused.update(0.05 * (k + 1), buffer)
        assert a == b, k
    assert fresh.goals and a.reaching  # the onset was detected in both


def test_costs_are_those_of_the_table_whatever_the_slot() -> None:
    """A slot's warm start changes only where the minimisation starts, not the minimum it finds."""
    table = _table()
    q, heading = np.array([0.25, 0.12, 0.04]), np.array([0.0, 0.8, 0.6])
    first, _ = table.cost_to_go(q, heading, 0)
    table.cost_to_go(np.array([0.4, 0.25, 0.02]), None, 1)  # slot 1 elsewhere
    table.follow(0, 1)
    again, _ = table.cost_to_go(q, heading, 0)
    assert np.allclose(first, again, rtol=0, atol=1e-7)
