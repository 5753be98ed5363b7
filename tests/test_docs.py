"""The README and ``docs/``: short, their links resolve, and what they state about commands and figures holds."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = sorted((ROOT / "docs").rglob("*.md"))

FENCE = re.compile(r"^```.*?^```", re.S | re.M)
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", text, re.S | re.M)


def _hooks():
    spec = importlib.util.spec_from_file_location("mkdocs_hooks", ROOT / "scripts" / "mkdocs_hooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_readme_reads_in_ten_minutes() -> None:
    lines = README.read_text().count("\n")
    assert lines <= 300, f"README.md has {lines} lines: move the detail into docs/"


@pytest.mark.parametrize("page", [README, *PAGES], ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_points_at_a_file(page: Path) -> None:
    text = FENCE.sub("", page.read_text())
    broken = []
    for target in LINK.findall(text):
        if "://" in target or target.startswith(("mailto:", "#")):
            continue
        path = target.split("#", 1)[0]
        if not (page.parent / path).exists():
            broken.append(target)
    assert not broken, f"{page.relative_to(ROOT)} links to missing files: {broken}"


def test_the_readme_test_command_is_what_ci_runs() -> None:
    (command,) = [b for b in _blocks(README.read_text(), "bash") if "pytest" in b]
    steps, depth, start = [], 0, 0
    command = command.strip()
    for i, char in enumerate(command):  # split at the top level's &&, not inside the chromium clause's parentheses
        depth += {"(": 1, ")": -1}.get(char, 0)
        if depth == 0 and command.startswith(" && ", i):
            steps.append(command[start:i])
            start = i + 4
    steps.append(command[start:])
    assert steps[0].startswith("(command -v chromium"), "the README's test command installs chromium first"
    ci = [line.strip().replace(" --quiet", "") for line in (ROOT / ".ci" / "run").read_text().splitlines()
          if line.strip().startswith(("python3 -m venv", ".venv/bin/"))]
    # A step with a fallback (`a || b`) is parenthesised in the README's chain, a line of its own in .ci/run.
    assert [s[1:-1] if s.startswith("(") and s.endswith(")") else s for s in steps[1:]] == ci


def test_the_readme_main_command_compiles_then_runs_the_demo() -> None:
    main = "python3 -m venv .venv && .venv/bin/pip install torch==2.13.0 && .venv/bin/pip install -e . && " \
           ".venv/bin/legibml compile && .venv/bin/legibml demo"
    assert main in _blocks(README.read_text(), "bash")[0]


def test_the_readme_lists_every_command() -> None:
    from legibml.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    listed = re.findall(r"^\| `legibml (\w+)", README.read_text(), re.M)
    assert listed == list(sub.choices), "the README's table of commands, in the order of legibml --help"


def test_the_demo_transcript_states_the_benchmarked_figures() -> None:
    (transcript,) = [b for b in _blocks(README.read_text(), "console") if b.startswith("$ legibml demo")]
    ranking = json.loads((ROOT / "benchmarks" / "results" / "search_ranking.json").read_text())
    card = json.loads((ROOT / "models" / "reaching.json").read_text())
    scene = (ROOT / "search" / "scenes" / "tabletop.toml").read_text()
    clearance = float(re.search(r"^clearance = ([0-9.]+)", scene, re.M).group(1))  # type: ignore[union-attr]
    assert f"beta {card['beta']:g} (model), clearance {clearance:g} m (scene)" in transcript
    objective = ranking["objective"]
    assert (f"baseline {ranking['baseline']:.3f}, ceiling {ranking['ceiling']:g} (expected over "
            f"{objective['draws']} draws, seed {objective['draw_seed']})") in transcript


def test_every_page_is_in_the_site() -> None:
    config = (ROOT / "mkdocs.yml").read_text()
    nav = set(re.findall(r"^\s+- (?:[^:\n]+: )?(\S+\.md)$", config, re.M))
    pages = {str(p.relative_to(ROOT / "docs")) for p in PAGES}
    assert pages | set(_hooks().PAGES) == nav


def test_the_site_links_pages_that_live_outside_docs() -> None:
    link = _hooks().site_link
    assert link("docs/search.md", "index.md") == "search.md"
    assert link("docs/demo-best.png", "index.md") == "demo-best.png"
    assert link("benchmarks/RESULTS.md", "index.md") == "results.md"
    assert link("../benchmarks/RESULTS.md", "search.md") == "results.md"
    assert link("../README.md", "search.md") == "index.md"
    assert link("../search.md", "api/search.md") == "../search.md"
    assert link("datasets/README.md", "index.md") is None
    assert link("https://example.org/a.md", "index.md") is None
