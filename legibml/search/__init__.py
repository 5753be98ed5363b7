"""Workspace search: layouts and AR barriers optimised for legibility with pyribs (MAP-Elites family).

Each name is imported from its module on first use (PEP 562), so that
:mod:`legibml.search.config` (the command line's ``--algorithm`` choices)
loads without torch or pyribs.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from legibml.search.config import ALGORITHMS, SearchConfig, load_search_config
    from legibml.search.encoding import LayoutEncoding
    from legibml.search.job import SearchResult, run_search
    from legibml.search.measures import MEASURES, measure_values
    from legibml.search.problem import LayoutProblem, ReplayMismatch

#: Each public name's module.
_MODULES = {"ALGORITHMS": "config", "SearchConfig": "config", "load_search_config": "config",
            "LayoutEncoding": "encoding", "SearchResult": "job", "run_search": "job", "MEASURES": "measures",
            "measure_values": "measures", "LayoutProblem": "problem", "ReplayMismatch": "problem"}


def __getattr__(name: str) -> object:
    """A public name, imported from its module on first use (and kept here for the next)."""
    if name not in _MODULES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = globals()[name] = getattr(importlib.import_module(f"{__name__}.{_MODULES[name]}"), name)
    return value


__all__ = [
    "ALGORITHMS",
    "MEASURES",
    "LayoutEncoding",
    "LayoutProblem",
    "ReplayMismatch",
    "SearchConfig",
    "SearchResult",
    "load_search_config",
    "measure_values",
    "run_search",
]
