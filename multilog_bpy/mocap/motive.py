"""OptiTrack Motive CSV exports (format versions 1.2x): reader and writer.

Layout (see docs/mocap.md): row 1 key/value metadata (``Format Version``, ``Take Name``, ``Capture Frame
Rate``, ``Export Frame Rate``, ``Rotation Type``, ``Length Units``, ``Coordinate Space``, ...), a blank row,
then header rows ``Type`` / ``Name`` / ``ID`` / (``Rotation`` | ``Position`` | ``Mean Marker Error`` ...) and
``Frame, Time (Seconds), X, Y, Z, W, ...``, then one row per frame. Header rows are recognised by content,
not position (real 1.22 files leave the label cells empty). Only ``Rigid Body`` columns are read; marker,
bone and quality columns are ignored. A blank cell is lost tracking.

Rotation: 4 columns X, Y, Z, W = quaternion (any column order, by label); 3 columns X, Y, Z = Euler angles
in degrees, order from ``Rotation Type`` (``XYZ`` means R = Rx Ry Rz, i.e. scipy's intrinsic "XYZ"); without
``Rotation Type`` the exporter's default, Euler ``XYZ``. Units from ``Length Units`` or the caller; never
guessed. Motive's world is Y-up unless told otherwise; it is converted to our Z-up world by
:data:`~multilog_bpy.mocap.trajectory.C_ZUP_FROM_YUP`, world only.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FormatError, InputError
from ..fileio import atomic_write_text
from ._table import (
    LENGTH_TO_MM,
    parse_numeric_rows,
    read_text,
    resolve_units,
    split_csv_line,
)
from .trajectory import C_ZUP_FROM_YUP, Trajectory, trajectory_from_arrays

log = logging.getLogger(__name__)

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
ROTATION_TYPES = ("Quaternion",) + EULER_ORDERS
UNIT_NAMES = {"meters": "m", "meter": "m", "metres": "m", "centimeters": "cm", "centimeter": "cm",
              "centimetres": "cm", "millimeters": "mm", "millimeter": "mm", "millimetres": "mm"}
_PROPERTIES = {"rotation", "position", "mean marker error", "marker quality", "mean marker quality"}
_TYPES = {"rigid body", "rigidbody", "marker", "rigid body marker", "bone", "bone marker", "skeleton",
          "force plate", "device", "unlabeled marker"}
_LABELS = {"type": "type", "name": "name", "id": "id", "parent": "parent"}


def is_motive(text_head: str) -> bool:
    """Whether the file's first line looks like a Motive export's metadata row."""
    return text_head.lstrip().lower().startswith("format version")


def _norm(s: str) -> str:
    return " ".join(s.lower().split())


def read_motive(path: str | Path, *, units: str = "auto", up_axis: str = "auto", text: str | None = None,
                ) -> dict[str, Trajectory]:
    """Read every rigid body of a Motive CSV export.

    Args:
        path: the export.
        units: 'auto' (from ``Length Units``; an error where the file does not state them), 'mm', 'cm', 'm'.
        up_axis: 'auto' or 'y' (Motive's default: convert by C), 'z' (no conversion).
        text: the file's content if already read.

    Returns:
        body name -> Trajectory (mm, our Z-up world), in file order.
    """
    path = Path(path)
    text = read_text(path) if text is None else text
    lines = text.split("\n")
    if not lines or not is_motive(lines[0]):
        raise FormatError("not a Motive CSV export: row 1 must start with 'Format Version'", path, row=1)
    meta, meta_col = _metadata(lines[0])
    h = _header(lines, path)
    bodies = _body_columns(h, path)
    rot_type, scale, fix = _conventions(meta, meta_col, units, up_axis, path)
    data_lines = lines[h.frame_row + 1:]
    while data_lines and not data_lines[-1].strip(", "):
        data_lines.pop()
    plan, usecols = _column_plan(bodies, rot_type, meta_col, h.frame_row, path)
    labels = [f"{h.names[c]} {h.props[c]} {h.frame_cells[c]}".strip() if c >= 2 else h.frame_cells[c]
              for c in range(len(h.frame_cells))]
    arr = parse_numeric_rows(data_lines, h.frame_row + 2, len(h.frame_cells), usecols, path, labels=labels,
                             required=[1])
    t = arr[:, 0]
    if t.size > 1 and np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise FormatError(f"time {t[i]:.6f} s does not increase (previous {t[i - 1]:.6f} s)", path,
                          row=h.frame_row + 2 + i, column="2 (Time)")
    out = {}
    for name, (kind, k0, rc, _pc) in plan.items():
        out[name] = _trajectory(name, kind, arr, k0, rc, scale, fix, path, h.frame_row, labels)
    return out


def _metadata(first_line: str) -> tuple[dict, dict]:
    """The metadata row's key -> value and key -> 1-based column of its value."""
    cells = split_csv_line(first_line)
    meta, meta_col = {}, {}
    for k in range(0, len(cells) - 1, 2):
        if cells[k]:
            meta[cells[k]] = cells[k + 1]
            meta_col[cells[k]] = k + 2
    return meta, meta_col


@dataclass(frozen=True)
class _Header:
    """The header rows: the 'Frame, Time' row (0-based index and cells) and the per-column type, name, id
    and property cells; ``name_row`` is the 1-based row of the names."""

    frame_row: int
    frame_cells: list
    types: list
    names: list
    ids: list
    props: list
    name_row: int


def _classify_header_rows(lines: list[str]):
    """Scan the header rows by content: ``(frame row or None, its cells, labelled rows, unlabelled rows)``."""
    header: dict[str, tuple[int, list[str]]] = {}
    unlabelled: list[tuple[int, list[str]]] = []
    for i in range(1, min(len(lines), 64)):
        cells = split_csv_line(lines[i])
        if not any(cells):
            continue
        if _norm(cells[0]) == "frame" and len(cells) > 1 and _norm(cells[1]).startswith("time"):
            return i, cells, header, unlabelled
        label = _LABELS.get(_norm(cells[0])) or (_LABELS.get(_norm(cells[1])) if len(cells) > 1 else None)
        body_cells = {_norm(c) for c in cells[2:] if c}
        if label:
            header[label] = (i, cells)
        elif body_cells & {"rotation", "position"} and body_cells <= _PROPERTIES:
            header["property"] = (i, cells)
        elif body_cells and body_cells <= _TYPES:
            header["type"] = (i, cells)
        else:
            unlabelled.append((i, cells))
    return None, None, header, unlabelled


def _header(lines: list[str], path: Path) -> _Header:
    frame_row, frame_cells, header, unlabelled = _classify_header_rows(lines)
    if frame_row is None:
        expected = max([i for i, _ in header.values()], default=0) + 2  # after the last header row
        raise FormatError("missing header row 'Frame, Time (Seconds), ...'", path, row=expected)
    for name in ("name", "id"):
        if name not in header and unlabelled:
            header[name] = unlabelled.pop(0)
    n_cols = len(frame_cells)
    for name, shown in (("type", "Type"), ("name", "Name"), ("property", "Rotation/Position")):
        if name not in header and n_cols <= 2:  # issue 16: only Frame, Time (no solve exported): no columns
            header[name] = (frame_row, [""] * n_cols)
        if name not in header:
            raise FormatError(f"missing header row {shown!r}", path, row=frame_row + 1)
    for i, cells in header.values():
        if len(cells) != n_cols:
            raise FormatError(f"header row has {len(cells)} cells, the 'Frame' row has {n_cols}", path,
                              row=i + 1, column=min(len(cells), n_cols) + 1)
    ids = header["id"][1] if "id" in header else [""] * n_cols
    return _Header(frame_row, frame_cells, header["type"][1], header["name"][1], ids, header["property"][1],
                   header["name"][0] + 1)


def _body_columns(h: _Header, path: Path) -> dict[str, dict]:
    """Rigid body name -> {"id", "cols": (property, axis) -> column, "first": its first column}."""
    bodies: dict[str, dict] = {}
    for c in range(2, len(h.frame_cells)):
        if _norm(h.types[c]) not in ("rigid body", "rigidbody"):
            continue
        prop = _norm(h.props[c])
        if prop not in ("rotation", "position"):
            continue
        name = h.names[c]
        if not name:
            raise FormatError("rigid-body column without a name", path, row=h.name_row, column=c + 1)
        axis = h.frame_cells[c].upper()
        if axis not in ("X", "Y", "Z", "W") or (prop == "position" and axis == "W"):
            raise FormatError(f"unexpected {prop} axis label {h.frame_cells[c]!r}", path, row=h.frame_row + 1,
                              column=c + 1)
        b = bodies.setdefault(name, {"id": h.ids[c], "cols": {}, "first": c})
        if (prop, axis) in b["cols"] or b["id"] != h.ids[c]:
            raise FormatError(f"duplicated rigid-body name {name!r}", path, row=h.name_row, column=c + 1)
        b["cols"][(prop, axis)] = c
    if not bodies:
        log.warning("%s: no rigid-body columns", path)
    return bodies


def _conventions(meta: dict, meta_col: dict, units: str, up_axis: str, path: Path):
    """``(rotation type or None, mm per file unit, T_world_fix or None)`` from the metadata and options."""
    rot_type = meta.get("Rotation Type")
    if rot_type is None:
        log.info("%s: no 'Rotation Type' in the metadata; using the exporter's default (Euler XYZ, deg) "
                 "for 3-column rotations", path)
    else:
        match = [r for r in ROTATION_TYPES if r.lower() == rot_type.strip().lower()]
        if not match:
            raise FormatError(f"unknown Rotation Type {rot_type!r} (expected one of "
                              f"{', '.join(ROTATION_TYPES)})", path, row=1, column=meta_col["Rotation Type"])
        rot_type = match[0]
    file_units = None
    if "Length Units" in meta:
        file_units = UNIT_NAMES.get(_norm(meta["Length Units"]))
        if file_units is None:
            raise FormatError(f"unknown Length Units {meta['Length Units']!r}", path, row=1,
                              column=meta_col["Length Units"])
    scale = LENGTH_TO_MM[resolve_units(file_units, units, path)]
    if up_axis not in ("auto", "y", "z"):
        raise InputError(f"unknown up axis {up_axis!r} (use y or z)", path)
    fix = C_ZUP_FROM_YUP if up_axis in ("auto", "y") else None
    space = meta.get("Coordinate Space", "Global")
    if _norm(space) != "global":
        log.warning("%s: Coordinate Space is %r, not Global; poses are read as given", path, space)
    return rot_type, scale, fix


def _rotation_columns(name: str, b: dict, rot_type, meta_col: dict, frame_row: int, path: Path):
    """``(rotation kind, rotation columns)`` of one body: 'Quaternion' (X, Y, Z, W) or an Euler order."""
    cols = b["cols"]
    rot_axes = sorted(a for p, a in cols if p == "rotation")
    if rot_axes == ["W", "X", "Y", "Z"]:
        if rot_type not in (None, "Quaternion"):
            raise FormatError(f"rigid body {name!r} has 4 rotation columns but Rotation Type is "
                              f"{rot_type!r}", path, row=1, column=meta_col.get("Rotation Type"))
        return "Quaternion", [cols[("rotation", a)] for a in "XYZW"]
    if rot_axes == ["X", "Y", "Z"]:
        kind = rot_type or "XYZ"
        if kind == "Quaternion":
            raise FormatError(f"rigid body {name!r} has 3 rotation columns but Rotation Type is "
                              "Quaternion", path, row=1, column=meta_col.get("Rotation Type"))
        return kind, [cols[("rotation", a)] for a in "XYZ"]
    raise FormatError(f"rigid body {name!r}: rotation columns {rot_axes} are neither X, Y, Z, W "
                      "(quaternion) nor X, Y, Z (Euler)", path, row=frame_row + 1, column=b["first"] + 1)


def _column_plan(bodies: dict, rot_type, meta_col: dict, frame_row: int, path: Path):
    """Body -> (rotation kind, first column in the parsed array, rotation columns, position columns), and
    the file columns to parse (time first)."""
    usecols = [1]
    plan = {}
    for name, b in bodies.items():
        if sorted(a for p, a in b["cols"] if p == "position") != ["X", "Y", "Z"]:
            raise FormatError(f"rigid body {name!r} needs Position X, Y, Z", path, row=frame_row + 1,
                              column=b["first"] + 1)
        kind, rc = _rotation_columns(name, b, rot_type, meta_col, frame_row, path)
        pc = [b["cols"][("position", a)] for a in "XYZ"]
        plan[name] = (kind, len(usecols), rc, pc)
        usecols.extend(rc + pc)
    return plan, usecols


def _trajectory(name: str, kind: str, arr: np.ndarray, k0: int, rc: list, scale: float, fix, path: Path,
                frame_row: int, labels: list) -> Trajectory:
    """One body's Trajectory from its parsed columns ``arr[:, k0:]`` (rotation, then position)."""
    t = arr[:, 0]
    nr = len(rc)
    rot = arr[:, k0:k0 + nr]
    pos = arr[:, k0 + nr:k0 + nr + 3] * scale
    valid = np.all(np.isfinite(rot), axis=1) & np.all(np.isfinite(pos), axis=1)
    partial = ~valid & np.any(np.isfinite(np.hstack([rot, pos])), axis=1)
    if partial.any():
        log.warning("%s: body %r: %d row(s) with some blank cells treated as lost tracking", path, name,
                    int(partial.sum()))
    if kind == "Quaternion":
        q = rot
        norm = np.linalg.norm(np.where(valid[:, None], q, 1.0), axis=1)
        bad = valid & (norm < 1e-9)
        if bad.any():
            i = int(np.argmax(bad))
            raise FormatError(f"zero-norm quaternion of rigid body {name!r}", path, row=frame_row + 2 + i,
                              column=f"{rc[0] + 1} ({labels[rc[0]]})")
    else:
        q = np.full((t.size, 4), np.nan)
        if valid.any():
            # Columns are X, Y, Z; the Rotation Type names the order of the elementary rotations.
            order = ["XYZ".index(a) for a in kind]
            q[valid] = Rotation.from_euler(kind, rot[valid][:, order], degrees=True).as_quat()
    traj = trajectory_from_arrays(name, t, q, pos, valid, source=str(path), T_world_fix=fix)
    n_lost = int((~valid).sum())
    if n_lost:
        log.info("%s: body %r: %d of %d frames without tracking (invalid)", path, name, n_lost, t.size)
    return traj


def write_motive_csv(path: str | Path, trajectories: dict[str, Trajectory], *, up_axis: str = "y",
                     units: str = "m", rotation: str = "quaternion", capture_rate_hz: float | None = None,
                     export_rate_hz: float | None = None, take_name: str = "take",
                     significant_digits: int = 12) -> None:
    """Write trajectories (our Z-up world, mm) as a Motive 1.23-style CSV export, atomically.

    All trajectories must share one time base (``t_mocap_s`` equal). ``up_axis='y'`` writes a Y-up file
    (world converted by C^-1, Motive's default), 'z' writes the world as is. ``units``: 'm', 'cm' or 'mm'
    (stated in ``Length Units``). ``rotation``: 'quaternion' or an Euler order ('XYZ', ...; degrees, R = Rx
    Ry Rz for 'XYZ'). Invalid samples become blank cells. Rates default to the median sample rate.
    Values carry ``significant_digits`` (12: below 1e-6 mm for a room; Motive itself writes about 7).
    """
    path = Path(path)
    if not trajectories:
        raise InputError("no trajectories to write", path)
    names = list(trajectories)
    t = trajectories[names[0]].t_mocap_s
    for n in names[1:]:
        tn = trajectories[n].t_mocap_s
        if tn.shape != t.shape or np.any(tn != t):
            raise InputError(f"trajectory {n!r} does not share the time base of {names[0]!r}", path)
    for n in names:
        if "," in n or '"' in n:
            raise InputError(f"body name {n!r} must not contain commas or quotes", path)
    if units not in LENGTH_TO_MM:
        raise InputError(f"unknown length unit {units!r} (use m, cm or mm)", path)
    unit_name = {"m": "Meters", "cm": "Centimeters", "mm": "Millimeters"}[units]
    rot_type = "Quaternion" if rotation.lower() == "quaternion" else rotation.upper()
    if rot_type not in ROTATION_TYPES:
        raise InputError(f"unknown rotation {rotation!r} (quaternion or one of {', '.join(EULER_ORDERS)})",
                         path)
    if up_axis not in ("y", "z"):
        raise InputError(f"unknown up axis {up_axis!r} (use y or z)", path)
    rate = 1.0 / float(np.median(np.diff(t))) if t.size > 1 else 0.0
    capture = rate if capture_rate_hz is None else float(capture_rate_hz)
    export = capture if export_rate_hz is None else float(export_rate_hz)
    scale = 1.0 / LENGTH_TO_MM[units]
    C_inv = C_ZUP_FROM_YUP.T

    n_rot = 4 if rot_type == "Quaternion" else 3
    rot_axes = ["X", "Y", "Z", "W"][:n_rot]
    meta = ["Format Version", "1.23", "Take Name", take_name, "Capture Frame Rate", f"{capture:.6f}",
            "Export Frame Rate", f"{export:.6f}", "Capture Start Time", "2000-01-01 12.00.00.000 PM",
            "Total Frames in Take", str(t.size), "Total Exported Frames", str(t.size),
            "Rotation Type", rot_type, "Length Units", unit_name, "Coordinate Space", "Global"]
    n_cols = 2 + len(names) * (n_rot + 3)
    type_row, name_row, id_row, prop_row, axis_row = [""], [""], [""], ["", ""], ["Frame", "Time (Seconds)"]
    type_row.append("Type")
    name_row.append("Name")
    id_row.append("ID")
    blocks = []
    for k, n in enumerate(names, 1):
        type_row += ["Rigid Body"] * (n_rot + 3)
        name_row += [n] * (n_rot + 3)
        id_row += [str(k)] * (n_rot + 3)
        prop_row += ["Rotation"] * n_rot + ["Position"] * 3
        axis_row += rot_axes + ["X", "Y", "Z"]
        tr = trajectories[n]
        T = tr.T_mocap_marker
        if up_axis == "y":
            T = C_inv @ T
        block = np.full((t.size, n_rot + 3), np.nan)
        v = tr.valid
        if v.any():
            R = Rotation.from_matrix(T[v, :3, :3])
            if n_rot == 4:
                block[v, :4] = R.as_quat()
            else:  # angles in sequence order -> the X, Y, Z columns
                e = R.as_euler(rot_type, degrees=True)
                xyz = np.empty_like(e)
                xyz[:, ["XYZ".index(a) for a in rot_type]] = e
                block[v, :3] = xyz
            block[v, n_rot:] = T[v, :3, 3] * scale
        blocks.append(block)
    meta += [""] * max(0, n_cols - len(meta))
    header = [",".join(meta), ",".join([""] * max(n_cols, len(meta)))]
    header += [",".join(r) for r in (type_row, name_row, id_row, prop_row, axis_row)]
    values = np.hstack(blocks) if blocks else np.zeros((t.size, 0))
    fmt = ",".join(["%d", "%.10f"] + [f"%.{int(significant_digits)}g"] * values.shape[1])
    body = [fmt % ((i, t[i]) + tuple(values[i])) for i in range(t.size)]
    text = "\n".join(header + [line.replace("nan", "") for line in body]) + "\n"
    atomic_write_text(path, text)
