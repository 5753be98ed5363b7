"""The shipped scenes' objectives, as ``legibml score --json`` prints them: regression values.

Each value was printed by the command on the shipped files; a change to the
objective, a human model, a scene or a default moves one of them. Update a
value only with the change that explains it.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from legibml.cli import main

ROOT = Path(__file__).resolve().parents[1]

SHIPPED = [
    ("tabletop.toml", None, -72.54612074761906),  # the expected objective: 128 quasi-random draws, spread 0.1445
    ("tabletop-barriers.toml", None, -13.16189319743448),
    ("warehouse.toml", None, 189.81788375360844),
    ("tabletop.toml", "models/reaching.pt", 292.64722466345995),  # expected: the exact objective gives 589.86
    ("warehouse.toml", "models/walking.pt", 421.75980115087725),
]


@pytest.mark.parametrize(("scene", "model", "objective"), SHIPPED)
def test_shipped_scene_objective(scene: str, model: str | None, objective: float,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    args = ["score", str(ROOT / "search" / "scenes" / scene), "--json"]
    if model is not None:
        args += ["--model", str(ROOT / model)]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["reachable"] and report["out_of_domain"] == 0.0
    # The shortest path's objective is reproducible to rounding; a learned model's optimiser may round
    # differently on another machine.
    assert report["objective"] == pytest.approx(objective, rel=1e-9 if model is None else 1e-6)
