"""Reading configuration files (TOML or JSON) and validating them with pydantic, with errors naming file and field."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, TypeVar

import pydantic

from legibml.errors import ConfigError, validation_error

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

Model = TypeVar("Model", bound=pydantic.BaseModel)


def read_config_file(path: str | Path) -> Any:
    """The parsed contents of a ``.toml`` or ``.json`` file.

    Raises:
        ConfigError: The file cannot be read, is not UTF-8, has another suffix, or does not parse.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read the file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(path, "", f"not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise ConfigError(path, "", f"unknown file type {suffix!r} (expected .toml or .json)")
    try:
        return json.loads(text) if suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(path, "", f"not valid {suffix[1:].upper()}: {exc}") from None
    except RecursionError:
        raise ConfigError(path, "", "nested too deeply to be a legibml file") from None
    except ValueError as exc:  # e.g. an integer of thousands of digits
        raise ConfigError(path, "", f"unreadable value: {exc}") from None


def validate(model: type[Model], data: Any, source: str | Path) -> Model:
    """``model.model_validate(data)``, turning pydantic's error into a :class:`ConfigError` naming the field."""
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as exc:
        raise validation_error(source, exc) from None


def load_config(model: type[Model], path: str | Path) -> Model:
    """Read a config file and validate it as ``model``."""
    return validate(model, read_config_file(path), path)


def relative_to(config_path: str | Path, value: str | Path) -> Path:
    """``value`` as a path: relative to the config file's folder unless absolute."""
    path = Path(value)
    return path if path.is_absolute() else Path(os.path.normpath(Path(config_path).parent / path))
