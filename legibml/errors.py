"""Errors raised by legibml for bad input."""

from __future__ import annotations

from pathlib import Path

import pydantic


class ConfigError(ValueError):
    """A configuration or data file is invalid.

    The message always names the file, the field (or row) and what was
    expected, e.g. ``scene.toml: task.precedence[1]: unknown item 'blue'
    (expected one of: 'red', 'green')``.

    Args:
        source: The file (or a description such as ``"<dict>"``) that holds
            the bad value.
        field: Dotted path of the bad field, e.g. ``"items[2].position"``;
            empty when the problem concerns the whole file.
        message: What is wrong and what was expected.
    """

    def __init__(self, source: str | Path, field: str, message: str) -> None:
        self.source = str(source)
        self.field = field
        self.message = message
        where = f"{self.source}: {field}" if field else self.source
        super().__init__(f"{where}: {message}")


def validation_error(source: str | Path, exc: pydantic.ValidationError) -> ConfigError:
    """Turn pydantic's first validation error into a :class:`ConfigError` naming the field.

    Args:
        source: The file that was validated.
        exc: The error pydantic raised.
    """
    err = exc.errors()[0]
    field = ""
    for part in err["loc"]:
        field += f"[{part}]" if isinstance(part, int) else (f".{part}" if field else str(part))
    msg = err["msg"]
    if err["type"] == "missing":
        return ConfigError(source, field, "missing (expected a value)")
    if err["type"] == "extra_forbidden":
        return ConfigError(source, field, "unknown field (check the spelling; see the scene schema)")
    if err["type"] == "value_error":  # our own validators' messages say what they got
        msg = msg.removeprefix("Value error, ")
        return ConfigError(source, field, msg[0].lower() + msg[1:])
    got = err.get("input")
    return ConfigError(source, field, f"{msg[0].lower() + msg[1:]} (got {got!r})")
