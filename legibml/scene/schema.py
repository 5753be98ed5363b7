"""The scene-and-task file format (TOML or JSON), validated with pydantic.

A scene file describes one workspace: its bounds and the human's start, the
items (goals), static obstacles, virtual (AR) obstacles, the task over the
items and the legibility settings, and optionally a schedule of virtual
obstacles by task state (``[[schedule]]``, :mod:`legibml.scene.schedule`). ``legibml schema`` (or
:func:`json_schema`) writes the JSON Schema published as
``legibml/schemas/scene.schema.json``. Units: metres and degrees.
"""

from __future__ import annotations

import json
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from legibml.task import StartMode
from legibml.validation import Finite, Fraction, Integer, NonNegative, Positive, Seed, Switch
from legibml.validation import Strict as _Strict

#: Corners of obstacles and barriers (4 each) a scene may have in all. The shortest-path model's
#: visibility graph grows with their square: one layout with 256 corners scores in about 8 s on one core,
#: 512 in about 27 s.
MAX_OBSTACLE_VERTICES = 256

#: Metres a coordinate may lie from the origin at most: beyond, a float's resolution passes a micrometre and
#: products of coordinates (areas, cross products) near overflow.
MAX_COORDINATE = 1e6

#: Metres the workspace may span on either axis at most (paths, distances and the grids of cost-to-go
#: tables are sized for a room or a hall, not a country).
MAX_SPAN = 1000.0

#: Metres an item's or a barrier's side must measure at least (smaller ones have no area to plan around).
MIN_SIZE = 1e-6

#: Fractions of the way a scene may score at most: each is a point on every path, and the objective's
#: time and memory grow with them (100,000 took more than 120 s and 1.3 GB to load and score).
MAX_FRACTIONS = 64

Coordinate = Annotated[float, Field(strict=True, ge=-MAX_COORDINATE, le=MAX_COORDINATE, allow_inf_nan=False)]
Length = Annotated[float, Field(strict=True, ge=MIN_SIZE, le=MAX_SPAN, allow_inf_nan=False)]
Point = tuple[Coordinate, Coordinate]
Size = tuple[Length, Length]


class WorkspaceSpec(_Strict):
    """The workspace rectangle and the human's start."""

    bounds: tuple[Point, Point] = Field(
        description=f"[[xmin, ymin], [xmax, ymax]] in metres, at most {MAX_SPAN:g} m a side; paths stay inside it"
    )
    start: Point = Field(description="the human's start (hand rest, repository), metres")
    name: str | None = Field(default=None, description="a name for plots and reports")

    @field_validator("bounds")
    @classmethod
    def _ordered(cls, v: tuple[Point, Point]) -> tuple[Point, Point]:
        (x0, y0), (x1, y1) = v
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"expected xmin < xmax and ymin < ymax, got {[list(v[0]), list(v[1])]}")
        if max(x1 - x0, y1 - y0) > MAX_SPAN:
            raise ValueError(f"the workspace spans {x1 - x0:g} m by {y1 - y0:g} m (at most {MAX_SPAN:g} m a side)")
        return v


class ItemSpec(_Strict):
    """An item: a goal the human reaches for or walks to."""

    id: str = Field(min_length=1, description="unique id, used by the task")
    position: Point = Field(description="centre, metres; the goal point of paths")
    size: Size = Field(description="[width, height] in metres (a circle's diameter is width)")
    movable: Switch = Field(default=True, description="whether search may move it")
    label: str | None = Field(default=None, description="text for plots")
    color: str | None = Field(default=None, description="matplotlib colour for plots")
    shape: Literal["square", "rectangle", "circle"] = Field(default="square", description="footprint shape")
    angle: Finite = Field(default=0.0, description="rotation about the centre, degrees")

    @field_validator("color")
    @classmethod
    def _known_colour(cls, color: str | None) -> str | None:
        """A colour matplotlib knows (checked on reading, not first when plotting)."""
        from matplotlib.colors import is_color_like  # matplotlib loads only for scenes that name colours

        if color is not None and not is_color_like(color):
            raise ValueError(f"unknown colour {color!r} (expected a matplotlib colour, e.g. 'tab:red' or '#d62728')")
        return color


class ObstacleSpec(_Strict):
    """A static obstacle: a simple polygon the human's path avoids."""

    polygon: list[Point] = Field(min_length=3, description="vertices in metres, either orientation; repeated "
                                 "and collinear vertices are dropped")
    label: str | None = Field(default=None, description="text for plots")

    @field_validator("polygon")
    @classmethod
    def _normalised(cls, polygon: list[tuple[float, float]]) -> list[tuple[float, float]]:
        """Drop repeated vertices and vertices on a straight line through their neighbours.

        They change nothing in the shape but would add zero-length or
        collinear edges, which bevel the inflated corners and change
        shortest paths.
        """
        return normalise_polygon(polygon)


def normalise_polygon(polygon: list[tuple[float, float]], tolerance: float = 1e-12) -> list[tuple[float, float]]:
    """The polygon without repeated vertices (closing one included) and without collinear ones.

    Args:
        polygon: Vertices, metres.
        tolerance: Twice the triangle area (m²) below which three
            consecutive vertices count as collinear, relative to the squared extent.

    Raises:
        ValueError: Fewer than 3 vertices remain.
    """
    points = [(float(x), float(y)) for x, y in polygon]
    changed = True
    while changed and len(points) >= 3:
        changed = False
        n = len(points)
        for i in range(n):
            a, b, c = points[i - 1], points[i], points[(i + 1) % n]
            extent = max(abs(a[0] - c[0]), abs(a[1] - c[1]), 1e-300)
            # The cross product of b - a and c - a over extent², from the vectors over extent (no overflow).
            cross = ((b[0] - a[0]) / extent) * ((c[1] - a[1]) / extent) - \
                ((b[1] - a[1]) / extent) * ((c[0] - a[0]) / extent)
            if b == a or abs(cross) <= tolerance:
                del points[i]
                changed = True
                break
    if len(points) < 3:
        raise ValueError("a polygon needs at least 3 distinct, non-collinear vertices")
    return points


class BarrierSpec(_Strict):
    """A fixed-size AR barrier: a rotated rectangle the human's path avoids."""

    center: Point = Field(description="centre, metres")
    size: Size = Field(description="[length, thickness] in metres")
    angle: Finite = Field(default=0.0, description="rotation about the centre, degrees")


class ScheduleEntrySpec(_Strict):
    """The barriers shown in one task state: once exactly the subtasks ``done`` are completed."""

    done: list[str] = Field(description="the completed subtasks (item ids of task.subtasks), in any order; "
                            "[] is the start of the task")
    barriers: list[BarrierSpec] = Field(
        default_factory=list, description="the barriers shown in this state, instead of the top-level "
        "barriers")


class TaskSpec(_Strict):
    """Subtasks over the items and their precedence."""

    subtasks: list[str] = Field(min_length=1, description="item ids; each subtask reaches one item")
    precedence: list[list[str]] = Field(
        default_factory=list, description="chains [a, b, ...]: a before b before ..."
    )
    start_mode: StartMode = Field(
        default=StartMode.FIXED,
        description="'fixed': every subtask starts at workspace.start; "
        "'previous-goal': at the previously reached item",
    )
    turns: Literal["human", "alternate"] = Field(
        default="human", description="'human': every step is the human's; 'alternate': the human and the robot "
        "take turns, and only the human's steps are scored"
    )
    first: Literal["human", "robot"] = Field(default="human", description="who takes the first step, with turns")
    robot_policy: Literal["any", "uniform"] = Field(
        default="any", description="with turns: 'any' counts every valid ordering once; 'uniform' weights "
        "orderings by the probability of a robot picking uniformly among the valid subtasks"
    )


#: The shortest-path model's rationality per metre where nothing else sets it: Tung et al.'s, the default of a
#: scene's ``[legibility] beta`` and of :class:`~legibml.human.ShortestPathModel` alike.
SHORTEST_PATH_BETA = 10.0


class LegibilitySpec(_Strict):
    """Parameters of the legibility objective."""

    beta: Positive = Field(default=SHORTEST_PATH_BETA, description="rationality, per metre of cost")
    penalty: NonNegative = Field(
        default=1.0, description="the fixed cost c of a wrong prediction"
    )
    fractions: list[Fraction] = Field(
        default_factory=lambda: [0.2, 0.4, 0.6],
        min_length=1,
        max_length=MAX_FRACTIONS,
        description=f"where Q lies on the optimal path to the true goal, by arc length, in (0, 1]; at most "
        f"{MAX_FRACTIONS}",
    )
    objective: Literal["exact", "expected"] = Field(
        default="exact", description="'exact': EnvLegibility of the model's optimal trajectories (Tung et al.); "
        "'expected': averaged over the model's distribution of trajectories (legibml.human.distribution)")
    draws: Annotated[Integer, Field(ge=1, le=4096)] = Field(
        default=64, description="trajectories drawn per planned path for the expected objective")
    draw_seed: Seed = Field(
        default=0, description="seed of the draws (the same draws score every layout)")


class HumanSpec(_Strict):
    """The human motion model's scene-level settings."""

    model: str = Field(default="shortest-path", description="'shortest-path' or a path to a trained model")
    clearance: NonNegative = Field(
        default=0.0, description="metres by which obstacles are inflated for the human's path"
    )
    shortest_path_spread: NonNegative = Field(
        default=0.0, description="the relative scale kappa of the shortest-path model's drawn trajectories in this "
        "scene's domain (legibml.human.distribution; a trained model's card records the one calibrated on its "
        "recordings); 0: the path itself. A trained model carries its own spread")
    iterations: Annotated[Integer, Field(ge=1, le=100000)] | None = Field(
        default=None, description="a trained model's optimiser iterations (a cap), by default its own")


class RobotSpec(_Strict):
    """The robot's working area (plotted; search keeps barriers out of it)."""

    area: list[Point] = Field(min_length=3, description="polygon in metres")
    label: str | None = Field(default=None, description="text for plots")


class SceneSpec(_Strict):
    """A whole scene file."""

    workspace: WorkspaceSpec
    items: list[ItemSpec] = Field(min_length=1)
    obstacles: list[ObstacleSpec] = Field(default_factory=list)
    barriers: list[BarrierSpec] = Field(default_factory=list)
    task: TaskSpec
    legibility: LegibilitySpec = Field(default_factory=LegibilitySpec)
    human: HumanSpec = Field(default_factory=HumanSpec)
    robot: RobotSpec | None = None
    schedule: list[ScheduleEntrySpec] | None = Field(
        default=None, description="barriers per task state: a state (a set of completed subtasks) with an "
        "entry shows that entry's barriers, every other state the top-level barriers")

    @model_validator(mode="after")
    def _within_the_vertex_limit(self) -> SceneSpec:
        """At most :data:`MAX_OBSTACLE_VERTICES` obstacle and barrier corners in all, in any one task state."""
        barriers = max([len(self.barriers), *(len(e.barriers) for e in self.schedule or [])])
        count = sum(len(o.polygon) for o in self.obstacles) + 4 * barriers
        if count > MAX_OBSTACLE_VERTICES:
            raise ValueError(f"obstacles and barriers have {count} corners in all (limit "
                             f"{MAX_OBSTACLE_VERTICES}: the visibility graph of shortest paths grows with their "
                             "square); simplify the polygons, e.g. with shapely's simplify()")
        return self


def json_schema() -> str:
    """The JSON Schema of scene files, as indented JSON text."""
    schema = SceneSpec.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "legibml scene"
    return json.dumps(schema, indent=2) + "\n"
