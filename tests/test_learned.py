"""The learned human model: IOC recovery, optimality, obstacles, gradients, checkpoints, training jobs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
import torch

from legibml.errors import ConfigError
from legibml.human import FEATURES, LearnedModel, load_model, smooth_perturbations
from legibml.human.features import Context, obstacle_distance, trajectory_features
from legibml.scene import Scene
from legibml.training import fit_ioc, load_training_config, train

ROOT = Path(__file__).resolve().parents[1]
W = {name: i for i, name in enumerate(FEATURES)}


def weights(**values: float) -> torch.Tensor:
    w = torch.zeros(len(FEATURES), dtype=torch.float64)
    for name, value in values.items():
        w[W[name]] = value
    return w


def free_context(items: torch.Tensor | None = None) -> Context:
    return Context(items=items, item_scale=0.3)


TRUTH = weights(length=1.0, acceleration=1.0, jerk=0.3, heading=1.0, item=0.5)


def test_ioc_recovers_known_weights() -> None:
    gen = torch.Generator().manual_seed(0)
    n, segs = 40, 12
    starts = torch.rand((n, 2), generator=gen, dtype=torch.float64) * 4
    ends = starts + torch.randn((n, 2), generator=gen, dtype=torch.float64) * 2 + 1.0
    angle = torch.rand(n, generator=gen, dtype=torch.float64) * 2 * np.pi
    heads = torch.stack([torch.cos(angle), torch.sin(angle)], -1)
    items = torch.tensor([[[2.0, 2.0], [3.0, 1.0], [1.0, 3.5]]], dtype=torch.float64)
    ctx = free_context(items)
    ones = torch.ones(len(FEATURES), dtype=torch.float64)
    frac = torch.linspace(0, 1, segs + 1, dtype=torch.float64)[None, :, None]
    line = starts[:, None] + frac * (ends - starts)[:, None]

    def raw(paths: torch.Tensor) -> torch.Tensor:
        k = paths.shape[1]
        h = heads[:, None].expand(n, k, 2).reshape(1, n * k, 2)
        return trajectory_features(paths.reshape(1, n * k, segs + 1, 2), ctx, h).reshape(n, k, -1)

    probe = smooth_perturbations(line, 16, (0.01, 0.3), torch.Generator().manual_seed(1))
    spread = raw(probe).reshape(-1, len(FEATURES)).std(0)
    scales = torch.where(spread > 1e-9, spread, ones)
    truth = TRUTH  # per unit of scaled feature

    def optimise(w: torch.Tensor, demo: torch.Tensor) -> torch.Tensor:
        model = LearnedModel(w, scales, waypoints=segs, item_scale=0.3, iterations=200)
        init = demo[:, :1] + frac * (demo[:, -1:] - demo[:, :1])
        return model.optimise(init[None], ctx, heads[None])[0]

    demos = optimise(truth, line)
    prior = weights(length=1.0, velocity=0.1, acceleration=0.1, jerk=0.1, heading=0.1, item=0.1, progress=0.1,
                    obstacle=1.0)
    fit = fit_ioc(demos, lambda p: raw(p) / scales, optimise, prior, samples=24, rounds=2, l2=1e-4)
    keep = fit.identifiable & (torch.tensor([f not in ("obstacle", "height") for f in FEATURES]))
    a, b = fit.weights[keep], truth[keep]
    cosine = float(a @ b / (a.norm() * b.norm()))
    assert cosine >= 0.95, (cosine, dict(zip(FEATURES, fit.weights.tolist())), truth.tolist())


@pytest.fixture(scope="module")
def walker() -> LearnedModel:
    """A learned model with hand-set weights in the tabletop's units."""
    w = weights(length=1.0, velocity=0.05, acceleration=0.5, jerk=0.05, obstacle=0.5, item=0.3, progress=0.1)
    scales = torch.tensor([0.5, 5.0, 50.0, 5000.0, 50.0, 1.0, 0.1, 0.1, 1.0, 1.0, 1.0, 1.0], dtype=torch.float64)
    return LearnedModel(w, scales, waypoints=16, clearance=0.02, obstacle_scale=0.05, item_scale=0.05,
                        iterations=300, heading_window=0.4)


def test_optimum_beats_perturbations_and_respects_obstacles(walker: LearnedModel, tabletop_barriers: Scene) -> None:
    scene = tabletop_barriers
    batch = scene.to_batch()
    with torch.no_grad():
        paths = walker.plan(batch, batch.start[:, None], batch.items)
        best = paths.waypoints[0, 0]  # (M, L + 1, 2)
        ctx = walker.context(batch)
        noisy = smooth_perturbations(best, 20, (0.003, 0.1), torch.Generator().manual_seed(2))  # (M, 20, L + 1, 2)
        c_best = walker.cost(best[None], ctx)[0]
        c_noisy = walker.cost(noisy.reshape(1, -1, *best.shape[1:]), ctx).reshape(best.shape[0], -1)
    assert torch.all(c_best[:, None] <= c_noisy + 1e-12)
    raw = shapely.union_all([shapely.Polygon(p) for p in batch.polygons(0.0).to_numpy(0)])
    for path in best.numpy():
        line = shapely.LineString(path)
        assert line.intersection(raw).length < 1e-6
        assert np.allclose(path[0], scene.start) and np.isfinite(path).all()


def test_obstacle_distance_matches_shapely(walker: LearnedModel, tabletop_barriers: Scene) -> None:
    batch = tabletop_barriers.to_batch()
    ctx = walker.context(batch)
    lo, hi = tabletop_barriers.bounds
    points = torch.as_tensor(np.random.default_rng(3).uniform(lo, hi, (1, 4, 60, 2)))
    distance, inside = obstacle_distance(points, ctx)
    shapes = [shapely.Polygon(p) for p in ctx.polygons.to_numpy(0)]
    union = shapely.union_all(shapes)
    boundary = shapely.union_all([s.exterior for s in shapes])
    for (x, y), d, i in zip(points.reshape(-1, 2).numpy(), distance.reshape(-1), inside.reshape(-1)):
        point = shapely.Point(x, y)
        assert bool(i) == union.contains(point)
        exact = point.distance(boundary)
        assert exact - 0.003 <= float(d) <= exact + 1e-12  # the soft minimum lies just below


def test_cost_to_go_gradient_matches_finite_differences(walker: LearnedModel) -> None:
    data = {
        "workspace": {"bounds": [[0.0, 0.0], [1.2, 0.8]], "start": [0.6, 0.05]},
        "items": [{"id": "goal", "position": [0.35, 0.6], "size": [0.04, 0.04]},
                  {"id": "other", "position": [0.52, 0.36], "size": [0.04, 0.04]}],
        "barriers": [{"center": [0.38, 0.3], "size": [0.12, 0.02], "angle": 60.0}],
        "task": {"subtasks": ["goal", "other"]},
    }
    batch = Scene.from_dict(data).to_batch()
    walker = LearnedModel(walker.weights, walker.scales, waypoints=12, clearance=0.02, obstacle_scale=0.05,
                          item_scale=0.05, iterations=600)

    def value(start: torch.Tensor, items: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
        b = batch.replace(start=start, items=items, barrier_centers=centres)
        return walker.cost_to_go(b, start[:, None], items[:, :1])[0, 0, 0]

    params = [batch.start.clone(), batch.items.clone(), batch.barrier_centers.clone()]
    for p in params:
        p.requires_grad_(True)
    grads = torch.autograd.grad(value(*params), params)
    h = 1e-5
    for which, (param, grad) in enumerate(zip(params, grads)):
        for i in range(param.numel()):
            up = [p.detach().clone() for p in params]
            down = [p.detach().clone() for p in params]
            up[which].view(-1)[i] += h
            down[which].view(-1)[i] -= h
            with torch.no_grad():
                fd = (value(*up) - value(*down)) / (2 * h)
            assert float(grad.reshape(-1)[i]) == pytest.approx(float(fd), rel=2e-3, abs=2e-4), (which, i)


def test_planned_trajectories_move_with_the_problem_as_the_optimum_does(walker: LearnedModel) -> None:
    # The implicit function theorem's derivative of the optimum's waypoints (what observed points and
    # prefix costs inherit), against central differences of the converged optimiser.
    walker = LearnedModel(walker.weights, walker.scales, waypoints=10, item_scale=0.05, iterations=600)
    start = torch.tensor([[[0.1, 0.05]]], dtype=torch.float64)
    items = torch.tensor([[[0.5, 0.4]]], dtype=torch.float64)
    heading = torch.tensor([[[0.6, -0.8]]], dtype=torch.float64)

    def middle(goal: torch.Tensor) -> torch.Tensor:
        return walker.plan(None, start, goal, heading).waypoints[0, 0, 0, 5]

    goal = items.clone().requires_grad_(True)
    jac = torch.stack([torch.autograd.grad(middle(goal)[k], goal)[0].reshape(-1) for k in range(2)])
    h = 1e-5
    for i in range(2):
        up, down = items.clone(), items.clone()
        up.view(-1)[i] += h
        down.view(-1)[i] -= h
        with torch.no_grad():
            fd = (middle(up) - middle(down)) / (2 * h)
        assert torch.allclose(jac[:, i], fd, rtol=1e-3, atol=1e-5), (i, jac[:, i], fd)
    assert jac.abs().max() > 0.1  # the waypoint does move: a detached interior would give zero


def _tabletop_job():
    """The shipped tabletop job's config, scene, learned reaching model (its own iterations) and encoding."""
    from legibml.human import resolve_human
    from legibml.search import LayoutEncoding, load_search_config

    config = load_search_config(ROOT / "search" / "tabletop.toml")
    scene = Scene.from_file(ROOT / "search" / config.scene)
    setup = resolve_human(scene, ROOT / "models" / "reaching.pt")
    enc = LayoutEncoding(scene, barriers=config.layout.barriers, barrier_size=tuple(config.layout.barrier_size))
    return config, scene, setup, enc


def _gradient_and_differences(problem, x: np.ndarray, columns: list[int], h: float = 1e-3):
    """The autograd gradient of ``problem``'s smooth objective at ``x`` in ``columns``, and its central differences."""
    grad = problem._jacobian(torch.as_tensor(x[None]))[0, 0, columns]
    trials = [x + sign * h * np.eye(len(x))[j] for j in columns for sign in (1.0, -1.0)]
    with torch.no_grad():
        values = problem.smooth_values(torch.as_tensor(np.stack(trials)))[:, 0].numpy()
    return np.asarray(grad), (values[0::2] - values[1::2]) / (2 * h)


@pytest.mark.skipif(not (ROOT / "models" / "reaching.pt").exists(), reason="shipped model missing")
def test_shipped_reaching_model_gradient_at_search_settings_matches_central_differences() -> None:
    from legibml.search import LayoutProblem

    config, scene, setup, enc = _tabletop_job()
    problem = LayoutProblem(scene, setup.model, enc, list(config.archive.measures), config.algorithm.temperature,
                            config.algorithm.constraint_weight, beta=setup.beta)
    x = enc.encode(scene)  # the baseline layout, at the model's own 40 iterations
    columns = [0, 1, 2, 3, 6, 7]  # red-square, red-circle and blue-circle (x, y) in sigmoid units
    grad, diff = _gradient_and_differences(problem, x, columns)
    assert np.linalg.norm(grad - diff) <= 0.1 * np.linalg.norm(diff), (grad, diff)
    assert np.abs(diff).max() > 1.0  # the objective does depend on these cubes


@pytest.mark.skipif(not (ROOT / "models" / "walking.pt").exists(), reason="shipped model missing")
@pytest.mark.parametrize(("draws", "index"), [(40, 0), (120, 4)], ids=["first", "gradient-check-random-5"])
def test_shipped_walking_model_gradient_in_the_warehouse_matches_central_differences(draws: int, index: int) -> None:
    """The warehouse job's smooth objective at random layouts with all three barriers: without the walking
    model's spacing penalty its walks switch among near-equal optima and these differences grow as 1/h. The
    second is ``benchmarks/gradient_check.py``'s random 5, where a walking cost fitted by IOC from 32
    perturbations per walk (a heading weight twice the converged one) had near-equal optima of its own."""
    problem, enc, model = _warehouse_job()
    assert model.spacing > 0
    samples = enc.sample(draws, np.random.default_rng(0), p_on=1.0)
    x = samples[enc.feasible(samples)][index]
    columns = [j for j in range(enc.solution_dim) if not enc.switch_slice.start <= j < enc.switch_slice.stop]
    grad, diff = _gradient_and_differences(problem, x, columns)
    assert np.linalg.norm(grad - diff) <= 0.1 * np.linalg.norm(diff), (grad, diff)
    assert np.abs(diff).max() > 1.0  # the barriers do matter at this layout


def _warehouse_job(weights: list[float] | None = None, scales: list[float] | None = None, beta: float | None = None):
    """The warehouse job's problem with the shipped walking model at the job's iterations, its encoding and model.

    ``weights``, ``scales`` and ``beta`` replace the shipped model's, keeping its settings.
    """
    from legibml.human import resolve_human
    from legibml.legibility import TaskObjective
    from legibml.search import LayoutEncoding, LayoutProblem, load_search_config

    config = load_search_config(ROOT / "search" / "warehouse.toml")
    scene = Scene.from_file(ROOT / "search" / config.scene)
    setup = resolve_human(scene, ROOT / "models" / "walking.pt")
    model = setup.model
    if weights is not None and scales is not None:
        model = model.with_weights(torch.tensor(weights, dtype=torch.float64),
                                   torch.tensor(scales, dtype=torch.float64))
    assert config.model_iterations is not None
    model.iterations = config.model_iterations
    enc = LayoutEncoding(scene, barriers=config.layout.barriers, barrier_size=tuple(config.layout.barrier_size),
                         move_items=config.layout.move_items)
    chosen = setup.beta if beta is None else beta
    # The exact objective at the fractions these checks were measured at: they test the walking model's
    # gradients and optima, which the expected objective's draws would blur.
    exact = TaskObjective(scene.task, scene.goal_indices(), chosen, scene.spec.legibility.penalty, [0.2, 0.4, 0.6],
                          scene.spec.task.start_mode, scene.turns)
    problem = LayoutProblem(scene, model, enc, list(config.archive.measures), config.algorithm.temperature,
                            config.algorithm.constraint_weight, beta=chosen, objective=exact)
    return problem, enc, model


#: The walking cost IOC fitted with 32 perturbations per walk (``ioc.samples``): its heading's weight × β is
#: about twice the converged fit's (38.5 against 21), and its length's about the same.
_HEADING_HEAVY = dict(
    weights=[1.8386207948201345, 0.0, 0.48681138368682625, 9.999761266620327e-07, 4.949531954059333, 1.0,
             9.998597215713674e-07, 9.998983212751403e-07, 0.0, 0.0, 0.0, 0.0],
    scales=[2.7353362373278105, 41.09575754940303, 3267.7854256542755, 1213049.048176203, 845.2094979430384, 1.0,
            0.32192602261219716, 0.31485155801836834, 1.0, 1.0, 1.0, 1.0],
    beta=7.771584629679051)


@pytest.mark.skipif(not (ROOT / "models" / "walking.pt").exists(), reason="shipped model missing")
@pytest.mark.parametrize("heavy", [True, False], ids=["heading-heavy", "shipped"])
def test_heading_continuation_keeps_a_turning_walk_on_one_optimum_as_a_barrier_moves(heavy: bool) -> None:
    """Three warehouse layouts 1e-4 m apart in one barrier coordinate, and the walk from one observed point,
    which must turn from its heading. With the heading-heavy cost, L-BFGS from the shortest path alone lands in
    the middle layout on an optimum 1 % costlier than its neighbours', and the smooth objective spikes; solved
    first without the heading (the walking model's heading continuation), the walk stays on one optimum. The
    shipped cost stays on it either way."""
    problem, enc, model = _warehouse_job(**_HEADING_HEAVY) if heavy else _warehouse_job()
    assert model.heading_continuation
    x = np.array([2.004867356542452, 0.04283256946293024, 1.6273387257128338, -0.6442089068175909,
                  5.276826525578346, -2.6679112382986663, -0.7737769065020551, -1.4980778617134254,
                  -0.7572085475740393, 1.0, 1.0, 1.0])
    trials = np.repeat(x[None], 3, 0)
    trials[:, 6] += np.array([-1e-4, 0.0, 1e-4])
    batch = enc.decode(torch.as_tensor(trials))
    source = torch.tensor([[5.273728047688522, 0.8661500748931942], [5.273808468583777, 0.8662936835724935],
                           [5.273886776141331, 0.8664342632673391]], dtype=torch.float64)[:, None]
    heading = torch.tensor([[-0.8336763816385981, 0.5522532849137018], [-0.8335981950546556, 0.5523712965041],
                            [-0.8335236752723586, 0.5524837398154446]], dtype=torch.float64)[:, None]
    goal = torch.tensor([6.0, 7.3], dtype=torch.float64).expand(3, 1, 2)

    def bend(values: np.ndarray) -> float:
        return float(values[1] - 0.5 * (values[0] + values[2]))

    with torch.no_grad():
        costs = model.cost_to_go(batch, source, goal, heading=heading)[:, 0, 0].numpy()
        values = problem.smooth_values(torch.as_tensor(trials))[:, 0].numpy()
        model.heading_continuation = False
        direct = model.cost_to_go(batch, source, goal, heading=heading)[:, 0, 0].numpy()
    assert abs(bend(costs)) < 1e-5, costs
    if heavy:
        assert bend(direct) > 0.05 and costs.max() < 7.28, (direct, costs)  # the costlier optimum, and the other
        assert abs(bend(values)) < 1e-3, values  # without the continuation the spike is 19
    else:
        assert abs(bend(direct)) < 1e-5, direct


def test_spacing_penalty_vanishes_at_equal_arc_length_and_spaces_the_optimum() -> None:
    from legibml.geometry import resample_polyline
    from legibml.human.features import spacing

    gen = torch.Generator().manual_seed(4)
    curve = torch.cumsum(torch.rand((2, 3, 30, 2), generator=gen, dtype=torch.float64), -2)  # bent polylines
    even = resample_polyline(curve, 9)
    dx = even[..., 1:, :] - even[..., :-1, :]
    lengths = torch.sqrt((dx * dx).sum(-1))
    assert spacing(even, 1.0).shape == (2, 3)
    # Resampled by arc length, a bent path's chords are equal only where it is straight: the penalty is
    # the spread of the chords, whatever the weight.
    spread = 8 * ((lengths - lengths.mean(-1, keepdim=True)) ** 2).sum(-1)
    torch.testing.assert_close(spacing(even, 2.5), 2.5 * spread, rtol=1e-6, atol=1e-12)
    line = torch.linspace(0, 1, 9, dtype=torch.float64)[:, None] * torch.tensor([3.0, 1.0], dtype=torch.float64)
    assert float(spacing(line[None, None], 1.0)) == pytest.approx(0.0, abs=1e-20)
    uneven = line.clone()
    uneven[3] += 0.1 * (line[4] - line[3])
    assert float(spacing(uneven[None, None], 1.0)) > 0
    # Walking (velocity 0) round an obstacle: the shipped walking model's weight (0.1) holds the optimum's
    # segments within 5 % of each other, against 10 % without the penalty (1.0 would hold them within 1 %).
    square = torch.tensor([[[[1.0, -0.4], [1.8, -0.4], [1.8, 0.4], [1.0, 0.4]]]], dtype=torch.float64)
    from legibml.scene import Polygons

    context = Context(polygons=Polygons(square, torch.ones((1, 1, 4), dtype=torch.bool)), obstacle_scale=0.5)
    start, goal = torch.tensor([0.0, 0.05], dtype=torch.float64), torch.tensor([3.0, -0.05], dtype=torch.float64)
    init = start + torch.linspace(0, 1, 17, dtype=torch.float64)[:, None] * (goal - start)
    init[1:-1, 1] += 0.6 * torch.sin(torch.linspace(0, np.pi, 17, dtype=torch.float64)[1:-1])  # above the square
    spread = {}
    for weight in (0.0, 0.1, 1.0):
        model = LearnedModel(weights(length=1.0, acceleration=1e-3, obstacle=1.0), torch.ones(len(FEATURES),
                             dtype=torch.float64), waypoints=16, obstacle_scale=0.5, spacing=weight, iterations=2000)
        best = model.optimise(init[None, None], context)[0, 0]
        seg = (best[1:] - best[:-1]).norm(dim=-1)
        spread[weight] = float(seg.max() / seg.min()) - 1
    assert spread[1.0] < 0.01 and spread[0.1] < 0.05 and spread[0.0] > 0.08, spread
    with pytest.raises(ValueError, match="spacing must be a finite weight >= 0"):
        LearnedModel(weights(length=1.0), torch.ones(len(FEATURES), dtype=torch.float64), spacing=-1.0)


@pytest.mark.skipif(not (ROOT / "models" / "reaching.pt").exists(), reason="shipped model missing")
def test_a_layout_scores_the_same_alone_as_in_a_batch() -> None:
    """Free layouts beside ones with barriers included: each row starts and converges as it would alone."""
    from legibml.legibility import TaskObjective

    _, scene, setup, enc = _tabletop_job()
    draws = enc.sample(60, np.random.default_rng(3), p_on=0.5)
    draws = draws[enc.feasible(draws)][:6]
    batch = enc.decode(torch.as_tensor(draws))
    assert batch.barrier_active is not None
    free = ~batch.barrier_active.any(-1)
    assert free.any() and not free.all()  # layouts with barriers and without, side by side
    objective = TaskObjective.from_scene(scene, setup.beta).with_draws(None)  # the optimiser's rows, exactly
    with torch.no_grad():
        together = objective(batch, setup.model)
        alone = torch.cat([objective(enc.decode(torch.as_tensor(draws[i:i + 1])), setup.model)
                           for i in range(len(draws))])
    assert torch.equal(together, alone), (together - alone).abs().max()


def test_checkpoint_round_trip_and_bad_files(walker: LearnedModel, tmp_path: Path) -> None:
    path = tmp_path / "m.pt"
    walker.save(path)
    again = load_model(path)
    assert isinstance(again, LearnedModel)
    torch.testing.assert_close(again.weights, walker.weights)
    assert again.config() == walker.config()
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(path.read_bytes()[:50])
    with pytest.raises(ConfigError, match=r"corrupt.pt: not a loadable legibml checkpoint \(") as caught:
        LearnedModel.load(corrupt)
    assert "\n" not in str(caught.value) and "weights_only" not in str(caught.value)
    unsafe = tmp_path / "unsafe.pt"
    torch.save({"weights": walker.weights, "scales": walker.scales, "config": Path("x")}, unsafe)
    with pytest.raises(ConfigError, match=r"unsafe.pt: not a loadable legibml checkpoint \(it holds the Python object "
                       r"'pathlib.PosixPath' besides tensors and plain values, and legibml never runs a file's code\)$"):
        LearnedModel.load(unsafe)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"garbage" * 10)
    with pytest.raises(ConfigError, match=r"garbage.pt: not a loadable legibml checkpoint \(not a file of tensors and "
                       r"plain values: damaged, or of another format\)$"):
        LearnedModel.load(garbage)
    state = torch.load(path, weights_only=True)
    cfg = json.loads(state["config"])
    cfg["features"] = ["length"]
    torch.save({**state, "config": json.dumps(cfg)}, tmp_path / "old.pt")
    with pytest.raises(ConfigError, match=r"old.pt: config.features: features \['length'\] do not match"):
        LearnedModel.load(tmp_path / "old.pt")
    with pytest.raises(ConfigError, match=r"missing.pt: no such model file"):
        LearnedModel.load(tmp_path / "missing.pt")
    for key, pattern in (("waypoints", "config.waypoints: missing"), ("dim", "config.dim: missing"),
                         ("metadata", "config.metadata: missing")):
        partial = {k: v for k, v in json.loads(state["config"]).items() if k != key}
        torch.save({**state, "config": json.dumps(partial)}, tmp_path / "partial.pt")
        with pytest.raises(ConfigError, match=r"partial.pt: " + pattern):  # no silent default
            LearnedModel.load(tmp_path / "partial.pt")


def small_config(tmp_path: Path, rounds: int = 2) -> Path:
    text = f"""
[data]
dataset = "thor-magni"

[model]
name = "tiny"
waypoints = 8
iterations = 30
obstacle_scale = 0.5
item_scale = 0.5

[prior]
length = 1.0
acceleration = 0.1
heading = 0.1

[ioc]
samples = 6
rounds = {rounds}
seed = 3

[evaluation]
fractions = [0.2]
"""
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def _interrupt_in_round_2(monkeypatch: pytest.MonkeyPatch, config: Path, output: Path) -> None:
    """Run the training job and stop it (as Ctrl-C would) in its second IOC round, after the first checkpoint."""
    import legibml.training.ioc as ioc

    real = ioc.fit_weights
    calls = {"n": 0}

    def interrupted(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(ioc, "fit_weights", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train(config, output=output, progress=False, log=lambda _: None)
    monkeypatch.setattr(ioc, "fit_weights", real)


def test_training_writes_model_and_card_and_resume_equals_uninterrupted(tmp_path: Path, monkeypatch) -> None:
    config = small_config(tmp_path)
    full = train(config, output=tmp_path / "full", progress=False, log=lambda _: None)
    card = json.loads(full.card_path.read_text())
    assert card["data"]["dataset"] == "thor-magni" and len(card["data"]["files"][0]["sha256"]) == 64
    assert {f["name"] for f in card["features"]} == set(FEATURES)
    assert card["evaluation"]["trajectories"] == 32
    loaded = LearnedModel.load(full.model_path)
    torch.testing.assert_close(loaded.weights, full.model.weights)

    _interrupt_in_round_2(monkeypatch, config, tmp_path / "resumed")
    assert (tmp_path / "resumed" / "tiny.ckpt").exists()
    resumed = train(config, output=tmp_path / "resumed", resume=True, progress=False, log=lambda _: None)
    torch.testing.assert_close(resumed.model.weights, full.model.weights, rtol=0, atol=1e-10)
    assert resumed.card["training"]["resumed_after_round"] == 1
    assert resumed.card["training"]["log_likelihood"] == pytest.approx(full.card["training"]["log_likelihood"])
    assert not (tmp_path / "resumed" / "tiny.ckpt").exists()

    # Interrupted after the last IOC round (during calibration): the resumed card is the uninterrupted one.
    import legibml.training.job as job

    real_beta = job.fit_beta

    def stop(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(job, "fit_beta", stop)
    with pytest.raises(KeyboardInterrupt):
        train(config, output=tmp_path / "late", progress=False, log=lambda _: None)
    monkeypatch.setattr(job, "fit_beta", real_beta)
    late = train(config, output=tmp_path / "late", resume=True, progress=False, log=lambda _: None)
    assert late.card["training"]["resumed_after_round"] == 2
    assert late.card["features"] == full.card["features"]
    assert late.card["training"]["log_likelihood"] == pytest.approx(full.card["training"]["log_likelihood"])
    assert late.card["evaluation"]["learned"] == full.card["evaluation"]["learned"]


def test_training_resume_refuses_changed_data(tmp_path: Path, monkeypatch) -> None:
    import shutil

    from legibml.datasets import shipped_datasets_dir

    data = tmp_path / "thor"
    shutil.copytree(shipped_datasets_dir() / "thor-magni", data, ignore=shutil.ignore_patterns("canonical"))
    config = small_config(tmp_path)
    config.write_text(config.read_text().replace('dataset = "thor-magni"', f'dataset = "thor-magni"\npath = "{data.as_posix()}"'))
    _interrupt_in_round_2(monkeypatch, config, tmp_path / "out")
    with open(data / "Scenario_5.csv", "a") as fh:
        fh.write("\n")  # the same samples, another file
    with pytest.raises(ConfigError, match="config_digest: cannot resume: the checkpoint was made with another "
                       r"Scenario_5.csv \(delete it or train without --resume\)"):
        train(config, output=tmp_path / "out", resume=True, progress=False, log=lambda _: None)


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (("[prior]\nlength = 1.0", "[prior]\nlenght = 1.0"), r"prior.lenght: unknown feature"),
        (('dataset = "thor-magni"', 'dataset = "mars"'), r"data.dataset: input should be 'thor-magni' or 'kinect'"),
        (("waypoints = 8", "waypoints = 2"), r"model.waypoints: input should be greater than or equal to 3"),
        (("samples = 6", 'samples = "many"'), r"ioc.samples: input should be a valid integer"),
        (('dataset = "thor-magni"', ""), r"data: expected data.dataset"),
        (("seed = 3", 'seed = 3\nfixed = ["elbow"]'), r"ioc.fixed: unknown feature 'elbow'"),
        (("fractions = [0.2]", "fractions = [0.2]\nbeta_holdout = 1.0"), r"evaluation.beta_holdout: input should be less"),
        (("fractions = [0.2]", "fractions = [0.2]\nbeta_folds = 1"), r"evaluation.beta_folds: expected 0 \(off\) or at least 2"),
        (("fractions = [0.2]", "fractions = [0.2]\nbeta_folds = 3\nbeta_holdout = 0.2"),
         r"evaluation.beta_folds: expected 0 when evaluation.beta_holdout > 0"),
        (("waypoints = 8", 'waypoints = "8"'), r"model.waypoints: input should be a valid integer \(got '8'\)"),
        (("waypoints = 8", "waypoints = 8.0"), r"model.waypoints: input should be a valid integer \(got 8.0\)"),
        (("seed = 3", "seed = -1"), r"ioc.seed: input should be greater than or equal to 0"),
        (("seed = 3", "seed = 1e20"), r"ioc.seed: input should be a valid integer"),
        (("[prior]\nlength = 1.0", "[prior]\nlength = 1.0\nobstacle = -2.0"),
         r"prior.obstacle: expected a weight >= 0 \(the obstacle feature's sign is known"),
    ],
)
def test_bad_training_configs(tmp_path: Path, edit: tuple[str, str], pattern: str) -> None:
    path = small_config(tmp_path)
    path.write_text(path.read_text().replace(*edit))
    with pytest.raises(ConfigError, match=r"tiny.toml: " + pattern):
        load_training_config(path)


def test_fixed_features_keep_their_prior() -> None:
    from legibml.training import IOCProblem, fit_weights

    gen = torch.Generator().manual_seed(0)
    demos = torch.rand((20, len(FEATURES)), generator=gen, dtype=torch.float64)
    samples = demos[:, None] + torch.rand((20, 8, len(FEATURES)), generator=gen, dtype=torch.float64)
    prior = weights(length=1.0, heading=0.25)
    fixed = torch.zeros(len(FEATURES), dtype=torch.bool)
    fixed[W["heading"]] = True
    fit = fit_weights(IOCProblem(demos, samples), prior, fixed=fixed)
    assert float(fit.weights[W["heading"]]) == 0.25 and not bool(fit.identifiable[W["heading"]])
    assert bool(fit.identifiable[W["length"]]) and float(fit.weights[W["length"]]) != 1.0


def test_beta_holdout_blocks_are_disjoint_and_deterministic() -> None:
    from legibml.datasets import load_dataset
    from legibml.training.job import holdout_split

    data = load_dataset("thor-magni").split("train")
    fit, val = holdout_split(data, 0.2)
    assert len(fit) + len(val) == len(data) and 0.1 < len(val) / len(data) < 0.3
    assert not {t.id for t in fit} & {t.id for t in val}
    again = holdout_split(type(data)(data.name, data.trajectories[::-1], data.goals, data.frame, data.source), 0.2)[1]
    assert {t.id for t in again} == {t.id for t in val}


def test_cross_fit_blocks_partition_by_group_and_do_not_depend_on_order() -> None:
    from legibml.datasets import load_dataset
    from legibml.training.job import cross_fit_blocks

    data = load_dataset("thor-magni").split("train")
    pairs = cross_fit_blocks(data, 4)  # 4 helmets: one block each
    held = [{t.id for t in h} for _, h in pairs]
    assert sorted(len({t.group for t in h}) for _, h in pairs) == [1, 1, 1, 1]
    assert set().union(*held) == {t.id for t in data} and sum(map(len, held)) == len(data)
    for (fit, h), ids in zip(pairs, held):
        assert not {t.id for t in fit} & ids and len(fit) + len(h) == len(data)
    reordered = type(data)(data.name, data.trajectories[::-1], data.goals, data.frame, data.source)
    assert [{t.id for t in h} for _, h in cross_fit_blocks(reordered, 4)] == held
    # More blocks than groups: single trajectories are dealt instead, still whole and disjoint.
    singles = cross_fit_blocks(data, 7)
    assert sum(len(h) for _, h in singles) == len(data) and all(len(h) > 0 for _, h in singles)
    with pytest.raises(ValueError, match="at least 2 blocks"):
        cross_fit_blocks(data, 1)
    with pytest.raises(ValueError, match="cannot deal 3 trajectories into 4 blocks"):
        cross_fit_blocks(type(data)(data.name, data.trajectories[:3], data.goals, data.frame, data.source), 4)


def test_cross_fitted_beta_scores_each_block_with_the_model_that_did_not_see_it(tmp_path: Path) -> None:
    """β of ``beta_folds`` equals the fit of the held-out costs of models trained, as usual, without each block."""
    from legibml.datasets import TrajectoryDataset, load_dataset
    from legibml.evaluation import GoalCosts, fit_beta, goal_costs
    from legibml.training.job import cross_fit_blocks

    config = small_config(tmp_path, rounds=1)
    config.write_text(config.read_text().replace("fractions = [0.2]", "fractions = [0.2]\nbeta_folds = 2"))
    result = train(config, output=tmp_path / "out", progress=False, log=lambda _: None)
    data = load_dataset("thor-magni")
    (tmp_path / "plain").mkdir()
    plain = small_config(tmp_path / "plain", rounds=1)
    parts = []
    for _, held in cross_fit_blocks(data.split("train"), 2):
        # The whole dataset again (so the same data scene), with the block moved to the held-out split.
        fold = TrajectoryDataset(data.name, data.trajectories, data.goals, data.frame, data.source,
                                 data.test_groups | {t.group for t in held})
        model = train(plain, output=tmp_path / "fold", progress=False, log=lambda _: None, dataset=fold).model
        parts.append(goal_costs(held, model, [0.2]))
    assert result.model.beta == pytest.approx(fit_beta(GoalCosts.concatenate(parts)), rel=1e-9)
    in_sample = train(plain, output=tmp_path / "in-sample", progress=False, log=lambda _: None).model
    assert result.model.beta != pytest.approx(in_sample.beta, rel=1e-3)
    torch.testing.assert_close(result.model.weights, in_sample.weights, rtol=0, atol=0)  # IOC still sees every walk
    assert "(2 blocks)" in result.card["evaluation"]["note"]


@pytest.mark.parametrize("heading", [False, True])
def test_metric_is_the_autograd_hessian_of_the_smoothness_terms(heading: bool) -> None:
    """``metric`` against autograd: exact for velocity, acceleration, jerk and heading; length transverse only."""
    segs = 8
    smooth = weights(velocity=0.7, acceleration=0.4, jerk=0.05, heading=0.9 if heading else 0.0)
    scales = torch.full((len(FEATURES),), 1.0, dtype=torch.float64)
    scales[W["velocity"]], scales[W["jerk"]] = 2.0, 30.0
    start, goal = torch.tensor([0.1, -0.2], dtype=torch.float64), torch.tensor([0.9, 0.4], dtype=torch.float64)
    chord = float((goal - start).norm())
    line = start + torch.linspace(0, 1, segs + 1, dtype=torch.float64)[:, None] * (goal - start)
    direction = (goal - start) / chord
    incoming = direction[None, None] if heading else None

    def hessian(model: LearnedModel, axis: torch.Tensor) -> torch.Tensor:
        """Hessian of the cost in chord units ``z`` of interior moves along ``axis``."""
        def cost(z: torch.Tensor) -> torch.Tensor:
            inner = line[1:-1] + chord * z[:, None] * axis
            path = torch.cat([line[:1], inner, line[-1:]])[None, None]
            return model.cost(path, free_context(), incoming).sum()
        return torch.autograd.functional.hessian(cost, torch.zeros(segs - 1, dtype=torch.float64))

    def ridge_free(metric: torch.Tensor) -> torch.Tensor:
        return metric - 1e-6 * metric.diagonal().mean() / (1 + 1e-6) * torch.eye(segs - 1, dtype=torch.float64)

    model = LearnedModel(smooth, scales, waypoints=segs)
    metric = ridge_free(model.metric(torch.tensor([chord], dtype=torch.float64), segs, heading)[0])
    for axis in (direction, torch.stack([-direction[1], direction[0]])):
        torch.testing.assert_close(metric, hessian(model, axis), rtol=1e-6, atol=1e-9)
    length = LearnedModel(weights(length=1.3), scales, waypoints=segs)
    bend = ridge_free(length.metric(torch.tensor([chord], dtype=torch.float64), segs, False)[0])
    normal = torch.stack([-direction[1], direction[0]])
    torch.testing.assert_close(bend, hessian(length, normal), rtol=1e-3, atol=1e-6)


def test_legibml_train_through_main_resumes_to_the_uninterrupted_model(tmp_path: Path, monkeypatch,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    from legibml.cli import main

    config = small_config(tmp_path)
    assert main(["train", str(config), "--out", str(tmp_path / "full"), "--quiet"]) == 0
    _interrupt_in_round_2(monkeypatch, config, tmp_path / "cut")
    capsys.readouterr()
    assert main(["train", str(config), "--out", str(tmp_path / "cut"), "--quiet", "--resume"]) == 0
    assert "resuming from" in capsys.readouterr().out
    full, resumed = LearnedModel.load(tmp_path / "full" / "tiny.pt"), LearnedModel.load(tmp_path / "cut" / "tiny.pt")
    torch.testing.assert_close(resumed.weights, full.weights, rtol=0, atol=1e-10)
    cards = [json.loads((tmp_path / where / "tiny.json").read_text()) for where in ("full", "cut")]
    assert cards[0]["evaluation"] == cards[1]["evaluation"] and cards[1]["training"]["resumed_after_round"] == 1
