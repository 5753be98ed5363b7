"""Search job configs (TOML), validated with pydantic.

A search config names the scene, the human model, the layout variables
(movable items, up to K barriers), the measures and archive, the
algorithm, the budget, the random seed, the output folder and where batches are
evaluated (``[distributed]``: in the search's process, or on Dask);
``search/tabletop.toml`` and ``search/warehouse.toml`` are the shipped ones.
Relative paths are relative to the config file. Errors name the file, the
field and what was expected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from legibml.configfile import load_config
from legibml.errors import ConfigError
from legibml.validation import Finite, Fraction, Integer, Positive, Seed, Switch
from legibml.validation import Strict as _Strict

#: The algorithms a config may name.
ALGORITHMS = ("cma-mega", "cma-maega", "cma-me", "map-elites", "random", "tung2023")


class LayoutSpec(_Strict):
    """What search may change."""

    barriers: Annotated[Integer, Field(ge=0, le=16)] = Field(default=2, description="barrier slots K")
    barrier_size: tuple[Positive, Positive] = Field(default=(0.2, 0.02), description="[length, thickness], metres")
    move_items: Switch = Field(default=True, description="whether movable items move")
    barriers_per_state: Switch = Field(
        default=False, description="search one barrier set per task state (a schedule, legibml.search.state_search): "
        "first the items and one barrier set as without it, then each state's barriers with the items fixed")
    state_share: Annotated[Fraction, Field(lt=1)] = Field(
        default=0.5, description="with barriers_per_state: the share of the budget spent on the per-state searches")
    domain: Literal["inside", "warn", "ignore"] = Field(
        default="inside", description="a layout whose planned trajectories leave the human model's training "
        "domain (legibml.human.ModelDomain, with its margins) is infeasible ('inside'), kept with a warning in the "
        "report ('warn'), or kept silently ('ignore')")
    reach: Literal["inside", "warn", "ignore"] = Field(
        default="inside", description="a layout with a goal item the seated person's arm does not reach "
        "(legibml.human.ArmChain: its joint limits, the trunk still; models without an arm have none to check) is "
        "infeasible ('inside'), kept with a warning in the report ('warn'), or kept silently ('ignore')")


class ArchiveSpec(_Strict):
    """The measures and the grid archive over them."""

    measures: list[str] = Field(min_length=1, max_length=3, description="measure names (legibml.search.measures)")
    dims: list[Annotated[Integer, Field(ge=1, le=200)]] = Field(description="cells per measure")
    ranges: list[tuple[Finite, Finite]] | None = Field(default=None, description="[lo, hi] per measure")


class AlgorithmSpec(_Strict):
    """The QD algorithm and its settings."""

    name: Literal["cma-mega", "cma-maega", "cma-me", "map-elites", "random", "tung2023"] = Field(
        default="map-elites",
        description="the QD algorithm; map-elites by default, the best under the learned models in "
                    "benchmarks/RESULTS.md",
    )
    emitters: Annotated[Integer, Field(ge=1, le=64)] = 2
    batch_size: Annotated[Integer, Field(ge=1, le=4096)] = 16
    sigma0: Positive = Field(default=0.5, description="initial step size in the solution space")
    lr: Positive = Field(default=0.1, description="gradient step (cma-mega, cma-maega)")
    archive_learning_rate: Fraction = Field(default=0.02, description="cma-maega's alpha")
    temperature: Positive = Field(default=0.05, description="smooth EnvLegibility surrogate for gradients")
    constraint_weight: Positive = Field(default=100.0, description="weight of the constraint penalty in gradients")
    initial: Annotated[Integer, Field(ge=1, le=100000)] = Field(default=32, description="random initial layouts (tung2023, map-elites)")
    move_sigma: Positive = Field(default=0.07, description="tung2023's perturbation: item move std, metres")


class BudgetSpec(_Strict):
    """When to stop (the first limit reached)."""

    iterations: Annotated[Integer, Field(ge=1)] | None = 50
    evaluations: Annotated[Integer, Field(ge=1)] | None = None
    seconds: Positive | None = None


class DistributedSpec(_Strict):
    """Where and in what pieces each batch is evaluated: in the search's process (the default) or on Dask.

    Give ``chunk_size`` to make a Dask search equal a serial one bit for
    bit whatever the model (see :mod:`legibml.search.distributed`).
    """

    enabled: Switch = Field(default=False, description="evaluate batches on a Dask cluster")
    scheduler_address: Annotated[str, Field(min_length=1)] | None = Field(
        default=None, description="join this cluster's scheduler (e.g. 'tcp://10.0.0.5:8786'); implies enabled"
    )
    workers: Annotated[Integer, Field(ge=1, le=1024)] = Field(
        default=2, description="worker processes of the LocalCluster started without scheduler_address"
    )
    chunk_size: Annotated[Integer, Field(ge=1, le=4096)] | None = Field(
        default=None, description="layouts per evaluation call, in process and on the cluster alike (default: "
        "the whole batch in process, one even piece per worker thread on the cluster)"
    )
    connect_timeout: Positive = Field(default=10.0, description="seconds to wait for scheduler_address")

    @property
    def active(self) -> bool:
        """Whether batches go to Dask: ``enabled``, or a ``scheduler_address`` given."""
        return self.enabled or self.scheduler_address is not None


class SearchConfig(_Strict):
    """A whole search config file."""

    scene: str = Field(description="scene file, relative to this config")
    model: str = Field(default="shortest-path", description="'shortest-path' or a trained model's .pt path")
    model_iterations: Annotated[Integer, Field(ge=1, le=5000)] | None = Field(
        default=None, description="a learned model's L-BFGS iterations for the values the archive stores "
        "(default: the model's own; the shortest-path model has none)")
    seed: Seed = 0
    output: str = Field(default="../out/search", description="output folder, relative to this config")
    checkpoint_every: Annotated[Integer, Field(ge=1)] = Field(
        default=10, description="iterations between checkpoints (also written on SIGINT / SIGTERM)"
    )
    layout: LayoutSpec = Field(default_factory=LayoutSpec)
    archive: ArchiveSpec
    algorithm: AlgorithmSpec = Field(default_factory=AlgorithmSpec)
    budget: BudgetSpec = Field(default_factory=BudgetSpec)
    distributed: DistributedSpec = Field(default_factory=DistributedSpec)


def load_search_config(path: str | Path) -> SearchConfig:
    """Read and validate a search config.

    Raises:
        ConfigError: Unreadable file, bad TOML, a wrong or missing field, an
            unknown measure, or dims/ranges that do not match the measures.
    """
    from legibml.search.measures import MEASURES

    path = Path(path)
    config = load_config(SearchConfig, path)
    archive = config.archive
    for i, name in enumerate(archive.measures):
        if name not in MEASURES:
            raise ConfigError(path, f"archive.measures[{i}]", f"unknown measure {name!r} "
                              f"(expected one of: {', '.join(sorted(MEASURES))})")
    if len(archive.dims) != len(archive.measures):
        raise ConfigError(path, "archive.dims", f"expected {len(archive.measures)} entries, one per measure")
    if archive.ranges is not None:
        if len(archive.ranges) != len(archive.measures):
            raise ConfigError(path, "archive.ranges", f"expected {len(archive.measures)} [lo, hi] pairs")
        for i, (lo, hi) in enumerate(archive.ranges):
            if not lo < hi:
                raise ConfigError(path, f"archive.ranges[{i}]", f"expected lo < hi, got [{lo}, {hi}]")
    if config.layout.barriers_per_state and config.layout.barriers == 0:
        raise ConfigError(path, "layout.barriers_per_state", "needs barrier slots to search per state (expected "
                          "layout.barriers >= 1)")
    budget = config.budget
    if budget.iterations is None and budget.evaluations is None and budget.seconds is None:
        raise ConfigError(path, "budget", "expected at least one of iterations, evaluations, seconds")
    return config
