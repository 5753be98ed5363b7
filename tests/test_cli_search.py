"""``legibml search`` end to end through ``main()``: SIGINT, ``--resume``, checkpoints and budgets."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

from legibml.cli import main
from tests.test_search_job import tiny_config

ROOT = Path(__file__).resolve().parents[1]


def _config(tmp_path: Path, algorithm: str = "map-elites", budget: str = "iterations = 40",
            checkpoint_every: int = 1) -> Path:
    path = tiny_config(tmp_path, algorithm)
    text = path.read_text().replace("iterations = 2", budget)
    path.write_text(f"checkpoint_every = {checkpoint_every}\n" + text)
    return path


def _interrupt_when(path: Path, timeout: float = 60.0) -> threading.Thread:
    """Send this process SIGINT as soon as ``path`` exists (a search's first checkpoint)."""
    def watch() -> None:
        end = time.monotonic() + timeout
        while not path.exists() and time.monotonic() < end:
            time.sleep(0.002)
        os.kill(os.getpid(), signal.SIGINT)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def _archive(out: Path) -> pd.DataFrame:
    return pd.read_csv(out / "archive.csv").sort_values("index").reset_index(drop=True)


@pytest.mark.parametrize(("algorithm", "iterations"), [("map-elites", 20), ("random", 20), ("cma-me", 5),
                                                      ("cma-maega", 6)])
def test_sigint_then_resume_equals_an_uninterrupted_search(tmp_path: Path, algorithm: str, iterations: int,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    config = _config(tmp_path, algorithm, budget=f"iterations = {iterations}")
    assert main(["search", str(config), "--out", str(tmp_path / "full"), "--quiet"]) == 0
    full = json.loads((tmp_path / "full" / "report.json").read_text())
    cut = tmp_path / "cut"
    watcher = _interrupt_when(cut / "checkpoint.pt")
    assert main(["search", str(config), "--out", str(cut), "--quiet"]) == 130
    watcher.join()
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("legibml: search stopped after ") and "resume with --resume" in err[-1]
    stopped = int(err[-1].split("after ")[1].split()[0])
    assert 1 <= stopped < iterations and (cut / "checkpoint.pt").exists() and not (cut / "report.json").exists()
    assert main(["search", str(config), "--out", str(cut), "--quiet"]) == 2  # no silent restart over it
    assert "--overwrite" in capsys.readouterr().err
    assert main(["search", str(config), "--out", str(cut), "--quiet", "--resume"]) == 0
    assert f"after {stopped} iterations" in capsys.readouterr().out
    resumed = json.loads((cut / "report.json").read_text())
    assert resumed["evaluations"] == full["evaluations"]
    assert resumed["best_objective"] == full["best_objective"]
    pd.testing.assert_frame_equal(_archive(cut), _archive(tmp_path / "full"))
    assert not (cut / "checkpoint.pt").exists()


def test_checkpoint_every_sets_how_often_a_checkpoint_is_written(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    config = _config(tmp_path, budget="iterations = 200", checkpoint_every=7)
    cut = tmp_path / "cut"
    watcher = _interrupt_when(cut / "checkpoint.pt")
    assert main(["search", str(config), "--out", str(cut), "--quiet"]) == 130
    watcher.join()
    stopped = int(capsys.readouterr().err.strip().splitlines()[-1].split("after ")[1].split()[0])
    # The first checkpoint is the 7th iteration's; SIGINT then stops after the iteration under way.
    assert stopped in (7, 8)


def test_the_evaluations_budget(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = _config(tmp_path, budget="iterations = 1000\nevaluations = 30")
    assert main(["search", str(config), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    # 12 initial layouts, then 4 per iteration: the first count at or past 30.
    assert report["evaluations"] == 32 and report["iterations"] == 6


def test_the_seconds_budget(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = _config(tmp_path, budget="iterations = 100000\nseconds = 1.5")
    assert main(["search", str(config), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert 1.5 <= report["search_seconds"] < 10.0
    assert 0 < report["iterations"] < 100000


def test_a_second_sigint_stops_at_once_and_the_resume_still_equals_an_uninterrupted_search(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # tung2023's hill climbing makes long iterations: the second signal lands inside one.
    config = _config(tmp_path, "tung2023", budget="iterations = 3")
    assert main(["search", str(config), "--out", str(tmp_path / "full"), "--quiet"]) == 0
    cut = tmp_path / "cut"

    def twice() -> None:  # two signals back to back, as a user pressing Ctrl-C twice
        end = time.monotonic() + 60
        while not (cut / "checkpoint.pt").exists() and time.monotonic() < end:
            time.sleep(0.002)
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)

    watcher = threading.Thread(target=twice, daemon=True)
    watcher.start()
    assert main(["search", str(config), "--out", str(cut), "--quiet"]) == 130
    watcher.join()
    assert "legibml: " in capsys.readouterr().err
    assert (cut / "checkpoint.pt").exists()
    assert main(["search", str(config), "--out", str(cut), "--quiet", "--resume"]) == 0
    pd.testing.assert_frame_equal(_archive(cut), _archive(tmp_path / "full"))
    full = json.loads((tmp_path / "full" / "report.json").read_text())
    assert json.loads((cut / "report.json").read_text())["evaluations"] == full["evaluations"]


def test_a_second_signal_raises_at_once() -> None:
    from legibml.search.job import _Abort, _Stop

    stop = _Stop()
    stop._handle(signal.SIGINT, None)  # the first asks for a stop after the iteration
    assert stop.requested
    with pytest.raises(_Abort):
        stop._handle(signal.SIGINT, None)  # the second stops at once


def test_a_second_search_into_a_busy_folder_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from legibml.lock import FolderLock

    config = _config(tmp_path, budget="iterations = 2")
    with FolderLock(tmp_path / "busy"):  # as a running search holds it
        assert main(["search", str(config), "--out", str(tmp_path / "busy"), "--quiet"]) == 2
    assert "another legibml job is writing into this folder" in capsys.readouterr().err
    assert not (tmp_path / "busy" / "report.json").exists()


def test_the_command_line_overrides_the_configs_budget_algorithm_model_and_seed(tmp_path: Path,
                                                                              capsys: pytest.CaptureFixture[str]
                                                                              ) -> None:
    out = tmp_path / "out"
    argv = ["search", str(ROOT / "search" / "tabletop.toml"), "--out", str(out), "--quiet", "--iterations", "2",
            "--algorithm", "random", "--model", "shortest-path", "--seed", "3"]
    assert main(argv) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["algorithm"] == "random" and report["iterations"] == 2
    assert report["model"].startswith("ShortestPathModel")
    assert "random with ShortestPathModel" in capsys.readouterr().out
    with pytest.raises(SystemExit) as refused:
        main(["search", str(ROOT / "search" / "tabletop.toml"), "--seconds", "-1"])
    assert refused.value.code == 2
    assert main(["search", str(ROOT / "search" / "tabletop.toml"), "--model", "no/such.pt", "--out",
                 str(tmp_path / "other")]) == 2
    assert "no/such.pt" in capsys.readouterr().err
