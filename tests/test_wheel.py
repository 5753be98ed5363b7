"""A built wheel, installed away from the source tree, carries what it ships and runs the demo."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from legibml.compiled import STAMP

REPO = Path(__file__).resolve().parents[1]


def _copy_compiled_code(site: Path) -> None:
    """Put this checkout's numba caches and their stamps beside the installed modules, so the installed demo need
    not recompile.

    The caches are keyed on the compiled modules' sources (:mod:`legibml.compiled`), so an installed
    package whose sources differ from the checkout's ignores the copy and compiles. The rest of the suite
    compiles the same code in the checkout.
    """
    for cache in [*(REPO / "legibml").rglob("__pycache__/*.nb[ci]"), *(REPO / "legibml").rglob(f"__pycache__/{STAMP}")]:
        target = site / cache.relative_to(REPO)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(cache, target)


def test_an_installed_wheel_runs_the_demo_and_loads_its_data(tmp_path: Path) -> None:
    wheels, site, work = tmp_path / "wheels", tmp_path / "site", tmp_path / "work"
    work.mkdir()
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(REPO)],
                   check=True, timeout=300, cwd=tmp_path)
    (wheel,) = wheels.glob("legibml-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], check=True, timeout=300)
    _copy_compiled_code(site)
    env = {**os.environ, "PYTHONPATH": str(site)}
    env.pop("LEGIBML_SHARED_DATASETS", None)
    probe = ("import json, legibml, legibml.resources as r; from legibml.datasets import load_dataset; "
             "print(json.dumps([legibml.__file__, str(r.shipped_root()), len(load_dataset('thor-magni'))]))")
    found = subprocess.run([sys.executable, "-c", probe], cwd=work, env=env, capture_output=True, text=True,
                           timeout=120)
    assert found.returncode == 0, found.stderr
    package, root, walks = json.loads(found.stdout)
    assert Path(package).is_relative_to(site) and Path(root) == site / "legibml" / "shipped"
    assert walks == 140
    demo = subprocess.run([sys.executable, "-m", "legibml", "demo", "--iterations", "1", "--quiet", "--out", "demo"],
                          cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert demo.returncode == 0, demo.stderr
    assert "baseline 292.647" in demo.stdout
    report = json.loads((work / "demo" / "report.json").read_text())
    assert report["evaluations"] >= 64 and (work / "demo" / "best.toml").is_file()
    # The best layout, scored with the demo's model at the job's iterations, is the best the search reported: the
    # saved scene leaves β to the model, as the shipped scene does.
    model = site / "legibml" / "shipped" / "models" / "reaching.pt"
    score = subprocess.run([sys.executable, "-m", "legibml", "score", "demo/best.toml", "--model", str(model),
                            "--model-iterations", str(report["model_iterations"]), "--json"],
                           cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert score.returncode == 0, score.stderr
    scored = json.loads(score.stdout)
    assert scored["settings"]["beta_from"] == "model"
    assert scored["objective"] == pytest.approx(report["best_objective"], rel=1e-6)
