"""Workspace search: layouts and AR barriers optimised for legibility with pyribs (MAP-Elites family)."""

from legibml.search.config import ALGORITHMS, SearchConfig, load_search_config
from legibml.search.encoding import LayoutEncoding
from legibml.search.job import SearchResult, run_search
from legibml.search.measures import MEASURES, measure_values
from legibml.search.problem import LayoutProblem, ReplayMismatch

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
