"""Checkpoints of resumable jobs: tensors and plain values only, written atomically, loaded without unpickling code."""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pydantic
import torch

from legibml.atomic import write_atomically
from legibml.errors import ConfigError


class ConfigDigest(str):
    """A config digest (hex), with the digests of its parts: ``"config"`` (the settings) and each file read.

    A checkpoint stores the parts beside the digest, so that a refused resume can say what changed.
    """

    parts: dict[str, str]

    def __new__(cls, value: str, parts: dict[str, str]) -> ConfigDigest:
        digest = super().__new__(cls, value)
        digest.parts = dict(parts)
        return digest


def config_digest(config: pydantic.BaseModel, files: Sequence[str | Path] = ()) -> ConfigDigest:
    """SHA-256 of a validated config and of the files it names, so a checkpoint is only resumed by its job.

    Args:
        config: The job's config.
        files: The files the job reads (scene, model, data): a changed
            file, not only a changed config, refuses the resume.
    """
    settings = json.dumps(config.model_dump(mode="json"), sort_keys=True).encode()
    digest = hashlib.sha256(settings)
    parts = {"config": hashlib.sha256(settings).hexdigest()}
    for path in files:
        digest.update(file_digest(path).encode())
        parts[str(path)] = file_digest(path)
    return ConfigDigest(digest.hexdigest(), parts)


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


def load_failure(exc: BaseException) -> str:
    """Why ``torch.load(..., weights_only=True)`` failed, in one line of our own.

    Torch's text is several lines advising ``weights_only=False`` (which would run the file's code): a
    file holding other Python objects is said to, naming the first; another failure gives its first line.
    """
    text = str(exc)
    found = re.search(r"Unsupported global: GLOBAL ([\w.]+)", text)
    if found:
        return (f"it holds the Python object {found.group(1)!r} besides tensors and plain values, and legibml never "
                "runs a file's code")
    if "WeightsUnpickler error" in text or "Weights only load failed" in text:
        return "not a file of tensors and plain values: damaged, or of another format"
    first = text.strip().splitlines()[0] if text.strip() else ""
    return f"{type(exc).__name__}: {first[:200]}" if first else type(exc).__name__


def save_tensors(path: str | Path, state: dict[str, Any]) -> None:
    """``torch.save(state, path)`` through a uniquely named temporary file and a rename.

    A crash leaves the old file, and two writers never share a temporary file.
    """
    write_atomically(path, lambda tmp: torch.save(state, tmp))


def save_checkpoint(path: str | Path, kind: str, version: int, digest: str, **state: Any) -> None:
    """Write a job checkpoint: ``state`` plus its kind, format version and config digest (and the digest's
    parts, for a :class:`ConfigDigest`)."""
    parts = {"config_parts": dict(digest.parts)} if isinstance(digest, ConfigDigest) else {}
    save_tensors(path, {"kind": kind, "format": version, "config_digest": str(digest), **parts, **state})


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
        raise ConfigError(path, "", f"cannot resume: unreadable {kind} checkpoint ({load_failure(exc)})") from None
    if not isinstance(state, dict) or state.get("kind") != kind or state.get("format") != version:
        raise ConfigError(path, "format", f"cannot resume: not a legibml {kind} checkpoint (format {version})")
    if state.get("config_digest") != digest:
        raise ConfigError(path, "config_digest", f"cannot resume: the checkpoint was made with {_changed(state, digest)} "
                          f"(delete it or {job} without --resume)")
    return state


def _changed(state: dict[str, Any], digest: str) -> str:
    """What differs between the digest a checkpoint was made with and ``digest``, in words."""
    before = state.get("config_parts")
    if not isinstance(digest, ConfigDigest) or not isinstance(before, dict):
        return "another config"
    changed = [name for name, value in digest.parts.items() if before.get(name) != value]
    changed += [name for name in before if name not in digest.parts]
    if not changed:
        return "another config"
    names = ["other settings" if name == "config" else f"another {Path(str(name)).name}" for name in changed]
    return ", ".join(names)
