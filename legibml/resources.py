"""Where the files legibml ships live: in a source checkout, or inside an installed package.

legibml ships its search jobs and scenes (``search/``), trained models
(``models/``), training configs (``training/``) and the datasets its licences
let it ship (``datasets/``). In a source checkout (or an editable install)
they are the repository's top-level folders; a built wheel copies them,
keeping their layout, into ``legibml/shipped/`` (see ``setup.py``), so the
paths inside them (a scene's model, relative to the scene file) resolve the
same way in both.
"""

from __future__ import annotations

from pathlib import Path

SHIPPED_FOLDERS = ("search", "models", "training", "datasets")
"""The top-level folders a wheel carries as package data."""

SOURCE_ROOT = Path(__file__).resolve().parents[1]
"""The folder holding the ``legibml`` package: the repository in a source checkout."""

INSTALLED_ROOT = Path(__file__).resolve().parent / "shipped"
"""Where a wheel puts the shipped folders."""


def in_source_tree() -> bool:
    """Whether legibml runs from a source checkout (its ``pyproject.toml`` beside the package)."""
    return (SOURCE_ROOT / "pyproject.toml").is_file()


def shipped_root() -> Path:
    """The folder holding ``search/``, ``models/``, ``training/`` and ``datasets/``."""
    return SOURCE_ROOT if in_source_tree() else INSTALLED_ROOT


def shipped(*parts: str) -> Path:
    """A shipped file or folder, e.g. ``shipped("search", "tabletop.toml")``.

    Raises:
        FileNotFoundError: It is not there (an installation without its package data).
    """
    path = shipped_root().joinpath(*parts)
    if not path.exists():
        raise FileNotFoundError(f"{path}: shipped file missing; reinstall legibml (the wheel carries "
                                f"{', '.join(f + '/' for f in SHIPPED_FOLDERS)})")
    return path
