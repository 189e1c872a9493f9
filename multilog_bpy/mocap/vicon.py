"""Vicon CSV exports: Tracker (``Objects`` section) and Nexus (``Segments`` section) layouts.

A file is one or more sections separated by blank lines; each section is::

    <section name>            e.g. Objects (Tracker), Segments / Trajectories / Model Outputs (Nexus)
    <frame rate in Hz>
    ,,<name>,,,,,,<name>,...  one cell per object, at its first column (Tracker: 'Global Angle Box:Box')
    Frame,Sub Frame,RX,RY,RZ,TX,TY,TZ,...
    ,,rad,rad,rad,mm,mm,mm,...  (optional units row)
    1,0,...                   data, blank cells = lost tracking

Sections whose columns are rotations + translations are read; others (marker ``Trajectories``, devices,
joints, model outputs) are skipped. Accepted rotation parameterisations per object (documented in
docs/mocap.md; anything else is rejected naming the column):

- ``RX, RY, RZ`` + ``TX, TY, TZ``: helical angle (axis * angle, a rotation vector, Vicon's "helical");
  radians unless the units row says ``deg``;
- ``RX, RY, RZ, RW`` + ``TX, TY, TZ``: unit quaternion in (x, y, z, w) order.

Lengths: the units row (``mm``, ``cm``, ``m``) or the caller; never guessed. Time: ``t_mocap_s = (Frame
- 1) / rate`` (frame 1 at 0 s). Vicon's world is Z-up: no conversion unless ``up_axis='y'``. A name
``Subject:Segment`` whose subject and segment agree ("Box:Box") is named by the subject ("Box"); others keep
the full ``Subject:Segment``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FormatError, InputError
from ._table import LENGTH_TO_MM, parse_numeric_rows, read_text, resolve_units, split_csv_line
from .trajectory import C_ZUP_FROM_YUP, Trajectory, trajectory_from_arrays

log = logging.getLogger(__name__)

HELICAL = ("RX", "RY", "RZ", "TX", "TY", "TZ")
QUATERNION = ("RX", "RY", "RZ", "RW", "TX", "TY", "TZ")
SKIPPED_SECTIONS = ("trajectories", "devices", "joints", "model outputs")


def is_vicon(head_lines: list[str]) -> bool:
    """Whether the first lines look like a Vicon CSV (a ``Frame,Sub Frame`` header row)."""
    for line in head_lines:
        cells = [c.strip().lower() for c in line.split(",")[:2]]
        if cells == ["frame", "sub frame"]:
            return True
    return False


def body_name(label: str) -> str:
    """Body name from a Vicon object label ('Global Angle Box:Box' -> 'Box', 'S:Seg' -> 'S:Seg')."""
    name = label.strip()
    for prefix in ("Global Angle ", "Global Angle:", "Global Translation "):
        if name.startswith(prefix):
            name = name[len(prefix):].strip()
    if ":" in name:
        subject, segment = name.split(":", 1)
        if subject.strip() == segment.strip():
            return subject.strip()
    return name


def read_vicon(path: str | Path, *, units: str = "auto", up_axis: str = "auto", text: str | None = None,
               ) -> dict[str, Trajectory]:
    """Read every object/segment of a Vicon Tracker or Nexus CSV export (see the module doc).

    Returns body name -> Trajectory (mm, our Z-up world), in file order.
    """
    path = Path(path)
    text = read_text(path) if text is None else text
    lines = text.split("\n")
    if up_axis not in ("auto", "y", "z"):
        raise InputError(f"unknown up axis {up_axis!r} (use y or z)", path)
    fix = C_ZUP_FROM_YUP if up_axis == "y" else None

    out: dict[str, Trajectory] = {}
    found_header = False
    for start, block in sections(lines):
        h = next((k for k, line in enumerate(block)
                  if [c.lower() for c in split_csv_line(line)[:2]] == ["frame", "sub frame"]), None)
        if h is None:
            continue
        found_header = True
        section = split_csv_line(block[0])[0] if h >= 2 else ""
        if section.lower() in SKIPPED_SECTIONS:
            log.debug("%s: skipping section %r (row %d)", path, section, start + 1)
            continue
        for name, traj in _read_section(path, block, start, h, units, fix).items():
            if name in out:
                raise FormatError(f"duplicated body name {name!r}", path, row=start + h)
            out[name] = traj
    if not found_header:
        raise FormatError("missing header row 'Frame, Sub Frame, ...' (not a Vicon CSV export?)", path, row=1)
    return out


def sections(lines: list[str]) -> list[tuple[int, list[str]]]:
    """The file's sections: runs of non-blank lines, as (0-based first line, its lines)."""
    blocks, start = [], None
    for i, line in enumerate(lines + [""]):
        blank = not line.strip(", \t")
        if blank and start is not None:
            blocks.append((start, lines[start:i]))
            start = None
        elif not blank and start is None:
            start = i
    return blocks


def _read_section(path: Path, block: list[str], start: int, h: int, units: str,
                  fix: np.ndarray | None) -> dict[str, Trajectory]:
    """The bodies of one section: ``block`` its lines (starting at file line ``start`` + 1), ``h`` the index
    of its 'Frame, Sub Frame' header line."""
    header = split_csv_line(block[h])
    n_cols = len(header)
    header_row = start + h + 1
    if h < 1:
        raise FormatError("missing object-name row above 'Frame, Sub Frame'", path, row=header_row)
    names_cells = split_csv_line(block[h - 1])
    names_row = start + h
    rate = _section_rate(block[:h - 1])
    if rate is None or not np.isfinite(rate) or rate <= 0:
        raise FormatError("missing or invalid frame-rate row above the object names", path,
                          row=start + max(h - 1, 1))
    data_start = h + 1
    unit_cells = [""] * n_cols
    if data_start < len(block):
        cand = split_csv_line(block[data_start])
        if cand[:2] == ["", ""] and any(c.lower() in ("mm", "cm", "m", "deg", "rad") for c in cand):
            unit_cells = cand + [""] * (n_cols - len(cand))
            data_start += 1

    lengths: set[str] = set()
    plan: list[tuple[str, str, int, int, bool]] = []  # (name, kind, first column in arr, n_rot, degrees)
    usecols = [0]
    seen: dict[str, int] = {}
    for label, c0, cols in _column_groups(header, names_cells, path, names_row):
        name = body_name(label)
        if name in seen:
            raise FormatError(f"duplicated body name {name!r}", path, row=names_row, column=c0 + 1)
        seen[name] = c0
        kind, cols, len_units, deg = _group_columns(label, c0, cols, header, unit_cells, path, header_row)
        lengths |= len_units
        plan.append((name, kind, len(usecols), 3 if kind == "helical" else 4, deg))
        usecols.extend(cols)
    if len(lengths) > 1:
        raise FormatError(f"objects use different length units {sorted(lengths)}", path, row=start + h + 2)
    unit = resolve_units(next(iter(lengths)) if lengths else None, units, path)
    scale = LENGTH_TO_MM[unit]

    data_lines = block[data_start:]
    arr = parse_numeric_rows(data_lines, start + data_start + 1, n_cols, usecols, path,
                             labels=[f"{header[c]}" for c in range(n_cols)], required=[0])
    frame = arr[:, 0]
    if frame.size > 1 and np.any(np.diff(frame) <= 0):
        i = int(np.argmax(np.diff(frame) <= 0)) + 1
        raise FormatError(f"frame {frame[i]:.0f} does not increase (previous {frame[i - 1]:.0f})", path,
                          row=start + data_start + 1 + i, column="1 (Frame)")
    t = (frame - 1.0) / rate
    out = {}
    for name, kind, k0, n_rot, deg in plan:
        rot = arr[:, k0:k0 + n_rot]
        pos = arr[:, k0 + n_rot:k0 + n_rot + 3] * scale
        valid = np.all(np.isfinite(rot), axis=1) & np.all(np.isfinite(pos), axis=1)
        q = np.full((t.size, 4), np.nan)
        if kind == "helical":
            if valid.any():
                rv = rot[valid] * (np.pi / 180.0 if deg else 1.0)
                q[valid] = Rotation.from_rotvec(rv).as_quat()
        else:
            norm = np.linalg.norm(np.where(valid[:, None], rot, 1.0), axis=1)
            bad = valid & (norm < 1e-9)
            if bad.any():
                i = int(np.argmax(bad))
                raise FormatError(f"zero-norm quaternion of {name!r}", path, row=start + data_start + 1 + i,
                                  column=usecols[k0] + 1)
            q = rot
        n_lost = int((~valid).sum())
        if n_lost:
            log.info("%s: body %r: %d of %d frames without tracking (invalid)", path, name, n_lost, t.size)
        out[name] = trajectory_from_arrays(name, t, q, pos, valid, source=str(path), T_world_fix=fix)
    return out


def _section_rate(lines: list[str]) -> float | None:
    """The first number in the lines above a section's object-name row (its frame rate), or None."""
    for line in lines:
        for c in split_csv_line(line):
            try:
                return float(c)
            except ValueError:
                continue
    return None


def _column_groups(header: list[str], names_cells: list[str], path: Path,
                   names_row: int) -> list[tuple[str, int, list[int]]]:
    """``(label, first column, columns)`` per object: a name cell starts an object."""
    groups: list[tuple[str, int, list[int]]] = []
    for c in range(2, len(header)):
        label = names_cells[c] if c < len(names_cells) else ""
        if label:
            groups.append((label, c, []))
        if groups:
            groups[-1][2].append(c)
        elif header[c]:
            raise FormatError("column without an object name", path, row=names_row, column=c + 1)
    return groups


def _group_columns(label: str, c0: int, cols: list[int], header: list[str], unit_cells: list[str], path: Path,
                   header_row: int) -> tuple[str, list[int], set[str], bool]:
    """One object's rotation kind ("helical" or "quaternion"), its columns (trailing blanks dropped), its
    length units (a set of at most one) and whether its angles are in degrees."""
    axes = tuple(header[c].upper() for c in cols)
    # Drop trailing blank columns of the last group.
    while axes and axes[-1] == "":
        axes, cols = axes[:-1], cols[:-1]
    if axes == HELICAL:
        kind = "helical"
    elif axes == QUATERNION:
        kind = "quaternion"
    else:
        raise FormatError(f"object {label!r}: columns {', '.join(axes)} are not an accepted rotation "
                          "parameterisation (RX, RY, RZ, TX, TY, TZ = helical; RX, RY, RZ, RW, TX, TY, "
                          "TZ = quaternion)", path, row=header_row, column=c0 + 1)
    n_rot = 3 if kind == "helical" else 4
    angle_units = {unit_cells[c].lower() for c in cols[:n_rot]} - {""}
    if kind == "helical" and angle_units - {"deg", "rad"} or len(angle_units) > 1:
        raise FormatError(f"object {label!r}: unsupported angle units {sorted(angle_units)}", path,
                          row=header_row + 1, column=c0 + 1)
    len_units = {unit_cells[c].lower() for c in cols[n_rot:]} - {""}
    if len_units - set(LENGTH_TO_MM) or len(len_units) > 1:
        raise FormatError(f"object {label!r}: unsupported length units {sorted(len_units)}", path,
                          row=header_row + 1, column=cols[n_rot] + 1)
    return kind, cols, len_units, "deg" in angle_units
