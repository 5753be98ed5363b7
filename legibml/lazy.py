"""Names of a package imported from their modules on first use (PEP 562), so a light submodule loads alone."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping


def lazy_names(package: str, modules: Mapping[str, str]) -> Callable[[str], object]:
    """A package's module ``__getattr__`` that imports each public name from its submodule on first use.

    Args:
        package: The package's dotted name (its ``__name__``).
        modules: Each public name's submodule, relative to the package.

    Returns:
        The function to bind as the package's ``__getattr__``; it keeps each name it imports on the
        package for the next use, and raises :class:`AttributeError` for any other name.
    """
    def __getattr__(name: str) -> object:
        if name not in modules:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{modules[name]}"), name)
        setattr(sys.modules[package], name, value)
        return value

    return __getattr__
