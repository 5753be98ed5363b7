"""Package names imported on first use (legibml.lazy)."""

from __future__ import annotations

import subprocess
import sys

import pytest

import legibml
import legibml.scene
import legibml.search


@pytest.mark.parametrize("package", [legibml, legibml.scene, legibml.search])
def test_every_public_name_resolves_and_stays(package) -> None:
    for name in package.__all__:
        value = getattr(package, name)
        assert package.__dict__[name] is value  # kept on the package for the next use


@pytest.mark.parametrize("package", [legibml, legibml.scene, legibml.search])
def test_an_unknown_name_is_an_attribute_error(package) -> None:
    with pytest.raises(AttributeError, match=f"module '{package.__name__}' has no attribute 'no_such_name'"):
        package.no_such_name  # noqa: B018


def test_a_light_submodule_loads_without_its_siblings() -> None:
    code = "import sys, legibml.scene.schema; print('legibml.scene.batch' in sys.modules, 'torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["False", "False"]
