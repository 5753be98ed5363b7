"""Barriers for an AR headset: a versioned JSON message and a glTF binary scene.

Tung et al. show the optimised barriers to the person through a
HoloLens 2 as cyan barriers with red outlines. :func:`ar_message` describes a
scene for any display, and :func:`ar_glb` builds the same as meshes.

**The message** (``legibml/schemas/ar.schema.json``, version
:data:`AR_VERSION`):

* ``frame`` — the workspace frame: ``origin`` ``[0, 0, 0]`` of the scene's
  coordinates, ``x`` and ``y`` in the table's (or floor's) plane as the scene
  file gives them, ``z`` up, metres; ``anchor`` — two known points to place
  it: the workspace's corners ``[x_min, y_min]`` and ``[x_max, y_min]`` (the
  person's edge of the table; the near-left corner is the origin's side when
  ``x_min = y_min = 0``). A headset places the frame by marking those two
  corners on the real table: the first gives the origin offset, the second
  the direction of ``x``.
* ``bounds`` — the workspace rectangle.
* ``items`` — ``id``, ``position`` ``[x, y]``, ``size``, ``shape``, ``angle``
  (degrees, counter-clockwise seen from above), ``color``, ``label``.
* ``obstacles`` — static obstacles: ``polygon`` and ``height``.
* ``barriers`` — each shown barrier after merging overlapping ones
  into their convex hull, as the objective sees them: ``polygon`` ``[[x, y],
  …]`` (counter-clockwise), ``height``, and ``colors`` (``fill`` cyan,
  ``edge`` red). With a schedule, these are shown in the task states
  without an entry in ``states``.
* ``states`` — only for a scene with a ``[[schedule]]``: one entry per
  schedule entry, in file order, ``{"done": [item ids], "barriers":
  [...]}``: once exactly the subtasks ``done`` are completed, the display
  shows these barriers (merged and formatted as the top-level ones) instead.

**The glTF binary** holds the same in metres with ``y`` up, as glTF
requires (a scene point ``(x, y, z)`` is the glTF point ``(x, z, −y)``): the
table or floor as a thin slab, the items as boxes or cylinders in their
colours, each barrier as a cyan prism with a red rim along its
top edges, static obstacles grey. Node names: ``table``, ``item:<id>``,
``barrier:<k>``, ``barrier-edge:<k>``, ``obstacle:<k>``.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import shapely
from matplotlib.colors import to_rgba
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from legibml.scene import Scene, done_names

#: Version of the AR message (2: the optional ``states``).
AR_VERSION = 3

#: Default height of barriers, metres (tabletop barriers; a floor scene may want more).
BARRIER_HEIGHT = 0.15

#: Height of static obstacles, metres.
OBSTACLE_HEIGHT = 0.3

#: Tung et al.'s colours: cyan barriers with red outlines.
BARRIER_COLORS = {"fill": "#00ffff", "edge": "#ff0000"}

#: Half-width of a barrier's red rim, metres.
EDGE_WIDTH = 0.004

#: Thickness of the table slab and of the items, metres.
SLAB = 0.01


def ar_message(scene: Scene, height: float = BARRIER_HEIGHT) -> dict[str, Any]:
    """The AR message of a scene (see the module docstring).

    Args:
        scene: The scene (its shown barriers are exported).
        height: Height of the barriers, metres.

    Raises:
        ValueError: ``height`` is not a positive finite number.
    """
    if not 0 < height < float("inf"):
        raise ValueError(f"height must be a positive number of metres, got {height}")
    (x0, y0), (x1, y1) = scene.bounds
    shapes = scene.obstacle_shapes(0.0)
    statics = shapes[: len(scene.spec.obstacles)]
    message = {
        "version": AR_VERSION,
        "scene": scene.spec.workspace.name or scene.source,
        "frame": {
            "origin": [0.0, 0.0, 0.0],
            "axes": {"x": "along the workspace's x (the person's edge of the table)",
                     "y": "along the workspace's y (away from the person)", "z": "up"},
            "units": "metres",
            "anchor": {"method": "two-points", "points": [[float(x0), float(y0)], [float(x1), float(y0)]],
                       "note": "mark these two corners of the real workspace: the first fixes the origin, "
                               "the second the direction of x"},
        },
        "bounds": [[float(x0), float(y0)], [float(x1), float(y1)]],
        "items": [{"id": item.id, "position": [float(v) for v in item.position], "size": [float(v) for v in item.size],
                   "shape": item.shape, "angle": float(item.angle), "color": _hex(item.color),
                   "label": item.label or item.id}
                  for item in scene.spec.items],
        "obstacles": [{"polygon": _ring(p), "height": OBSTACLE_HEIGHT, "label": o.label}
                      for p, o in zip(statics, scene.spec.obstacles)],
        "barriers": _barriers(scene, height),
    }
    if len(scene.schedule):
        message["states"] = [{"done": done_names(scene, entry.done), "barriers": _barriers(entry.scene, height)}
                             for entry in scene.schedule.entries]
    return message


def _barriers(scene: Scene, height: float) -> list[dict[str, Any]]:
    """A scene's barriers, merged as the objective merges them, as the message lists them."""
    virtual = scene.obstacle_shapes(0.0)[len(scene.spec.obstacles):]
    return [{"polygon": _ring(p), "height": float(height), "colors": dict(BARRIER_COLORS)} for p in virtual]


def ar_glb(scene: Scene, height: float = BARRIER_HEIGHT) -> bytes:
    """The scene as a glTF binary (see the module docstring)."""
    import trimesh

    message = ar_message(scene, height)
    world = trimesh.Scene()
    (x0, y0), (x1, y1) = message["bounds"]
    table = Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
    world.add_geometry(_prism(table, -SLAB, 0.0, "#d9c8a9"), node_name="table", geom_name="table")
    for i, item in enumerate(message["items"]):
        w, h = item["size"]
        name = f"item:{item['id']}"
        world.add_geometry(_prism(scene.item_footprint(i), 0.0, min(w, h), item["color"]), node_name=name,
                           geom_name=name)
    for k, obstacle in enumerate(message["obstacles"]):
        name = f"obstacle:{k}"
        world.add_geometry(_prism(Polygon(obstacle["polygon"]), 0.0, obstacle["height"], "#808080"),
                           node_name=name, geom_name=name)
    _add_barriers(world, message["barriers"])
    for k, state in enumerate(message.get("states", [])):
        group = f"state-{k}"
        world.graph.update(frame_from=world.graph.base_frame, frame_to=group)
        _add_barriers(world, state["barriers"], group)
    return world.export(file_type="glb")


def _add_barriers(world: Any, barriers: list[dict[str, Any]], group: str | None = None) -> None:
    """Add barrier prisms and rims to a trimesh scene, under node ``group`` (``None``: the root)."""
    prefix = "" if group is None else f"{group}/"
    for k, barrier in enumerate(barriers):
        shape = Polygon(barrier["polygon"])
        name = f"{prefix}barrier:{k}"
        world.add_geometry(_prism(shape, 0.0, barrier["height"], barrier["colors"]["fill"]),
                           node_name=name, geom_name=name, parent_node_name=group)
        rim = shape.exterior.buffer(EDGE_WIDTH, join_style="mitre")
        name = f"{prefix}barrier-edge:{k}"
        world.add_geometry(_prism(rim, barrier["height"], barrier["height"] + EDGE_WIDTH, barrier["colors"]["edge"]),
                           node_name=name, geom_name=name, parent_node_name=group)


def _ring(polygon: Polygon) -> list[list[float]]:
    """Counter-clockwise vertices without the closing repeat."""
    coords = np.asarray(orient(polygon, 1.0).exterior.coords)[:-1]
    return [[float(x), float(y)] for x, y in coords]


def _hex(color: str | None) -> str:
    r, g, b, _ = to_rgba(color or "tab:gray")
    return f"#{round(255 * r):02x}{round(255 * g):02x}{round(255 * b):02x}"


def _prism(shape: Polygon, bottom: float, top: float, color: str) -> Any:
    """A vertical prism over a polygon (holes allowed), in glTF's y-up axes, one colour."""
    import trimesh

    triangles = shapely.constrained_delaunay_triangles(shape)
    tris = [np.asarray(t.exterior.coords)[:3] for t in triangles.geoms]
    vertices: list[tuple[float, float, float]] = []
    faces: list[tuple[int, int, int]] = []
    for tri in tris:  # top and bottom faces
        if _signed_area(tri) < 0:
            tri = tri[::-1]
        base = len(vertices)
        vertices += [(x, y, top) for x, y in tri] + [(x, y, bottom) for x, y in tri]
        faces += [(base, base + 1, base + 2), (base + 3, base + 5, base + 4)]
    for k, ring in enumerate([shape.exterior, *shape.interiors]):
        # Outer walls counter-clockwise, hole walls clockwise: every wall faces away from the solid.
        coords = np.asarray(orient(Polygon(ring), 1.0 if k == 0 else -1.0).exterior.coords)
        for (ax, ay), (bx, by) in zip(coords[:-1], coords[1:]):  # side walls, facing out
            base = len(vertices)
            vertices += [(ax, ay, bottom), (bx, by, bottom), (bx, by, top), (ax, ay, top)]
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    v = np.asarray(vertices, dtype=np.float64)
    mesh = trimesh.Trimesh(vertices=np.stack([v[:, 0], v[:, 2], -v[:, 1]], 1), faces=np.asarray(faces), process=True)
    # A mesh built without a visual gets a ColorVisuals; the stubs type it as any visual kind.
    visual = cast(trimesh.visual.ColorVisuals, mesh.visual)
    visual.face_colors = (np.array(to_rgba(color)) * 255).round().astype(np.uint8)
    return mesh


def _signed_area(tri: np.ndarray) -> float:
    (ax, ay), (bx, by), (cx, cy) = tri
    return 0.5 * ((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))
