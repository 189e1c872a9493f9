"""TUM trajectory text files: ``timestamp tx ty tz qx qy qz qw`` per line, metres, one body per file.

Lines starting with ``#`` and blank lines are ignored; cells are separated by spaces or tabs (commas are
accepted too). The format defines metres, so ``units='auto'`` means m; the world is taken as Z-up
(``up_axis='y'`` converts a Y-up one). There is no "lost tracking" in TUM: a missing pose is a missing line,
which :meth:`Trajectory.sample` sees as a gap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FormatError, InputError
from ._table import LENGTH_TO_MM, parse_numeric_rows, read_text
from .trajectory import C_ZUP_FROM_YUP, Trajectory, trajectory_from_arrays

COLUMNS = ("timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")


def is_tum(head_lines: list[str]) -> bool:
    """Whether the first non-comment line has 8 numeric whitespace-separated fields."""
    for line in head_lines:
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            return False
        try:
            [float(p) for p in parts]
        except ValueError:
            return False
        return True
    return False


def read_tum(path: str | Path, *, body: str | None = None, units: str = "auto", up_axis: str = "auto",
             text: str | None = None) -> dict[str, Trajectory]:
    """Read one TUM file as body ``body`` (default: the file stem). Returns {body: Trajectory}."""
    path = Path(path)
    text = read_text(path) if text is None else text
    if units not in ("auto", *LENGTH_TO_MM):
        raise InputError(f"unknown length unit {units!r} (use mm, cm or m)", path)
    scale = LENGTH_TO_MM["m" if units == "auto" else units]
    if up_axis not in ("auto", "y", "z"):
        raise InputError(f"unknown up axis {up_axis!r} (use y or z)", path)
    fix = C_ZUP_FROM_YUP if up_axis == "y" else None
    rows, first = [], []
    for i, line in enumerate(text.split("\n"), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        rows.append(",".join(s.replace(",", " ").split()))
        first.append(i)
    if not rows:
        raise FormatError("no poses (expected lines 'timestamp tx ty tz qx qy qz qw')", path, row=1)
    # Row numbers: parse per contiguous run so that errors name the file's own line.
    arr = np.zeros((len(rows), 8))
    k = 0
    while k < len(rows):
        j = k
        while j + 1 < len(rows) and first[j + 1] == first[j] + 1:
            j += 1
        arr[k:j + 1] = parse_numeric_rows(rows[k:j + 1], first[k], 8, range(8), path, labels=COLUMNS,
                                          required=range(8))
        k = j + 1
    t = arr[:, 0]
    if t.size > 1 and np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise FormatError(f"timestamp {t[i]:.6f} does not increase (previous {t[i - 1]:.6f})", path,
                          row=first[i], column="1 (timestamp)")
    q = arr[:, 4:8]
    norm = np.linalg.norm(q, axis=1)
    if np.any(norm < 1e-9):
        i = int(np.argmax(norm < 1e-9))
        raise FormatError("zero-norm quaternion", path, row=first[i], column="5 (qx)")
    name = body or path.stem
    return {name: trajectory_from_arrays(name, t, q, arr[:, 1:4] * scale, np.ones(t.size, bool),
                                         source=str(path), T_world_fix=fix)}


def write_tum(path: str | Path, trajectory: Trajectory) -> None:
    """Write the valid samples of ``trajectory`` (our world, mm) as a TUM file (metres), atomically."""
    from scipy.spatial.transform import Rotation

    from ..fileio import atomic_write_text

    v = trajectory.valid
    T = trajectory.T_mocap_marker[v]
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat() if v.any() else np.zeros((0, 4))
    p = T[:, :3, 3] / 1000.0
    lines = [f"# body {trajectory.body}: timestamp tx ty tz qx qy qz qw (m)"]
    for t, pp, qq in zip(trajectory.t_mocap_s[v], p, q, strict=True):
        lines.append(" ".join(f"{x:.15g}" for x in (t, *pp, *qq)))
    atomic_write_text(path, "\n".join(lines) + "\n")
