"""``benchmarks/RESULTS.md``'s generated tables equal what ``benchmarks/tables.py`` renders from the JSON."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def benchmark(name: str):
    """The module ``benchmarks/<name>.py`` (the scripts are not a package)."""
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", ROOT / "benchmarks" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _tables():
    return benchmark("tables")


def test_results_tables_are_generated_from_the_json() -> None:
    tables = _tables()
    text = tables.DOCUMENT.read_text()
    assert {m.group("name") for m in tables.MARKER.finditer(text)} == set(tables.TABLES)
    assert tables.render(text) == text, "run python benchmarks/tables.py after a benchmark"


def test_a_changed_figure_changes_its_table(tmp_path: Path, monkeypatch) -> None:
    import json
    import shutil

    tables = _tables()
    results = tmp_path / "results"
    shutil.copytree(tables.RESULTS, results)
    data = json.loads((results / "threads.json").read_text())
    data[0]["seconds"] = 123.456
    (results / "threads.json").write_text(json.dumps(data))
    monkeypatch.setattr(tables, "RESULTS", results)
    assert "| 1 | 123.46 |" in tables.render(tables.DOCUMENT.read_text())


def test_the_readme_figures_are_generated_from_the_json() -> None:
    tables = _tables()
    text = tables.README.read_text()
    assert {m.group("name") for m in tables.MARKER.finditer(text)} == set(tables.README_TABLES)
    assert tables.render(text, tables.README_TABLES) == text, "run python benchmarks/tables.py after a benchmark"
