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
    ("tabletop.toml", None, -77.92513492916743),  # the expected objective: 32 quasi-random draws, spread 0.1445
    ("tabletop-barriers.toml", None, -19.72438535033409),
    ("warehouse.toml", None, 189.61611389681153),
    ("tabletop.toml", "models/reaching.pt", 295.7734010305553),  # expected: the exact objective gives 589.86
    ("warehouse.toml", "models/walking.pt", 426.6152642427692),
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
