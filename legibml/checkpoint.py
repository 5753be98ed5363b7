"""Checkpoints of resumable jobs: tensors and plain values only, written atomically, loaded without unpickling code."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pydantic
import torch

from legibml.atomic import write_atomically
from legibml.errors import ConfigError


def config_digest(config: pydantic.BaseModel, files: Sequence[str | Path] = ()) -> str:
    """SHA-256 of a validated config and of the files it names, so a checkpoint is only resumed by its job.

    Args:
        config: The job's config.
        files: The files the job reads (scene, model, data): a changed
            file, not only a changed config, refuses the resume.
    """
    digest = hashlib.sha256(json.dumps(config.model_dump(mode="json"), sort_keys=True).encode())
    for path in files:
        digest.update(file_digest(path).encode())
    return digest.hexdigest()


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def record_digest(calls: Sequence[dict[str, torch.Tensor]]) -> str:
    """SHA-256 over a record of calls (each a dict of tensors): its keys, shapes, dtypes and bytes, in order."""
    digest = hashlib.sha256()
    for call in calls:
        for key in sorted(call):
            value = call[key].detach().contiguous().cpu()
            digest.update(f"{key}:{tuple(value.shape)}:{value.dtype};".encode())
            digest.update(value.numpy().tobytes())
    return digest.hexdigest()


def save_tensors(path: str | Path, state: dict[str, Any]) -> None:
    """``torch.save(state, path)`` through a uniquely named temporary file and a rename.

    A crash leaves the old file, and two writers never share a temporary file.
    """
    write_atomically(path, lambda tmp: torch.save(state, tmp))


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
