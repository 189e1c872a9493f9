"""The project's exceptions: one base class, a few subclasses.

Every error meant for a user names the file (or object) and the problem in one line; the CLI prints
``str(error)`` and exits with status 2, never a traceback.
"""

from __future__ import annotations

from pathlib import Path


class MultilogError(Exception):
    """Base class of every error this project raises on purpose."""

    def __init__(self, message: str, path: str | Path | None = None):
        self.path = None if path is None else str(path)
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


class InputError(MultilogError):
    """A user-supplied file or value is malformed, missing or inconsistent."""


class FormatError(InputError):
    """A file does not follow the format it claims (or that we detected); names row/column when known."""

    def __init__(self, message: str, path: str | Path | None = None, row: int | None = None,
                 column: int | str | None = None):
        where = []
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column {column}")
        self.row, self.column = row, column
        super().__init__(f"{', '.join(where)}: {message}" if where else message, path)


class GeometryError(MultilogError):
    """A transform, rotation or camera model is invalid (not a rotation, not finite, ...)."""


class CalibrationError(MultilogError):
    """A calibration step cannot be solved (too few views, degenerate geometry, ...)."""
