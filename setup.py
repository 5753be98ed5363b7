"""Build hook: a wheel carries the shipped folders as package data (``legibml.resources``).

Everything else about the package is in ``pyproject.toml``.
"""

import ast
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent


def _shipped_folders() -> tuple[str, ...]:
    """``legibml.resources.SHIPPED_FOLDERS``, read from its source (the build cannot import torch)."""
    tree = ast.parse((ROOT / "legibml" / "resources.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "SHIPPED_FOLDERS" for t in node.targets):
            return tuple(ast.literal_eval(node.value))
    raise RuntimeError("legibml/resources.py defines no SHIPPED_FOLDERS")


class BuildWithShippedFiles(build_py):
    """``build_py`` that also copies the shipped folders into ``legibml/shipped/``."""

    def run(self) -> None:
        super().run()
        if self.editable_mode:  # an editable install reads them from the source tree
            return
        target = Path(self.build_lib) / "legibml" / "shipped"
        for name in _shipped_folders():
            shutil.rmtree(target / name, ignore_errors=True)
            shutil.copytree(ROOT / name, target / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".*.lock"))


setup(cmdclass={"build_py": BuildWithShippedFiles})
