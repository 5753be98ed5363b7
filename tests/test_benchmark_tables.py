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


def test_a_changed_figure_in_prose_changes_with_its_json(tmp_path: Path, monkeypatch) -> None:
    """An inline figure (``<!-- fig: FILE KEY FORMAT -->``) is rendered from its JSON, reductions included,
    and a key the JSON lacks is an error, not a stale figure."""
    import json
    import shutil

    import pytest

    tables = _tables()
    results = tmp_path / "results"
    shutil.copytree(tables.RESULTS, results)
    monkeypatch.setattr(tables, "RESULTS", results)
    text = ("gets <!-- fig: search_algorithms_tabletop.json algorithms.cma-mega.qd_above_baseline_to_map_elites "
            ".2f -->0.00<!-- /fig -->×, at <!-- fig: search_algorithms_tabletop.json "
            "algorithms.map-elites.seeds.evaluations|max ,.0f -->0<!-- /fig --> layouts")
    data = json.loads((results / "search_algorithms_tabletop.json").read_text())
    data["algorithms"]["cma-mega"]["qd_above_baseline_to_map_elites"] = -1.234
    data["algorithms"]["map-elites"]["seeds"]["evaluations"] = [10.0, 12345.0, 11.0]
    (results / "search_algorithms_tabletop.json").write_text(json.dumps(data))
    rendered = tables.render(text, {})
    assert ".2f -->−1.23<!-- /fig -->×" in rendered and ",.0f -->12,345<!-- /fig --> layouts" in rendered
    with pytest.raises(KeyError):
        tables.render(text.replace("cma-mega", "cma-xx"), {})


def test_the_tabletop_jobs_comment_states_the_algorithm_comparison() -> None:
    """``search/tabletop.toml``'s comment on its algorithm gives the comparison's figures as its JSON has them."""
    import json

    data = json.loads((ROOT / "benchmarks" / "results" / "search_algorithms_tabletop.json").read_text())["algorithms"]
    evaluations = data["map-elites"]["seeds"]["evaluations"]
    comment = " ".join(line.lstrip("# ").strip() for line in (ROOT / "search" / "tabletop.toml").read_text().splitlines()
                       if line.startswith("#"))
    for figure in (f"gains {data['map-elites']['median']['qd_above_baseline']:,.0f}",
                   f"{min(evaluations):,.0f}-{max(evaluations):,.0f} layouts a minute",
                   f"CMA-ME is close ({data['cma-me']['qd_above_baseline_to_map_elites']:.2f}x",
                   f"CMA-MEGA {data['cma-mega']['qd_above_baseline_to_map_elites']:.2f}x",
                   f"CMA-MAEGA {data['cma-maega']['qd_above_baseline_to_map_elites']:.2f}x"):
        assert figure in comment, figure
