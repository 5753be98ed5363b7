"""Figures: scenes (items, obstacles, barriers, optimal paths) and goal-prediction curves."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.patches import Circle, Patch, Polygon as PolygonPatch  # noqa: E402

from legibml.datasets import TrajectoryDataset  # noqa: E402
from legibml.errors import ConfigError  # noqa: E402
from legibml.evaluation import FractionResult  # noqa: E402
from legibml.human import HumanModel  # noqa: E402
from legibml.scene import Scene  # noqa: E402

if TYPE_CHECKING:  # a type only: drawing a search's figures does not load the predictor
    from legibml.predictor import ReplayResult

#: Colours of the AR barriers, as Tung et al.'s HoloLens interface shows them.
BARRIER_FACE = "cyan"
BARRIER_EDGE = "red"


def draw_scene(ax: Axes, scene: Scene, model: HumanModel | None = None, title: str | None = None) -> None:
    """Draw a scene, and the model's optimal paths from the start to every subtask's item.

    Args:
        ax: Matplotlib axes.
        scene: The layout.
        model: Human motion model whose paths are drawn; ``None`` draws none.
        title: Axes title; defaults to the workspace name or the source.
    """
    (x0, y0), (x1, y1) = scene.bounds
    ax.add_patch(PolygonPatch([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], closed=True, fill=False, lw=1.5, ec="k"))
    if scene.spec.robot is not None:
        ax.add_patch(
            PolygonPatch(scene.spec.robot.area, closed=True, fc="none", ec="tab:purple", hatch="//", lw=1.0,
                         label=scene.spec.robot.label or "robot area")
        )
    n_static = len(scene.spec.obstacles)
    shapes = scene.obstacle_shapes(0.0)
    for k, poly in enumerate(shapes):
        xy = np.asarray(poly.exterior.coords)
        if k < n_static:
            ax.add_patch(PolygonPatch(xy, closed=True, fc="0.55", ec="0.3", lw=1.0))
        else:
            ax.add_patch(PolygonPatch(xy, closed=True, fc=BARRIER_FACE, ec=BARRIER_EDGE, lw=2.0, alpha=0.85))
    if scene.clearance > 0:
        for poly in scene.obstacle_shapes():
            xy = np.asarray(poly.exterior.coords)
            ax.plot(xy[:, 0], xy[:, 1], ls=":", lw=0.8, c="0.4")
    for item in scene.spec.items:
        colour = item.color or "tab:blue"
        patch: Patch
        if item.shape == "circle":
            patch = Circle(item.position, item.size[0] / 2, fc=colour, ec="k", lw=0.8)
        else:
            i = scene.item_ids.index(item.id)
            patch = PolygonPatch(np.asarray(scene.item_footprint(i).exterior.coords), closed=True, fc=colour, ec="k", lw=0.8)
        ax.add_patch(patch)
        top = (item.position[0], item.position[1] + max(item.size) / 2)
        ax.annotate(item.label or item.id, top, xytext=(0, 3), textcoords="offset points", ha="left", fontsize=7,
                    rotation=25)
    if model is not None:
        batch = scene.to_batch()
        goals = batch.items[:, scene.goal_indices()]
        with torch.no_grad():
            paths = model.plan(batch, batch.start[:, None], goals)
        for g, item_index in enumerate(scene.goal_indices()):
            if not bool(paths.reachable[0, 0, g]):
                continue
            wp = paths.waypoints[0, 0, g].numpy()
            colour = scene.spec.items[item_index].color or "tab:blue"
            ax.plot(wp[:, 0], wp[:, 1], c=colour, lw=1.2, alpha=0.9)
    ax.plot(*scene.start, marker="*", ms=12, c="k", ls="none", label="start")
    ax.set_xlim(x0 - 0.03 * (x1 - x0), x1 + 0.03 * (x1 - x0))
    ax.set_ylim(y0 - 0.03 * (y1 - y0), y1 + 0.03 * (y1 - y0))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or scene.spec.workspace.name or scene.source, fontsize=9)


def plot_scene(scene: Scene, path: str | Path, model: HumanModel | None = None, title: str | None = None) -> Path:
    """Write a PNG of a scene (see :func:`draw_scene`) and return its path."""
    path = _png(path)
    (x0, y0), (x1, y1) = scene.bounds
    aspect = (y1 - y0) / (x1 - x0)
    fig, ax = plt.subplots(figsize=(7, max(3.0, 7 * aspect)))
    draw_scene(ax, scene, model, title)
    _save(fig, path)
    return path


def _png(path: str | Path) -> Path:
    """The path with ``.png`` appended when it has no suffix (what matplotlib writes)."""
    path = Path(path)
    return path if path.suffix else path.with_name(path.name + ".png")


def _save(fig: plt.Figure, path: Path) -> None:
    """Lay out and write a figure, creating its folder; a path that cannot be written is a ConfigError."""
    fig.tight_layout()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=130)
    except OSError as exc:
        raise ConfigError(path, "", f"cannot write the picture ({exc.strerror or exc})") from None
    finally:
        plt.close(fig)


def plot_accuracy(curves: Mapping[str, Sequence[FractionResult]], path: str | Path, title: str = "") -> Path:
    """Write a PNG of goal-prediction accuracy against fraction observed, one line per model.

    Args:
        curves: Model name to its results (from
            :func:`legibml.evaluation.evaluate_goal_prediction`).
        path: Where to write the PNG.
        title: Figure title (e.g. the dataset and split).
    """
    path = _png(path)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for name, results in curves.items():
        ax.plot([r.fraction for r in results], [r.accuracy for r in results], marker="o", label=name)
    ax.set_xlabel("fraction of the trajectory observed")
    ax.set_ylabel("accuracy (true goal is the argmax)")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title, fontsize=9)
    _save(fig, path)
    return path


def plot_beliefs(result: ReplayResult, dataset: TrajectoryDataset, path: str | Path, count: int = 6) -> Path:
    """Write a PNG of the predictor's belief in the true goal over time, for ``count`` trajectories of a replay.

    Args:
        result: From :func:`legibml.predictor.replay`.
        dataset: The trajectories replayed (in the same order).
        path: Where to write the PNG.
        count: How many trajectories (evenly spread over the dataset).
    """
    path = _png(path)
    fig, ax = plt.subplots(figsize=(6, 3.8))
    goals = list(dataset.goal_ids)
    picks = np.unique(np.linspace(0, len(dataset) - 1, min(count, len(dataset))).round().astype(int))
    for i in picks:
        t, probs = result.beliefs[i]
        traj = dataset.trajectories[i]
        ax.plot(t - t[0], probs[:, goals.index(traj.goal)], label=f"{traj.id} ({traj.goal})")
    threshold = result.commit["threshold"]
    assert threshold is not None  # replay always records the commit threshold
    ax.axhline(threshold, color="k", ls=":", lw=1, label="commit threshold")
    ax.set_xlabel("time since the reach began (s)")
    ax.set_ylabel("P(true goal)")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    ax.set_title(f"{dataset.name}: the predictor's belief in the true goal", fontsize=9)
    _save(fig, path)
    return path
