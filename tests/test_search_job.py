"""Search jobs: every algorithm runs and stores only feasible elites; DQD Jacobians; configs; repeatability."""

from __future__ import annotations

import json
import os
import re
import signal
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from ribs.archives import GridArchive
from ribs.emitters import GaussianEmitter

from legibml.errors import ConfigError
from legibml.human import ShortestPathModel
from legibml.scene import Scene
from legibml.search import ALGORITHMS, LayoutEncoding, LayoutProblem, job, load_search_config, run_search
from legibml.search.algorithms import OWN_LOOPS, SCHEDULERS, RandomEmitter, Searcher, SwitchingEmitter
from legibml.search.config import AlgorithmSpec
from tests.differences import central_differences

ROOT = Path(__file__).resolve().parents[1]


@contextmanager
def stopping_after(iterations: int | None = None, states: int | None = None) -> Iterator[None]:
    """Searches in the block get one SIGINT, as a person's Ctrl-C, once this many iterations (or schedule
    states' searches) have ended."""
    ended = [0]

    def ended_one(count: int) -> None:
        ended[0] += 1
        if ended[0] == count:
            os.kill(os.getpid(), signal.SIGINT)

    step, state_search = Searcher.step, job.search_state

    def counted_step(self: Searcher, deadline: float | None = None) -> None:
        step(self, deadline)
        if iterations is not None:
            ended_one(iterations)

    def counted_state(*args, **kwargs):
        result = state_search(*args, **kwargs)
        if states is not None:
            ended_one(states)
        return result

    Searcher.step, job.search_state = counted_step, counted_state  # type: ignore[method-assign]
    try:
        yield
    finally:
        Searcher.step, job.search_state = step, state_search  # type: ignore[method-assign]


def tiny_config(tmp_path: Path, algorithm: str, iterations: int = 2) -> Path:
    text = f"""
scene = "{(ROOT / 'search' / 'scenes' / 'tabletop.toml').as_posix()}"
seed = 1
output = "out"

[layout]
barriers = 2
barrier_size = [0.1, 0.02]

[archive]
measures = ["min_item_distance", "active_barriers"]
dims = [6, 3]
ranges = [[0.05, 0.2], [-0.5, 2.5]]

[algorithm]
name = "{algorithm}"
emitters = 1
batch_size = 4
initial = 12

[budget]
iterations = {iterations}
"""
    path = tmp_path / f"{algorithm}.toml"
    path.write_text(text)
    return path



def test_every_configurable_algorithm_has_a_scheduler_or_its_own_loop() -> None:
    assert set(SCHEDULERS) | set(OWN_LOOPS) == set(ALGORITHMS)
    assert not set(SCHEDULERS) & set(OWN_LOOPS)

@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_every_algorithm_stores_only_feasible_elites(tmp_path: Path, algorithm: str) -> None:
    # About one random layout in five is feasible on the tabletop: 8 iterations give each algorithm a few.
    result = run_search(tiny_config(tmp_path, algorithm, iterations=8), progress=False, log=lambda _: None)
    report = json.loads((result.output / "report.json").read_text())
    assert {"qd_score", "coverage", "best_objective", "baseline_objective", "evaluations", "wall_seconds"} <= set(report)
    assert 1 <= report["best_found_at"] <= report["evaluations"]
    assert report["beta_from"] == "scene default" and report["out_of_domain"]["baseline"] == 0.0
    data = result.archive.data()
    assert len(data["solution"]) > 0
    scene = Scene.from_file(ROOT / "search" / "scenes" / "tabletop.toml")
    encoding = LayoutEncoding(scene, barriers=2, barrier_size=(0.1, 0.02))
    assert encoding.feasible(np.asarray(data["solution"])).all()
    best = Scene.from_file(result.output / "best.toml")  # a scene file legibml score reads
    assert best.item_ids == scene.item_ids
    assert (result.output / "heatmap.png").exists() and (result.output / "best.png").exists()
    assert len(list((result.output / "elites").glob("cell-*.toml"))) == len(data["solution"])


def test_same_seed_same_archive(tmp_path: Path) -> None:
    a = run_search(tiny_config(tmp_path, "cma-me"), output=tmp_path / "a", progress=False, log=lambda _: None)
    b = run_search(tiny_config(tmp_path, "cma-me"), output=tmp_path / "b", progress=False, log=lambda _: None)
    da, db = a.archive.data(), b.archive.data()
    order_a, order_b = np.argsort(da["index"]), np.argsort(db["index"])
    np.testing.assert_array_equal(da["index"][order_a], db["index"][order_b])
    np.testing.assert_allclose(da["objective"][order_a], db["objective"][order_b])


@pytest.mark.parametrize("algorithm", ["map-elites", "cma-mega"])
def test_a_cold_starts_warm_up_leaves_the_search_as_it_is(tmp_path: Path, monkeypatch, algorithm: str) -> None:
    """After a cold start (a loop compiled), one unrecorded layout with barriers is evaluated before the loop."""
    warm = run_search(tiny_config(tmp_path, algorithm), output=tmp_path / "warm", progress=False, log=lambda _: None)
    original, jacobians = job._warm_up, []

    def warm_up(*args, jacobian: bool) -> None:
        jacobians.append(jacobian)
        original(*args, jacobian=jacobian)

    monkeypatch.setattr(job, "compiled_here", lambda: True)
    monkeypatch.setattr(job, "_warm_up", warm_up)
    cold = run_search(tiny_config(tmp_path, algorithm), output=tmp_path / "cold", progress=False, log=lambda _: None)
    assert jacobians == [algorithm == "cma-mega"]  # the gradient emitters' Jacobians compile too
    assert cold.report["evaluations"] == warm.report["evaluations"]
    dw, dc = warm.archive.data(), cold.archive.data()
    np.testing.assert_array_equal(np.sort(dw["index"]), np.sort(dc["index"]))
    np.testing.assert_array_equal(dw["objective"][np.argsort(dw["index"])], dc["objective"][np.argsort(dc["index"])])


def test_dqd_jacobians_match_finite_differences(tabletop_barriers: Scene) -> None:
    encoding = LayoutEncoding(tabletop_barriers, barriers=2)
    problem = LayoutProblem(tabletop_barriers, ShortestPathModel(tabletop_barriers.clearance), encoding,
                            ["min_item_distance", "mean_pairwise_distance", "active_barriers"])
    x0 = encoding.encode(tabletop_barriers)[None]
    _, _, jac, feasible = problem.values_and_jacobians(x0)
    assert feasible.all()
    fd = central_differences(problem.smooth_values, torch.as_tensor(x0)).numpy()
    for i in range(x0.shape[1]):
        np.testing.assert_allclose(jac[0, :, i], fd[0, :, i], rtol=1e-4, atol=1e-5, err_msg=encoding.names[i])


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (('measures = ["min_item_distance", "active_barriers"]', 'measures = ["min_item_distance", "beauty"]'),
         r"archive.measures\[1\]: unknown measure 'beauty'"),
        (("dims = [6, 3]", "dims = [6]"), r"archive.dims: expected 2 entries"),
        (('name = "cma-me"', 'name = "cma-xx"'), r"algorithm.name: input should be 'cma-mega'"),
        (("ranges = [[0.05, 0.2], [-0.5, 2.5]]", "ranges = [[0.2, 0.05], [-0.5, 2.5]]"),
         r"archive.ranges\[0\]: expected lo < hi"),
        (("iterations = 2", "iterations = 0"), r"budget.iterations: input should be greater than or equal to 1"),
        (("iterations = 2", 'iterations = "2"'), r"budget.iterations: input should be a valid integer \(got '2'\)"),
        (("seed = 1", "seed = -1"), r"seed: input should be greater than or equal to 0"),
        (("seed = 1", "seed = 1e20"), r"seed: input should be a valid integer"),
        (("barriers = 2", "barriers = true"), r"layout.barriers: input should be a valid integer \(got True\)"),
        (("seed = 1", "seed = 1\nmodel_iterations = 0"), r"model_iterations: input should be greater than or equal to 1"),
    ],
)
def test_bad_search_configs(tmp_path: Path, edit: tuple[str, str], pattern: str) -> None:
    path = tiny_config(tmp_path, "cma-me")
    path.write_text(path.read_text().replace(*edit))
    with pytest.raises(ConfigError, match=r"cma-me.toml: " + pattern):
        load_search_config(path)


def test_a_learned_models_search_iterations_come_from_the_config(tmp_path: Path) -> None:
    path = tiny_config(tmp_path, "map-elites", iterations=1)
    text = path.read_text().replace("seed = 1", f'seed = 1\nmodel = "{(ROOT / "models" / "reaching.pt").as_posix()}"'
                                               "\nmodel_iterations = 7")
    path.write_text(text)
    lines: list[str] = []
    result = run_search(path, progress=False, log=lines.append)
    assert result.report["model_iterations"] == 7 and any("7 L-BFGS iterations" in line for line in lines)
    path.write_text(text.replace(f'model = "{(ROOT / "models" / "reaching.pt").as_posix()}"\n', ""))
    shortest = run_search(path, progress=False, log=lambda _: None, overwrite=True)  # nothing to set: no optimiser
    assert shortest.report["model_iterations"] is None


def test_shipped_search_configs_load() -> None:
    configs = sorted((ROOT / "search").glob("*.toml"))
    assert {p.stem for p in configs} >= {"tabletop", "tabletop-tung2023-measures", "tabletop-peer-measures", "warehouse"}
    for path in configs:
        load_search_config(path)


@pytest.mark.parametrize("algorithm", ["cma-mega", "tung2023"])
def test_resume_equals_uninterrupted(tmp_path: Path, algorithm: str) -> None:
    config = tiny_config(tmp_path, algorithm, iterations=4)
    full = run_search(config, output=tmp_path / "full", progress=False, log=lambda _: None)
    with stopping_after(iterations=2), pytest.raises(KeyboardInterrupt):
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None)
    assert (tmp_path / "cut" / "checkpoint.pt").exists()
    resumed = run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None, resume=True)
    a, b = full.archive.data(), resumed.archive.data()
    oa, ob = np.argsort(a["index"]), np.argsort(b["index"])
    np.testing.assert_array_equal(a["index"][oa], b["index"][ob])
    np.testing.assert_array_equal(a["solution"][oa], b["solution"][ob])
    assert full.report["evaluations"] == resumed.report["evaluations"]
    assert not (tmp_path / "cut" / "checkpoint.pt").exists()


def test_resume_refuses_another_config(tmp_path: Path) -> None:
    config = tiny_config(tmp_path, "cma-me", iterations=3)
    with stopping_after(iterations=1), pytest.raises(KeyboardInterrupt):
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None)
    config.write_text(config.read_text().replace("seed = 1", "seed = 2"))
    with pytest.raises(ConfigError, match=r"checkpoint.pt: config_digest: cannot resume: the checkpoint was made "
                       r"with other settings \(delete it or search without --resume\)"):
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None, resume=True)


class _CountingModel(ShortestPathModel):
    """The shortest-path model, counting the layouts it is asked to plan in."""

    def __init__(self, clearance: float) -> None:
        super().__init__(clearance)
        self.layouts = 0

    def plan(self, scene, sources, targets, heading=None):
        self.layouts += scene.size
        return super().plan(scene, sources, targets, heading)


def test_infeasible_rows_never_reach_the_human_model(tabletop: Scene) -> None:
    model = _CountingModel(tabletop.clearance)
    encoding = LayoutEncoding(tabletop, barriers=2, barrier_size=(0.1, 0.02))
    problem = LayoutProblem(tabletop, model, encoding, ["min_item_distance", "active_barriers"])
    x = encoding.sample(40, 3)
    feasible = encoding.feasible(x)
    assert 0 < feasible.sum() < len(x)
    model.layouts = 0
    result = problem.compute(x)
    assert model.layouts == feasible.sum()  # the objective planned in the feasible layouts only
    assert (result["objective"][~feasible] == problem.floor - 1.0).all()
    assert (result["objective"][feasible] > problem.floor).all()


def _searcher(tabletop: Scene, algorithm: str, emitters: int = 2, initial: int = 4) -> tuple[Searcher, LayoutProblem]:
    encoding = LayoutEncoding(tabletop, barriers=2, barrier_size=(0.1, 0.02))
    problem = LayoutProblem(tabletop, ShortestPathModel(tabletop.clearance), encoding,
                            ["min_item_distance", "active_barriers"])
    archive = GridArchive(solution_dim=encoding.solution_dim, dims=[6, 3], ranges=[(0.05, 0.2), (-0.5, 2.5)],
                          learning_rate=1.0, threshold_min=problem.floor, qd_score_offset=problem.floor, seed=0)
    spec = AlgorithmSpec(name=algorithm, emitters=emitters, batch_size=4, initial=initial)
    return Searcher(spec, problem, archive, encoding.encode(tabletop), 0), problem


@pytest.mark.parametrize("algorithm", ["map-elites", "cma-mega", "cma-me"])
def test_emitters_get_distinct_starts(tabletop: Scene, algorithm: str) -> None:
    searcher, problem = _searcher(tabletop, algorithm)
    emitters = searcher.scheduler.emitters
    if algorithm == "map-elites":
        first = [e._initial_solutions for e in emitters]
        assert not np.array_equal(first[0], first[1])
    else:
        starts = [np.asarray(e.x0) for e in emitters if not isinstance(e, GaussianEmitter)]
        assert len(starts) == 2 and not np.array_equal(starts[0], starts[1])
        assert problem.encoding.feasible(np.stack(starts)).all()


def test_random_search_is_one_emitter_of_random_layouts_on_pyribs_scheduler(tabletop: Scene) -> None:
    searcher, problem = _searcher(tabletop, "random")
    (emitter,) = searcher.scheduler.emitters
    assert isinstance(emitter, RandomEmitter) and emitter.batch_size == 2 * 4  # emitters x batch size
    again, _ = _searcher(tabletop, "random")
    np.testing.assert_array_equal(again.scheduler.ask(), emitter.ask())  # the search's seed draws the same layouts
    searcher, problem = _searcher(tabletop, "random")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an infeasible batch is no warning
        while searcher.archive.empty:
            searcher.step()
    assert all(len(call["solutions"]) == 8 for call in problem.log)  # one call a step, one batch
    rows = np.concatenate([call["solutions"].numpy() for call in problem.log])
    assert len(np.unique(rows, axis=0)) == len(rows)
    kept = searcher.archive.data()["solution"]
    assert all(any(np.array_equal(elite, row) for row in rows) for elite in kept)  # the archive holds only them


def test_switching_emitter_toggles_one_switch_in_half_of_its_children() -> None:
    k, n, batch = 2, 7, 4000
    archive = GridArchive(solution_dim=n, dims=[3], ranges=[(-0.5, 2.5)], seed=0)
    parent = np.zeros(n)
    parent[-k:] = [0.7, -1.3]  # barrier 0 shown, barrier 1 hidden
    archive.add(parent[None], [1.0], [[1.0]])
    emitter = SwitchingEmitter(archive, slice(n - k, n), sigma=0.5, x0=np.zeros(n), batch_size=batch, seed=3)
    children = emitter.ask()
    assert children.shape == (batch, n)
    switches = children[:, -k:]
    assert set(np.unique(switches)) <= {-1.0, 1.0}  # no noise on the switches: set to +-1
    toggled = (switches > 0) != (parent[-k:] > 0)
    assert toggled.sum(1).max() == 1  # never two at once
    bound = 4 * np.sqrt(0.25 / batch)  # 4 sigma of a binomial share
    assert abs(toggled.any(1).mean() - 0.5) < bound
    assert np.all(np.abs(toggled.mean(0) - 0.25) < bound)  # the toggled switch chosen uniformly
    noise = children[:, : n - k] - parent[: n - k]
    np.testing.assert_allclose(noise.std(0), 0.5, rtol=0.1)
    again = SwitchingEmitter(archive, slice(n - k, n), sigma=0.5, x0=np.zeros(n), batch_size=batch, seed=3)
    np.testing.assert_array_equal(again.ask(), children)  # seeded


def test_switching_emitter_mutates_its_start_while_the_archive_is_empty() -> None:
    archive = GridArchive(solution_dim=4, dims=[3], ranges=[(-0.5, 2.5)], seed=0)
    x0 = np.array([0.3, -0.2, 0.0, -1.0])
    children = SwitchingEmitter(archive, slice(3, 4), sigma=0.1, x0=x0, batch_size=400, seed=0).ask()
    assert children.shape == (400, 4) and set(np.unique(children[:, 3])) == {-1.0, 1.0}
    assert abs((children[:, 3] > 0).mean() - 0.5) < 0.1  # K = 1: half the children show the barrier
    np.testing.assert_allclose(children[:, :3].mean(0), x0[:3], atol=0.03)


def test_gradient_search_adds_its_switching_emitters_random_initial_layouts_first(tabletop: Scene) -> None:
    # The gradient emitters' first tell fills the archive, so the emitter beside them would never see
    # its initial layouts: the first step evaluates and adds them before the gradients.
    searcher, problem = _searcher(tabletop, "cma-mega", initial=16)
    searcher.step()
    fill, dqd = problem.log[0], problem.log[1]
    assert len(fill["solutions"]) == 16 and "jacobian" not in fill and "jacobian" in dqd
    rows = fill["solutions"].numpy()
    assert len(np.unique(rows, axis=0)) == 16
    feasible = fill["feasible"].numpy()
    assert feasible.any()
    elites = searcher.archive.data()["solution"]
    kept = [any(np.array_equal(row, elite) for elite in elites) for row in rows[feasible]]
    assert any(kept)
    searcher.step()
    assert sum(len(call["solutions"]) == 16 and "jacobian" not in call for call in problem.log) == 1  # once only


def test_gradient_search_switches_barriers_and_improves_on_its_start(tabletop: Scene) -> None:
    searcher, problem = _searcher(tabletop, "cma-mega")
    first = None
    for _ in range(6):
        searcher.step()
        if first is None:
            first = float(np.max([c["objective"].max() for c in problem.log]))
    data = searcher.archive.data()
    assert len(np.unique(data["measures"][:, 1])) >= 2  # elites with different numbers of active barriers
    assert float(data["objective"].max()) > first


def test_a_resume_interrupted_while_replaying_keeps_the_longer_checkpoint(tmp_path: Path) -> None:
    config = tiny_config(tmp_path, "cma-me", iterations=6)
    with stopping_after(iterations=4), pytest.raises(KeyboardInterrupt):
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None)
    ckpt = tmp_path / "cut" / "checkpoint.pt"
    with stopping_after(iterations=1), pytest.raises(KeyboardInterrupt):  # stopped again after 1 replayed iteration
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None, resume=True)
    assert int(torch.load(ckpt, weights_only=True)["iterations"]) == 4


def test_resume_refuses_a_changed_scene_or_an_altered_record(tmp_path: Path) -> None:
    scene = tmp_path / "scene.toml"
    scene.write_text((ROOT / "search" / "scenes" / "tabletop.toml").read_text())
    config = tiny_config(tmp_path, "cma-me", iterations=3)
    config.write_text(config.read_text().replace((ROOT / "search" / "scenes" / "tabletop.toml").as_posix(),
                                                 scene.as_posix()))
    with stopping_after(iterations=1), pytest.raises(KeyboardInterrupt):
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None)
    with pytest.raises(ConfigError, match="checkpoint of an earlier run is here"):
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None)
    ckpt = tmp_path / "cut" / "checkpoint.pt"
    state = torch.load(ckpt, weights_only=True)
    state["calls"][-1]["objective"][0] = 99999.0
    torch.save(state, ckpt)
    with pytest.raises(ConfigError, match="does not match its digest"):
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None, resume=True)
    scene.write_text(scene.read_text().replace("penalty = 1.0", "penalty = 2.0"))
    with pytest.raises(ConfigError, match="config_digest: cannot resume: the checkpoint was made with another "
                       r"scene.toml \(delete it"):
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None, resume=True)


def _forged(ckpt: Path, edit) -> None:
    """Edit a checkpoint's state and recompute its record's digest, as anyone can."""
    from legibml.checkpoint import record_digest

    state = torch.load(ckpt, weights_only=True)
    edit(state)
    if isinstance(state.get("calls"), list) and all(isinstance(c, dict) for c in state["calls"]):
        try:
            state["calls_digest"] = record_digest(state["calls"])
        except (AttributeError, TypeError):  # a retyped field: the digest cannot be recomputed either
            pass
    torch.save(state, ckpt)


def _set(state: dict, call: int, key: str, value) -> None:
    state["calls"][call][key] = value


def _best_row(state: dict) -> tuple[int, int]:
    """The call and row of the record's best feasible objective."""
    best = max(((k, row) for k, call in enumerate(state["calls"]) for row in np.flatnonzero(call["feasible"].numpy())),
               key=lambda kr: float(state["calls"][kr[0]]["objective"][kr[1]]))
    return best[0], int(best[1])


def _infeasible_row(state: dict) -> tuple[int, int]:
    return next((k, int(np.flatnonzero(~c["feasible"].numpy())[0])) for k, c in enumerate(state["calls"])
                if not c["feasible"].all())


def _raise_best(state: dict) -> None:
    k, row = _best_row(state)
    state["calls"][k]["objective"][row] = 99999.0


def _move_best(state: dict) -> None:
    k, row = _best_row(state)
    state["calls"][k]["measures"][row, 0] = 0.199  # another cell of min_item_distance


def _make_feasible(state: dict) -> None:
    k, row = _infeasible_row(state)
    state["calls"][k]["feasible"][row] = True
    state["calls"][k]["objective"][row] = 5.0


def _set(state: dict, call: int, key: str, value) -> None:
    state["calls"][call][key] = value


FORGERIES = [
    (_raise_best, r"calls\[\d+\]: cannot resume: layouts 0-\d+ of this call score otherwise than the record says"),
    (_move_best, r"calls\[\d+\]: cannot resume: layouts 0-\d+ of this call score otherwise"),
    (_make_feasible, r"calls(\[\d+\])?: cannot resume: (layouts 0-\d+ of this call score otherwise|the record's "
     "layouts are not those)"),
    (lambda s: s["calls"][1]["solutions"].__setitem__((0, 0), 0.123),
     r"calls: cannot resume: the record's layouts are not those this search proposes"),
    (lambda s: s["calls"][0].pop("measures"), r"calls\[0\]: cannot resume: expected solutions, objective, measures, "
     r"feasible \(and jacobian\), got feasible, objective, solutions"),
    (lambda s: _set(s, 0, "objective", s["calls"][0]["objective"].tolist()),
     r"calls\[0\].objective: cannot resume: expected a \(12,\) torch.float64 tensor, got list"),
    (lambda s: _set(s, 1, "feasible", s["calls"][1]["feasible"].double()),
     r"calls\[1\].feasible: cannot resume: expected a \(4,\) torch.bool tensor, got \(4,\) torch.float64"),
    (lambda s: _set(s, 1, "objective", torch.full((4,), float("nan"), dtype=torch.float64)),
     r"calls\[1\].objective: cannot resume: expected finite objectives"),
    (lambda s: s.__setitem__("iterations", "2"), r"iterations: cannot resume: expected a count of iterations, got str"),
    (lambda s: s.__setitem__("calls", {}), r"calls: cannot resume: expected a list of calls, got dict"),
]


@pytest.mark.parametrize("edit, pattern", FORGERIES)
def test_a_forged_or_malformed_checkpoint_is_refused_in_one_line(tmp_path: Path, edit, pattern: str) -> None:
    """The record's digest is unkeyed: a resume re-evaluates the replayed elites, and checks the types."""
    config = tiny_config(tmp_path, "map-elites", iterations=3)
    with stopping_after(iterations=2), pytest.raises(KeyboardInterrupt):
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None)
    ckpt = tmp_path / "cut" / "checkpoint.pt"
    _forged(ckpt, edit)
    with pytest.raises(ConfigError, match=r"cut/checkpoint.pt: " + pattern) as caught:
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None, resume=True)
    assert "\n" not in str(caught.value)


def test_no_forged_call_reaches_the_outputs(tmp_path: Path) -> None:
    """Every call's objectives raised in turn (the digest recomputed), on CMA-ME: the resume refuses the record,
    or the forgery changed nothing the search reports (the archive is the uninterrupted run's)."""
    config = tiny_config(tmp_path, "cma-me", iterations=4)
    full = run_search(config, output=tmp_path / "full", progress=False, log=lambda _: None).archive.data()
    with stopping_after(iterations=3), pytest.raises(KeyboardInterrupt):
        run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None)
    ckpt = tmp_path / "cut" / "checkpoint.pt"
    genuine = ckpt.read_bytes()
    calls = len(torch.load(ckpt, weights_only=True)["calls"])
    refused = 0
    for k in range(calls):
        ckpt.write_bytes(genuine)
        _forged(ckpt, lambda s, k=k: s["calls"][k]["objective"].add_(0.25))
        try:
            result = run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None, resume=True)
        except ConfigError as exc:
            assert re.search(r"cut/checkpoint.pt: calls(\[\d+\])?: cannot resume", str(exc)), exc
            refused += 1
            continue
        data = result.archive.data()  # accepted: the forged call held no elite and changed no proposal
        oa, ob = np.argsort(full["index"]), np.argsort(data["index"])
        np.testing.assert_array_equal(full["index"][oa], data["index"][ob])
        np.testing.assert_array_equal(full["objective"][oa], data["objective"][ob])
        with stopping_after(iterations=3), pytest.raises(KeyboardInterrupt):
            run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None, overwrite=True)
        genuine = ckpt.read_bytes()
    assert refused >= 1


def test_the_spot_checks_reach_calls_that_hold_no_elite(tmp_path: Path, monkeypatch) -> None:
    """A lowered value only removes a layout from the archive: a call whose forgery the elites' checks pass
    is refused once a spot check draws it."""
    config = tiny_config(tmp_path, "cma-me", iterations=4)

    def cut() -> bytes:
        with stopping_after(iterations=3), pytest.raises(KeyboardInterrupt):
            run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None, overwrite=True)
        return ckpt.read_bytes()

    ckpt = tmp_path / "cut" / "checkpoint.pt"
    genuine = cut()
    passed = []
    for k in range(len(torch.load(ckpt, weights_only=True)["calls"])):
        for checks in (0, 100):  # none drawn, every call drawn
            monkeypatch.setattr(job, "SPOT_CHECKS", checks)
            ckpt.write_bytes(genuine)
            _forged(ckpt, lambda s, k=k: s["calls"][k]["objective"].sub_(0.5))
            try:
                run_search(config, output=tmp_path / "cut", progress=False, log=lambda _: None, resume=True)
            except ConfigError as exc:
                assert checks == 100 or "score otherwise" in str(exc) or "not those" in str(exc)
                if checks == 100 and passed and passed[-1] == k:
                    assert re.search(rf"calls\[{k}\]: cannot resume: layouts \d+-\d+ of this call score otherwise",
                                     str(exc))
                continue
            assert checks == 0, "every call drawn: a forged call is refused"
            passed.append(k)
            genuine = cut()
    assert passed  # some call held no elite: only a spot check could see its forgery


def test_a_one_measure_archive_of_one_elite_writes_its_report_and_heatmap(tmp_path: Path) -> None:
    path = tiny_config(tmp_path, "map-elites", iterations=2)
    text = path.read_text().replace('measures = ["min_item_distance", "active_barriers"]', 'measures = ["min_item_distance"]')
    text = text.replace("dims = [6, 3]", "dims = [3]").replace("ranges = [[0.05, 0.2], [-0.5, 2.5]]", "ranges = [[0.05, 0.2]]")
    path.write_text(text.replace("barriers = 2", "barriers = 1\nmove_items = false"))
    result = run_search(path, output=tmp_path / "out", progress=False, log=lambda _: None)
    assert result.report["elites"] == 1 and json.loads((tmp_path / "out" / "report.json").read_text())["elites"] == 1
    assert (tmp_path / "out" / "heatmap.png").stat().st_size > 0


def test_a_picture_that_fails_never_costs_the_report(tmp_path: Path, monkeypatch) -> None:
    def broken(*args) -> None:
        raise ValueError("setting an array element with a sequence.")

    monkeypatch.setattr(job, "_heatmap", broken)
    lines: list[str] = []
    run_search(tiny_config(tmp_path, "map-elites", iterations=2), output=tmp_path / "out", progress=False,
               log=lines.append)
    assert json.loads((tmp_path / "out" / "report.json").read_text())["elites"] >= 1
    assert (tmp_path / "out" / "best.png").exists() and not (tmp_path / "out" / "heatmap.png").exists()
    assert f"warning: {tmp_path / 'out' / 'heatmap.png'} not drawn (ValueError: setting an array element" in "\n".join(lines)


def test_a_rerun_leaves_no_stale_elites(tmp_path: Path) -> None:
    config = tiny_config(tmp_path, "random", iterations=8)
    out = tmp_path / "out"
    (out / "elites").mkdir(parents=True)
    (out / "elites" / "cell-99999.toml").write_text("stale")
    run_search(config, output=out, progress=False, log=lambda _: None)
    names = {p.name for p in (out / "elites").iterdir()}
    assert "cell-99999.toml" not in names and len(names) > 0


def test_tung2023_perturbations_move_every_item_whatever_its_id(tabletop: Scene) -> None:
    data = tabletop.to_dict()
    for item in data["items"]:  # ids that once read as barrier variables
        item["id"] = "barrier-" + item["id"]
    data["task"]["subtasks"] = ["barrier-" + s for s in data["task"]["subtasks"]]
    data["task"]["precedence"] = [["barrier-" + a, "barrier-" + b] for a, b in data["task"]["precedence"]]
    scene = Scene.from_dict(data, source="renamed tabletop")
    searcher, _ = _searcher(scene, "tung2023")
    enc = searcher.problem.encoding
    x = enc.encode(scene)
    moves = searcher._perturbations(x)
    assert len(moves) == len(enc.movable) + enc.barriers  # one move per item, one toggle per barrier
    changed = [set(np.flatnonzero(m != x)) for m in moves]
    for k in range(len(enc.movable)):  # the k-th trial moves the k-th item's x and y only
        assert changed[k] == {2 * k, 2 * k + 1}
    for k in range(enc.barriers):  # the toggles switch a barrier on and place it
        toggle = changed[len(enc.movable) + k]
        assert enc.switch_slice.start + k in toggle
        assert toggle <= {enc.switch_slice.start + k} | set(range(enc.barrier_slice.start + 3 * k,
                                                                   enc.barrier_slice.start + 3 * k + 3))


def test_a_search_with_nothing_to_move_is_a_config_error(tmp_path: Path) -> None:
    path = tiny_config(tmp_path, "cma-mega")
    path.write_text(path.read_text().replace("barriers = 2", "barriers = 0\nmove_items = false"))
    with pytest.raises(ConfigError, match=r"cma-mega.toml: layout: nothing to search"):
        run_search(path, output=tmp_path / "out")
    assert not (tmp_path / "out" / "checkpoint.pt").exists()


def test_a_three_measure_archive_writes_its_report_and_heatmap(tmp_path: Path) -> None:
    path = tiny_config(tmp_path, "map-elites", iterations=1)
    text = path.read_text().replace('"active_barriers"]', '"active_barriers", "reading_order"]')
    text = text.replace("dims = [6, 3]", "dims = [6, 3, 2]").replace("[-0.5, 2.5]]", "[-0.5, 2.5], [0.0, 1.0]]")
    path.write_text(text)
    run_search(path, output=tmp_path / "out")
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["elites"] >= 1 and (tmp_path / "out" / "heatmap.png").stat().st_size > 0
    objectives = pd.read_csv(tmp_path / "out" / "archive.csv")["objective"]
    assert report["mean_elite_objective"] == pytest.approx(objectives.mean())
    assert report["best_objective"] == pytest.approx(objectives.max())


def test_the_default_algorithm_is_the_documented_one() -> None:
    assert AlgorithmSpec().name == "map-elites"  # README and RESULTS.md: the best under the learned models


def test_a_count_measure_gets_whole_number_ticks_at_its_cells_and_the_colour_bar_a_label() -> None:
    import matplotlib.pyplot as plt
    from ribs.archives import GridArchive

    from legibml.search.job import heatmap_figure

    archive = GridArchive(solution_dim=2, dims=[4], ranges=[(0.0, 3.0)])
    archive.add(np.zeros((4, 2)), np.array([1.0, 2.0, 3.0, 4.0]), np.array([[0.0], [1.0], [2.0], [3.0]]))
    fig = heatmap_figure(archive, ["active_barriers"])
    ax, bar = fig.axes
    np.testing.assert_allclose(ax.get_xticks(), [0.375, 1.125, 1.875, 2.625])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0", "1", "2", "3"]
    assert bar.get_ylabel() == "objective"
    plt.close(fig)
