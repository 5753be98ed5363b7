"""Checkpoints of resumable jobs: tensors and plain values only, written atomically, loaded without unpickling code."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pydantic
import torch

from legibml.errors import ConfigError


def config_digest(config: pydantic.BaseModel) -> str:
    """SHA-256 of a validated config, so a checkpoint is only resumed by the job that wrote it."""
    return hashlib.sha256(json.dumps(config.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()


def save_tensors(path: str | Path, state: dict[str, Any]) -> None:
    """``torch.save(state, path)`` through a temporary file and a rename (a crash leaves the old file)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def save_checkpoint(path: str | Path, kind: str, version: int, digest: str, **state: Any) -> None:
    """Write a job checkpoint: ``state`` plus its kind, format version and config digest."""
    save_tensors(path, {"kind": kind, "format": version, "config_digest": digest, **state})


def load_checkpoint(path: str | Path, kind: str, version: int, digest: str, job: str) -> dict[str, Any] | None:
    """Read a checkpoint written by :func:`save_checkpoint` with ``weights_only=True``.

    Args:
        path: The checkpoint file.
        kind: What wrote it (``"training"``, ``"search"``).
        version: The format version expected.
        digest: The config digest of the job resuming (:func:`config_digest`).
        job: The verb for the error message (``"train"``, ``"search"``).

    Returns:
        The state, or ``None`` when there is no checkpoint.

    Raises:
        ConfigError: The file is unreadable, of another kind or version, or
            was written with another config.
    """
    path = Path(path)
    if not path.exists():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt or unsafe files raise several kinds
        raise ConfigError(path, "", f"cannot resume: unreadable {kind} checkpoint ({exc})") from None
    if not isinstance(state, dict) or state.get("kind") != kind or state.get("format") != version:
        raise ConfigError(path, "format", f"cannot resume: not a legibml {kind} checkpoint (format {version})")
    if state.get("config_digest") != digest:
        raise ConfigError(path, "config_digest", "cannot resume: the checkpoint was made with another config "
                          f"(delete it or {job} without --resume)")
    return state
