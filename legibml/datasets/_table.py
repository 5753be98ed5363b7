"""Reading CSV tables cell by cell, with errors that name the file, row and column.

Rows are numbered as a spreadsheet numbers them: the header is row 1, the
first data row is row 2, so ``row 17`` is line 17 of the file.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from legibml.errors import ConfigError

FIRST_DATA_ROW = 2
"""Spreadsheet row number of the first data row (the header is row 1)."""


def cell(row_index: int, column: str) -> str:
    """The ``field`` of a `ConfigError` for one cell.

    Args:
        row_index: 0-based index of the data row.
        column: Column name.

    Returns:
        E.g. ``"row 17, column t"`` for ``row_index=15``.
    """
    return f"row {row_index + FIRST_DATA_ROW}, column {column}"


def read_table(
    path: Path,
    required: Sequence[str],
    optional: Sequence[str] = (),
    *,
    strict: bool = True,
) -> dict[str, np.ndarray]:
    """Read a CSV file as text columns.

    Every cell is kept as the text it holds (no type guessing, no NaN for
    empty cells), so that each value can be parsed and reported by row.
    Blank lines at the end of the file are ignored; a blank line between
    rows is an error.

    Args:
        path: The CSV file.
        required: Columns the file must have.
        optional: Columns the file may have.
        strict: Whether any other column is an error; when False other
            columns are ignored.

    Returns:
        Column name to an object array of ``str`` of shape (rows,), for the
        required columns and those optional columns present.

    Raises:
        FileNotFoundError: The file does not exist.
        ConfigError: The file is empty or not UTF-8 text, a required column is missing, a
            column is repeated or (when strict) unexpected, or a row between
            others is blank.
    """
    expected = ", ".join([*required, *(f"{c} (optional)" for c in optional)])
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        frame = pd.read_csv(path, dtype=str, keep_default_na=False, na_filter=False, skip_blank_lines=False)
    except pd.errors.EmptyDataError:
        raise ConfigError(path, "", f"empty file (expected a header with columns {expected})") from None
    except UnicodeDecodeError as error:  # e.g. a binary file
        raise ConfigError(path, "", f"not a UTF-8 text file (byte {error.start}: {error.reason}; expected a CSV "
                          f"table with columns {expected})") from None
    except pd.errors.ParserError as error:
        fields = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(error))
        if fields:  # pandas counts the lines of the file, as our rows are counted
            expected_n, line, seen = fields.groups()
            raise ConfigError(path, f"row {line}", f"{seen} fields, but the header has {expected_n}") from None
        raise ConfigError(path, "", f"not a valid CSV table: {error}") from None
    columns = [str(c) for c in frame.columns]
    for column in columns:
        if column.endswith(".1") and column[:-2] in columns:
            raise ConfigError(path, "header", f"column {column[:-2]!r} appears more than once")
    for column in required:
        if column not in columns:
            raise ConfigError(path, "header", f"missing column {column!r} (expected columns {expected})")
    if strict:
        for column in columns:
            if column not in required and column not in optional:
                raise ConfigError(path, "header", f"unexpected column {column!r} (expected columns {expected})")
    blank = (frame == "").all(axis=1).to_numpy()
    n_rows = len(blank) - int(np.argmin(blank[::-1])) if not blank.all() else 0
    inner_blank = np.flatnonzero(blank[:n_rows])
    if inner_blank.size:
        raise ConfigError(path, f"row {inner_blank[0] + FIRST_DATA_ROW}", "empty row")
    keep = [c for c in (*required, *optional) if c in columns]
    return {c: frame[c].to_numpy(dtype=object)[:n_rows] for c in keep}


def parse_floats(path: Path, column: str, values: np.ndarray) -> np.ndarray:
    """Parse a text column as finite floats.

    Args:
        path: The file, for error messages.
        column: The column name, for error messages.
        values: Object array of ``str``, shape (rows,).

    Returns:
        float64 array of shape (rows,), parsed exactly (a value written with
        ``repr`` reads back bit for bit).

    Raises:
        ConfigError: A cell is empty, not a number, or not finite.
    """
    parsed = np.empty(len(values), dtype=np.float64)
    for i, text in enumerate(values):
        stripped = text.strip()
        if not stripped:
            raise ConfigError(path, cell(i, column), "missing value (expected a number)")
        try:
            parsed[i] = float(stripped)
        except ValueError:
            raise ConfigError(path, cell(i, column), f"not a number: {text!r}") from None
        if not np.isfinite(parsed[i]):
            raise ConfigError(path, cell(i, column), f"not a finite number: {text!r}")
    return parsed


def parse_ints(path: Path, column: str, values: np.ndarray) -> np.ndarray:
    """Parse a text column as integers (``"3"`` or ``"3.0"``, not ``"3.5"``).

    Args:
        path: The file, for error messages.
        column: The column name, for error messages.
        values: Object array of ``str``, shape (rows,).

    Returns:
        int64 array of shape (rows,).

    Raises:
        ConfigError: A cell is empty, not a number or not a whole number.
    """
    floats = parse_floats(path, column, values)
    whole = np.round(floats)
    bad = np.flatnonzero(whole != floats)
    if bad.size:
        i = int(bad[0])
        raise ConfigError(path, cell(i, column), f"not a whole number: {values[i]!r}")
    return whole.astype(np.int64)


def parse_labels(path: Path, column: str, values: np.ndarray) -> np.ndarray:
    """Strip a text column of identifiers and check that no cell is empty.

    Args:
        path: The file, for error messages.
        column: The column name, for error messages.
        values: Object array of ``str``, shape (rows,).

    Returns:
        Object array of stripped ``str``, shape (rows,).

    Raises:
        ConfigError: A cell is empty.
    """
    stripped = np.array([v.strip() for v in values], dtype=object)
    empty = np.flatnonzero(stripped == "")
    if empty.size:
        raise ConfigError(path, cell(int(empty[0]), column), "missing value (expected an identifier)")
    return stripped


def require_constant(
    path: Path, rows: Sequence[int], label: str, values: Sequence[object] | np.ndarray, kind: str, name: str
) -> None:
    """Check that a column holds one value over the rows of one trajectory.

    Args:
        path: The file, for error messages.
        rows: 0-based data rows of the trajectory, in file order.
        label: The column name.
        values: The column's values, indexed by row.
        kind: What the rows make up (``"trajectory"``, ``"segment"``).
        name: Its id.

    Raises:
        ConfigError: A row's value differs from the first row's, naming that row.
    """
    first = rows[0]
    changed = [r for r in rows if values[r] != values[first]]
    if changed:
        raise ConfigError(
            path,
            cell(changed[0], label),
            f"{label} {values[changed[0]]!r} of {kind} {name!r} differs from {values[first]!r} "
            f"in row {first + FIRST_DATA_ROW} (a {kind} has one {label})",
        )
