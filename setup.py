"""Build hook: a wheel carries the shipped folders as package data (``legibml.resources``).

Everything else about the package is in ``pyproject.toml``.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
SHIPPED_FOLDERS = ("search", "models", "training", "datasets")  # as legibml.resources.SHIPPED_FOLDERS


class BuildWithShippedFiles(build_py):
    """``build_py`` that also copies the shipped folders into ``legibml/shipped/``."""

    def run(self) -> None:
        super().run()
        if self.editable_mode:  # an editable install reads them from the source tree
            return
        target = Path(self.build_lib) / "legibml" / "shipped"
        for name in SHIPPED_FOLDERS:
            shutil.rmtree(target / name, ignore_errors=True)
            shutil.copytree(ROOT / name, target / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".*.lock"))


setup(cmdclass={"build_py": BuildWithShippedFiles})
