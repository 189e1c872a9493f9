"""Shared text-table helpers of the mocap readers: reading a file, and parsing a block of numeric rows fast
(NumPy's C parser) with a careful fallback that names the row and column of the first bad cell."""

from __future__ import annotations

import csv
import logging
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import FormatError, InputError
from ..fileio import read_bytes

log = logging.getLogger(__name__)

LENGTH_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
"""Scale from each accepted length unit to mm."""


def read_text(path: str | Path) -> str:
    """The file's text (UTF-8, BOM stripped; Latin-1 as fallback), line endings normalised to ``\\n``."""
    data = read_bytes(path, "mocap file")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def split_csv_line(line: str) -> list[str]:
    """Cells of one CSV line (quotes honoured), stripped."""
    if '"' in line:
        return [c.strip() for c in next(csv.reader([line]))]
    return [c.strip() for c in line.split(",")]


def resolve_units(file_units: str | None, units: str, path, *, what: str = "length units") -> str:
    """Pick the length unit: ``units`` ('auto', 'mm', 'cm', 'm') from the session/CLI, ``file_units`` what
    the file states (None when it does not). Never guesses: neither given -> InputError naming the file;
    both given and different -> InputError."""
    if units not in ("auto", *LENGTH_TO_MM):
        raise InputError(f"unknown length unit {units!r} (use mm, cm or m)", path)
    if units == "auto":
        if file_units is None:
            raise InputError(f"the file does not state its {what}; give them in the session "
                             "(mocap.units = \"mm\" | \"cm\" | \"m\") or with --units", path)
        return file_units
    if file_units is not None and file_units != units:
        raise InputError(f"the file states {what} {file_units!r} but {units!r} was given", path)
    return units


def parse_numeric_rows(lines: Sequence[str], first_row: int, n_cols: int, usecols: Sequence[int], path,
                       *, labels: Sequence[str] | None = None, delimiter: str = ",",
                       required: Sequence[int] = ()) -> np.ndarray:
    """Parse ``lines`` (one table row each, ``first_row`` = 1-based file row of ``lines[0]``) of exactly
    ``n_cols`` cells and return the columns ``usecols`` (0-based) as (n_rows, len(usecols)) float64, NaN
    where a cell is blank. ``required`` columns (0-based) must not be blank.

    Any deviation (truncated or long row, non-numeric cell, blank required cell) raises FormatError naming
    the file, its row and the column (1-based, with its label when ``labels`` names it).
    """
    usecols = list(usecols)
    n = len(lines)
    if n == 0:
        return np.zeros((0, len(usecols)))
    fast = _parse_fast(lines, n_cols, delimiter)
    if fast is not None:
        out = fast[:, usecols]
        req = [usecols.index(c) for c in required if c in usecols]
        if not req or not np.isnan(out[:, req]).any():
            if np.all(np.isfinite(out) | np.isnan(out)):
                return out
    # Slow path: find and name the first problem (or parse what the fast path refused, e.g. quotes).
    return _parse_slow(lines, first_row, n_cols, usecols, path, labels, delimiter, set(required))


def _parse_fast(lines: Sequence[str], n_cols: int, delimiter: str) -> np.ndarray | None:
    """All rows through NumPy's C parser; None (-> slow path) on anything unusual."""
    want = n_cols - 1
    fixed: list[str] = []
    append = fixed.append
    for line in lines:
        if delimiter != ",":
            if "," in line:
                return None
            line = line.replace(delimiter, ",")
        if line.count(",") != want or "n" in line or "N" in line or '"' in line:
            return None  # wrong cell count, nan/inf text or quotes: let the careful path decide
        if ",," in line or line[:1] == "," or line[-1:] == ",":
            # Blank cells -> 'nan' (two passes cover runs of blanks).
            line = line.replace(",,", ",nan,").replace(",,", ",nan,")
            if line[:1] == ",":
                line = "nan" + line
            if line[-1:] == ",":
                line = line + "nan"
        append(line)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            flat = np.fromstring(",".join(fixed), dtype=np.float64, sep=",")
        except (ValueError, DeprecationWarning):
            return None
    if flat.size != len(lines) * n_cols:
        return None
    return flat.reshape(len(lines), n_cols)


def _parse_slow(lines, first_row, n_cols, usecols, path, labels, delimiter, required) -> np.ndarray:
    out = np.full((len(lines), len(usecols)), np.nan)
    for i, line in enumerate(lines):
        row_no = first_row + i
        cells = split_csv_line(line) if delimiter == "," else [c.strip() for c in line.split(delimiter)]
        if len(cells) < n_cols:
            raise FormatError(f"truncated row: {len(cells)} cells, the header has {n_cols}", path,
                              row=row_no, column=len(cells) + 1)
        if len(cells) > n_cols:
            raise FormatError(f"row has {len(cells)} cells, the header has {n_cols}", path, row=row_no,
                              column=n_cols + 1)
        for k, c in enumerate(usecols):
            cell = cells[c]
            if cell == "":
                if c in required:
                    raise FormatError("empty cell", path, row=row_no, column=_col(c, labels))
                continue
            try:
                v = float(cell)
            except ValueError:
                v = None
            if v is None or not np.isfinite(v):
                raise FormatError(f"{cell!r} is not a number", path, row=row_no, column=_col(c, labels))
            out[i, k] = v
    return out


def _col(c: int, labels) -> str | int:
    if labels is not None and c < len(labels) and labels[c]:
        return f"{c + 1} ({labels[c]})"
    return c + 1
