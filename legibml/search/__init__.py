"""Workspace search: layouts and AR barriers optimised for legibility with pyribs (MAP-Elites family).

Each name is imported from its module on first use (PEP 562), so that
:mod:`legibml.search.config` (the command line's ``--algorithm`` choices)
loads without torch or pyribs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from legibml.lazy import lazy_names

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


__getattr__ = lazy_names(__name__, _MODULES)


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
