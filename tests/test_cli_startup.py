"""The commands that need no model start without torch, numba, pandas or the search stack."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from legibml.cli import build_parser
from legibml.bootstrap import BOOTSTRAP_RESAMPLES
from legibml.observation import DEFAULT_FRACTIONS

#: Top-level modules that take seconds to import, none of which a help or ``schema`` needs.
HEAVY = ("torch", "numba", "pandas", "ribs", "shapely", "legibml.search.job", "legibml.human")


def _imported(*args: str) -> set[str]:
    """The modules ``python -X importtime -m legibml ARGS`` imports (its status must be 0)."""
    job = subprocess.run([sys.executable, "-X", "importtime", "-m", "legibml", *args], capture_output=True, text=True,
                         timeout=120)
    assert job.returncode == 0, job.stderr[-2000:]
    return {line.rsplit("|", 1)[1].strip() for line in job.stderr.splitlines() if line.startswith("import time:")}


@pytest.mark.parametrize("args", [["--help"], ["predict", "--help"], ["search", "--help"], ["schema"]])
def test_help_and_schema_import_nothing_heavy(args: list[str]) -> None:
    imported = _imported(*args)
    assert "legibml.cli" in imported  # the measurement sees the package's own imports
    assert not {name for name in imported if name.split(".")[0] in HEAVY or name in HEAVY}, args


def test_the_parsers_defaults_are_the_evaluations() -> None:
    """``--fractions`` and ``--resamples`` are resolved by the commands; their help states the same values."""
    parser = build_parser()
    actions = {a.dest: a for sub in parser._subparsers._group_actions for p in sub.choices.values()  # type: ignore[union-attr]
               for a in p._actions}
    assert f"(default {','.join(f'{f:g}' for f in DEFAULT_FRACTIONS)})" in actions["fractions"].help
    assert f"(default {BOOTSTRAP_RESAMPLES};" in actions["resamples"].help


@pytest.mark.parametrize("package", ["legibml.scene", "legibml.search"])
def test_lazy_packages_give_every_public_name(package: str) -> None:
    module = importlib.import_module(package)
    for name in module.__all__:
        value = getattr(module, name)
        assert getattr(importlib.import_module(f"{package}.{module._MODULES[name]}"), name) is value
    with pytest.raises(AttributeError, match="no attribute 'nonesuch'"):
        module.nonesuch  # noqa: B018
