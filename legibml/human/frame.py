"""The frame a learned model works in, and the map from the frames of recordings into it.

A model is trained on positions in one frame: THÖR-MAGNI's lab floor for
walking, the table frame of :mod:`legibml.datasets.table_frame` for
reaching. Its checkpoint records that frame (docs/architecture.md, "Frames"):

* ``description`` — the frame's description, exactly as the training
  dataset's :attr:`~legibml.datasets.TrajectoryDataset.frame` read;
* ``kind`` — ``"table"`` (3-D: x, y on a table, z up) or ``"floor"``
  (planar), which is what scenes (planar, metres) are drawn in;
* for data mapped before training, ``source`` (the recordings' own frame)
  and the rigid ``transform`` from it (a :class:`~legibml.datasets.TableFrame`).

:meth:`ModelFrame.map` brings a dataset into the model's frame: unchanged
when it is already there, through the recorded transform when it is in the
source frame, and otherwise refused with an error naming both frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from legibml.datasets import TableFrame, TrajectoryDataset, to_table_frame
from legibml.errors import ConfigError

#: Frame kinds and the dimension of positions in them.
KINDS = {"table": 3, "floor": 2}


@dataclass(frozen=True, eq=False)
class ModelFrame:
    """The frame of a model's positions.

    Attributes:
        description: The frame, as the training data described it.
        kind: ``"table"`` or ``"floor"`` (:data:`KINDS`).
        source: The frame the recordings came in, when the training data
            were mapped from it; else ``None``.
        transform: The map from ``source`` (``None`` when ``source`` is).
    """

    description: str
    kind: str
    source: str | None = None
    transform: TableFrame | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"frame kind must be one of {sorted(KINDS)}, got {self.kind!r}")
        if (self.source is None) != (self.transform is None):
            raise ValueError("a frame's source and transform come together")

    @property
    def dim(self) -> int:
        """The dimension of positions in this frame."""
        return KINDS[self.kind]

    @classmethod
    def of_training_data(cls, dataset: TrajectoryDataset, source: TrajectoryDataset | None = None,
                         transform: TableFrame | None = None) -> ModelFrame:
        """The frame of a model trained on ``dataset``, mapped from ``source``'s frame by ``transform``."""
        kind = "table" if dataset.dim == 3 else "floor"
        return cls(dataset.frame, kind, None if source is None else source.frame, transform)

    def map(self, dataset: TrajectoryDataset, where: str = "<data>") -> TrajectoryDataset:
        """The dataset in this frame.

        Args:
            dataset: Recorded trajectories.
            where: What to name in an error (a file or a command-line option).

        Raises:
            ConfigError: The dataset is in neither this frame nor its source frame.
        """
        if dataset.frame == self.description:
            return dataset
        if self.transform is not None and dataset.frame == self.source:
            return to_table_frame(dataset, self.transform)
        expected = repr(self.description) if self.source is None else \
            f"{self.description!r} or its source frame {self.source!r}"
        raise ConfigError(where, "frame", f"the data are in the frame {dataset.frame!r}, the model expects "
                          f"{expected}; map them first, or declare them to be in the model's frame")

    def to_json(self) -> dict[str, Any]:
        """JSON-compatible form (the checkpoint's ``frame``); floats round-trip exactly."""
        out: dict[str, Any] = {"description": self.description, "kind": self.kind}
        if self.transform is not None:
            out["source"] = self.source
            out["transform"] = {"rotation": self.transform.rotation.tolist(),
                                "origin": self.transform.origin.tolist(), "fit_rms": self.transform.fit_rms}
        return out

    @classmethod
    def from_json(cls, data: Any, where: str = "<checkpoint>") -> ModelFrame:
        """Read :meth:`to_json`'s form.

        Raises:
            ConfigError: Fields are missing or malformed.
        """
        if not isinstance(data, dict) or not isinstance(data.get("description"), str) \
                or data.get("kind") not in KINDS:
            raise ConfigError(where, "frame", "expected {description: str, kind: 'table' or 'floor', ...}")
        transform = None
        if "transform" in data:
            spec = data["transform"]
            try:
                fit = spec.get("fit_rms")
                transform = TableFrame(np.asarray(spec["rotation"], dtype=np.float64),
                                       np.asarray(spec["origin"], dtype=np.float64),
                                       None if fit is None else float(fit))
            except (AttributeError, KeyError, TypeError, ValueError) as exc:
                raise ConfigError(where, "frame.transform", f"expected a rotation (3x3) and an origin (3,): {exc}") \
                    from None
            if not isinstance(data.get("source"), str):
                raise ConfigError(where, "frame.source", "expected the source frame's description with a transform")
        try:
            return cls(data["description"], data["kind"], data.get("source") if transform else None, transform)
        except ValueError as exc:
            raise ConfigError(where, "frame", str(exc)) from None
