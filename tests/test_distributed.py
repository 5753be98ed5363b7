"""Dask evaluation: the same results and archives as serial evaluation; replay stays local; config errors."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_search_job import tiny_config

from legibml.compiled import MESSAGE
from legibml.errors import ConfigError
from legibml.human import ShortestPathModel, load_model
from legibml.scene import Scene
from legibml.search import LayoutEncoding, LayoutProblem, load_search_config, run_search
from legibml.search.distributed import DaskEvaluator
from tests.network import free_port

MEASURES = ["min_item_distance", "active_barriers"]
ROOT = Path(__file__).resolve().parents[1]


def tabletop_problem(tabletop: Scene) -> LayoutProblem:
    return LayoutProblem(tabletop, ShortestPathModel(tabletop.clearance), LayoutEncoding(tabletop, barriers=2),
                         MEASURES)


def layouts(problem: LayoutProblem, count: int) -> np.ndarray:
    """Half near the scene's own layout (mostly feasible), half random (mostly not)."""
    rng = np.random.default_rng(3)
    x = problem.encoding.sample(count, rng)
    x[: count // 2] = problem.encoding.encode(problem.scene) + rng.normal(0.0, 0.3, (count // 2, x.shape[1]))
    return x


@pytest.fixture(scope="module")
def cluster(tabletop: Scene) -> Iterator[DaskEvaluator]:
    """A 2-worker LocalCluster started by an evaluator, shared by the tests (startup takes seconds)."""
    with DaskEvaluator(tabletop_problem(tabletop), workers=2) as evaluator:
        yield evaluator


def test_chunked_dask_evaluation_equals_serial(tabletop: Scene, cluster: DaskEvaluator) -> None:
    problem = tabletop_problem(tabletop)
    x = layouts(problem, 24)
    assert cluster.threads == 2 and cluster.chunk_size is None
    address = cluster.client.scheduler.address
    for jacobian in (False, True):
        serial = problem.compute(x, jacobian)
        assert serial["feasible"].any() and not serial["feasible"].all()
        dask = cluster(x, jacobian)  # two even pieces against the whole batch
        assert dask.keys() == serial.keys()
        np.testing.assert_array_equal(dask["feasible"], serial["feasible"])
        for key in serial:  # up to the last bit (legibml.search.distributed)
            np.testing.assert_allclose(dask[key], serial[key], rtol=0, atol=1e-12, err_msg=key)
        pieces = tabletop_problem(tabletop)
        pieces.chunk_size = 5
        with DaskEvaluator(pieces, scheduler_address=address) as joined:
            dask = joined(x, jacobian)
        chunked = pieces.compute(x, jacobian)
        for key in serial:  # the same pieces: bit for bit
            np.testing.assert_array_equal(dask[key], chunked[key], err_msg=key)
            np.testing.assert_allclose(chunked[key], serial[key], rtol=0, atol=1e-12, err_msg=key)


def test_learned_model_on_dask_equals_serial_in_the_same_pieces(tabletop: Scene, cluster: DaskEvaluator) -> None:
    model = load_model(str(ROOT / "models" / "reaching.pt"), tabletop.clearance)
    problem = LayoutProblem(tabletop, model, LayoutEncoding(tabletop, barriers=2), MEASURES, chunk_size=2)
    x = layouts(problem, 4)
    with DaskEvaluator(problem, scheduler_address=cluster.client.scheduler.address) as joined:
        dask = joined(x, False)
    serial = problem.compute(x, False)
    assert np.isfinite(serial["objective"]).all()
    for key in serial:
        np.testing.assert_array_equal(dask[key], serial[key], err_msg=key)


def test_problem_uses_evaluator_and_replays_locally(tabletop: Scene, cluster: DaskEvaluator) -> None:
    problem = tabletop_problem(tabletop)
    x = layouts(problem, 6)
    serial = problem.compute(x, jacobian=True)
    problem = problem.running(evaluator=cluster)  # the fixture's problem has the same definition
    objective, measures, jacobian, feasible = problem.values_and_jacobians(x)
    np.testing.assert_allclose(objective, serial["objective"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(jacobian, serial["jacobian"], rtol=0, atol=1e-12)
    assert problem.evaluations == 6 and len(problem.log) == 1

    def unreachable(solutions: np.ndarray, jacobian: bool) -> dict[str, np.ndarray]:
        raise AssertionError("a replayed call reached the evaluator")

    resumed = tabletop_problem(tabletop)
    resumed = resumed.running(list(problem.log), unreachable)
    replayed = resumed.values_and_jacobians(x)
    for got, want in zip(replayed, (objective, measures, jacobian, feasible)):
        np.testing.assert_array_equal(got, want)


def distributed_config(path: Path, address: str) -> Path:
    text = path.read_text() + f'\n[distributed]\nscheduler_address = "{address}"\n'
    out = path.with_name(path.stem + "-dask.toml")
    out.write_text(text)
    return out


@pytest.mark.parametrize("algorithm", ["cma-mega", "cma-me"])
def test_search_on_dask_equals_serial(tmp_path: Path, algorithm: str, cluster: DaskEvaluator) -> None:
    config = tiny_config(tmp_path, algorithm, iterations=3)
    serial = run_search(config, output=tmp_path / "serial", progress=False, log=lambda _: None)
    dask_config = distributed_config(config, cluster.client.scheduler.address)
    assert load_search_config(dask_config).distributed.active
    dask = run_search(dask_config, output=tmp_path / "dask", progress=False, log=lambda _: None)
    a, b = serial.archive.data(), dask.archive.data()
    oa, ob = np.argsort(a["index"]), np.argsort(b["index"])
    assert len(oa) > 0
    np.testing.assert_array_equal(a["index"][oa], b["index"][ob])
    for key in ("objective", "measures", "solution"):
        np.testing.assert_allclose(a[key][oa], b[key][ob], rtol=0, atol=1e-12, err_msg=key)
    assert serial.report["evaluations"] == dask.report["evaluations"]
    assert cluster.client.submit(sum, [1, 2]).result() == 3  # the joined cluster outlives the search


def test_unreachable_scheduler_names_the_field(tmp_path: Path) -> None:
    port = free_port()
    config = distributed_config(tiny_config(tmp_path, "cma-me", iterations=1), f"tcp://127.0.0.1:{port}")
    config.write_text(config.read_text() + "connect_timeout = 1\n")
    with pytest.raises(ConfigError, match=r"cma-me-dask.toml: distributed.scheduler_address: cannot reach a Dask "
                                          rf"scheduler at 'tcp://127.0.0.1:{port}' within 1 s"):
        run_search(config, output=tmp_path / "out", progress=False, log=lambda _: None)


@pytest.mark.parametrize(
    ("table", "pattern"),
    [
        ("workers = 0", r"distributed.workers: input should be greater than or equal to 1"),
        ("workers = -2", r"distributed.workers: input should be greater than or equal to 1"),
        ("chunk_size = 0", r"distributed.chunk_size: input should be greater than or equal to 1"),
        ("worker = 2", r"distributed.worker: unknown field"),
        ("enabled = 3", r"distributed.enabled: input should be a valid boolean"),
        ("scheduler_address = 8786", r"distributed.scheduler_address: input should be a valid string"),
        ('scheduler_address = ""', r"distributed.scheduler_address: string should have at least 1 character"),
        ("connect_timeout = -1", r"distributed.connect_timeout: input should be greater than 0"),
    ],
)
def test_bad_distributed_configs(tmp_path: Path, table: str, pattern: str) -> None:
    path = tiny_config(tmp_path, "cma-me")
    path.write_text(path.read_text() + f"\n[distributed]\n{table}\n")
    with pytest.raises(ConfigError, match=r"cma-me.toml: " + pattern):
        load_search_config(path)


def test_a_scheduler_without_workers_is_a_clear_error(tmp_path: Path) -> None:
    from distributed import LocalCluster

    with LocalCluster(n_workers=0, processes=False, dashboard_address="127.0.0.1:0",
                      scheduler_kwargs={"dashboard": False}) as empty:
        config = distributed_config(tiny_config(tmp_path, "cma-me", iterations=1), empty.scheduler_address)
        config.write_text(config.read_text() + "connect_timeout = 1\n")
        with pytest.raises(ConfigError, match=r"distributed.scheduler_address: the Dask scheduler at .* has no "
                                              r"workers \(none joined within 1 s\)"):
            run_search(config, output=tmp_path / "out", progress=False, log=lambda _: None)


@pytest.mark.parametrize("address", ["foo://bar", "notaurl", "tcp://[::1"])
def test_a_malformed_scheduler_address_is_a_clear_error(tmp_path: Path, address: str) -> None:
    config = distributed_config(tiny_config(tmp_path, "cma-me", iterations=1), address)
    with pytest.raises(ConfigError, match=r"distributed.scheduler_address: cannot reach a Dask scheduler at"):
        run_search(config, output=tmp_path / "out", progress=False, log=lambda _: None)


def test_an_unreachable_scheduler_ends_the_command_with_one_line(tmp_path: Path) -> None:
    port = free_port()
    config = distributed_config(tiny_config(tmp_path, "cma-me", iterations=1), f"tcp://127.0.0.1:{port}")
    config.write_text(config.read_text() + "connect_timeout = 1\n")
    job = subprocess.run([sys.executable, "-m", "legibml", "search", str(config), "--out", str(tmp_path / "out"),
                          "--quiet"],
                         capture_output=True, text=True, timeout=120)
    assert job.returncode == 2
    lines = [line for line in job.stderr.strip().splitlines() if line != MESSAGE]  # (a cold cache compiles first)
    assert len(lines) == 1 and "cannot reach a Dask scheduler" in lines[0], job.stderr  # no traceback, even later


def test_a_failed_connection_leaves_no_output_folder(tmp_path: Path) -> None:
    config = distributed_config(tiny_config(tmp_path, "cma-me", iterations=1), "notaurl")
    with pytest.raises(ConfigError, match="cannot reach a Dask scheduler"):
        run_search(config, output=tmp_path / "out", progress=False, log=lambda _: None)
    assert not (tmp_path / "out").exists()
