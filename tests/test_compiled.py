"""The compiled loops' caches are keyed on all their sources (legibml.compiled), and a cold compile says so."""

from __future__ import annotations

import ast
import importlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from legibml.compiled import MESSAGE, SOURCES, STAMP, compile_lock, refresh

PACKAGE = Path(__file__).resolve().parents[1] / "legibml"


def _compiled_functions(tree: ast.Module) -> list[ast.FunctionDef]:
    """The module's functions decorated with :func:`legibml.compiled.njit`."""
    return [node for node in tree.body if isinstance(node, ast.FunctionDef) and any(
        isinstance(d, ast.Call) and isinstance(d.func, ast.Name) and d.func.id == "njit" for d in node.decorator_list)]


def test_sources_hold_every_module_whose_names_reach_a_compiled_function() -> None:
    """A module with compiled functions, or one whose names (functions, constants) a compiled function reads, is
    among :data:`SOURCES`; and no module compiles with numba's own decorator, past the cache's key."""
    reached = set()
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        if path.name != "compiled.py":
            assert "numba.njit" not in text and "numba.jit" not in text, path
        tree = ast.parse(text)
        functions = _compiled_functions(tree)
        if not functions:
            continue
        reached.add(path.relative_to(PACKAGE).as_posix())
        used = {n.id for f in functions for n in ast.walk(f) if isinstance(n, ast.Name)}
        for node in tree.body:
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("legibml."):
                if node.module != "legibml.compiled" and used & {alias.asname or alias.name for alias in node.names}:
                    reached.add(node.module.removeprefix("legibml.").replace(".", "/") + ".py")
    assert reached == set(SOURCES)


def test_refresh_deletes_the_cached_loops_of_other_sources_only(tmp_path: Path) -> None:
    cached = [tmp_path / "kernel.row_cost-103.py311.nbi", tmp_path / "kernel.row_cost-103.py311.1.nbc"]
    other = tmp_path / "kernel.cpython-311.pyc"
    for path in [*cached, other]:
        path.write_bytes(b"x")
    refresh(tmp_path, "one")  # no stamp: of unknown sources
    assert not any(p.exists() for p in cached) and other.exists()
    assert (tmp_path / STAMP).read_text() == "one"
    for path in cached:
        path.write_bytes(b"x")
    refresh(tmp_path, "one")
    assert all(p.exists() for p in cached)
    refresh(tmp_path, "two")
    assert not any(p.exists() for p in cached) and (tmp_path / STAMP).read_text() == "two"


PROBE = '''
from legibml.compiled import njit
from legibml.human.kernel import COEFFICIENTS


@njit()
def coefficients():
    return COEFFICIENTS
'''


def test_editing_the_kernel_recompiles_a_loop_of_another_module_that_reads_it(tmp_path: Path) -> None:
    """In a copy of the package, a compiled function of another module than the kernel bakes in one of the
    kernel's constants; after the kernel changes, a fresh process sees the new value (numba alone would load
    the probe's cache, whose module did not change) and says it compiles."""
    copy = tmp_path / "legibml"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "human" / "probe.py").write_text(PROBE, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def run() -> tuple[int, str]:
        job = subprocess.run([sys.executable, "-c", "from legibml.human.probe import coefficients; "
                              "print(coefficients())"], cwd=tmp_path, env=env, capture_output=True, text=True,
                             timeout=300)
        assert job.returncode == 0, job.stderr
        return int(job.stdout), job.stderr

    first, said = run()
    assert MESSAGE in said
    again, said = run()
    assert again == first and MESSAGE not in said  # the cache is warm
    kernel = copy / "human" / "kernel.py"
    source = kernel.read_text(encoding="utf-8")
    assert "COEFFICIENTS = len(FEATURES) + 1\n" in source
    kernel.write_text(source.replace("COEFFICIENTS = len(FEATURES) + 1\n", "COEFFICIENTS = len(FEATURES) + 2\n"),
                      encoding="utf-8")
    edited, said = run()
    assert edited == first + 1 and MESSAGE in said


def test_a_workload_compiles_its_loops_once_and_counts_them(monkeypatch) -> None:
    """:func:`legibml.compilation._run` (what each worker of ``legibml compile`` runs): its time, and how many
    loops it compiled; a second run of the same workload in the process compiles none."""
    import torch

    from legibml import compiled
    from legibml.compilation import WORKLOADS, _run

    monkeypatch.setattr(compiled, "_quiet", compiled._quiet)  # (a worker's setting, undone after the test)
    threads = torch.get_num_threads()
    index = [w.name for w in WORKLOADS].index("predictor, shortest path, tabletop")
    try:
        (at, first), (_, again) = _run(index), _run(index)
    finally:
        torch.set_num_threads(threads)
    assert at == index
    assert first.name == again.name == "predictor, shortest path, tabletop"
    assert first.seconds > 0 and first.compiled >= 0
    assert again.compiled == 0


def test_compile_refuses_a_count_of_processes_below_one(capsys) -> None:
    from legibml.cli import main
    from legibml.compilation import compile_all

    try:
        compile_all(processes=0)
    except ValueError as exc:
        assert "processes must be positive, got 0" in str(exc)
    else:
        raise AssertionError("compile_all(processes=0) ran")
    try:
        main(["compile", "--processes", "0"])
    except SystemExit as exc:
        assert exc.code == 2
    assert "--processes" in capsys.readouterr().err


def test_the_cache_folders_are_numbas_own_or_beside_the_sources(monkeypatch, tmp_path: Path) -> None:
    import numba

    from legibml.compilation import cache_folders

    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    assert cache_folders() == [tmp_path]
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    assert cache_folders() == sorted({(PACKAGE / name).parent / "__pycache__" for name in SOURCES})


def test_ctrl_c_ends_compile_at_once(tmp_path: Path) -> None:
    """SIGINT to the command's process group (what Ctrl-C sends) mid-compile: the workers ignore it, the parent
    ends them and exits 130 with one line, within seconds rather than after the compile."""
    import signal
    import time

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}  # empty: minutes of compiling ahead
    job = subprocess.Popen([sys.executable, "-m", "legibml", "compile", "--quiet"], env=env, start_new_session=True,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(6)
    os.killpg(job.pid, signal.SIGINT)
    started = time.perf_counter()
    _, err = job.communicate(timeout=120)
    assert job.returncode == 130 and time.perf_counter() - started < 15
    assert err.strip().splitlines()[-1] == "legibml: interrupted" and "Traceback" not in err



LOCK_PROBE = """
from legibml.compiled import njit


@njit()
def triple(x):
    return 3 * x
"""


def _waits_for_a_lock(pid: int, seconds: float = 60.0) -> bool:
    """Whether process ``pid`` comes to wait for a ``flock`` within ``seconds`` (Linux's ``/proc/locks`` lists a
    waiter as ``-> FLOCK ... PID``)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for line in Path("/proc/locks").read_text().splitlines():
            fields = line.split()
            if "->" in fields and fields[fields.index("->") + 1] == "FLOCK" and str(pid) in fields:
                return True
        time.sleep(0.05)
    return False


@pytest.mark.skipif(not Path("/proc/locks").is_file(), reason="needs Linux's /proc/locks to see a process wait")
def test_a_process_that_needs_a_loop_another_compiles_waits_and_loads_it(tmp_path: Path, monkeypatch) -> None:
    """This process holds the probe's compile lock, as a process compiling it would; a second process that calls
    it waits, then loads what this one compiled and cached instead of compiling it again."""
    (tmp_path / "lockprobe.py").write_text(LOCK_PROBE, encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    probe = importlib.import_module("lockprobe")
    lock = Path(probe.triple.stats.cache_path) / "lockprobe.triple.lock"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(PACKAGE.parent)])}
    code = ("import lockprobe; print('ready', flush=True); stats = lockprobe.triple.stats; "
            "print(lockprobe.triple(2), sum(stats.cache_misses.values()), sum(stats.cache_hits.values()))")
    with compile_lock(lock):
        other = subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        assert other.stdout.readline() == "ready\n"
        assert _waits_for_a_lock(other.pid)  # it calls the loop: it waits for the lock instead of compiling
        assert probe.triple(2) == 6  # compiled here, and cached, under the lock this process holds
    out, err = other.communicate(timeout=120)
    assert other.returncode == 0, err
    assert out.split() == ["6", "0", "1"]  # no cache miss there: loaded from the cache, nothing compiled
    assert lock.is_file()
