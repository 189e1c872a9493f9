"""Labelled marker positions, and rigid bodies fitted from sets of named markers (issue 16).

An export may carry markers only (a Vicon Nexus ``Trajectories`` section, Motive ``Marker`` columns): no
rigid-body solve. :func:`read_markers` reads every marker's position per frame (mm, our Z-up world, NaN
where unseen); :func:`fit_marker_body` fits one rigid body from a set of named markers in every frame where
at least three of them are seen (least squares, Kabsch), with the RMS fit residual as the frame's quality.

The body's frame (its *marker frame*, what ``T_marker_model`` refers to): origin at the centroid of the
markers' layout, axes parallel to the mocap world's at the first frame where every marker of the set is
seen. The layout is the mean over all such frames of the markers aligned to that first one (so one noisy
frame does not fix it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FormatError, InputError
from ._table import LENGTH_TO_MM, parse_numeric_rows, read_text, resolve_units, split_csv_line
from .trajectory import C_ZUP_FROM_YUP, Trajectory

MIN_MARKERS = 3
"""A frame needs this many markers of the set seen to fix a pose."""

MIN_SPREAD_MM = 1.0
"""The seen markers must span a plane: second singular value of their centred layout (mm) above this."""


@dataclass(frozen=True, eq=False)
class MarkerTable:
    """Marker positions of one export.

    Attributes:
        t_mocap_s: (N,) s. names: M marker names as the export spells them (Vicon ``Subject:Marker``).
        xyz_mm: (N, M, 3) float64 mm in our Z-up world, NaN where the marker is not seen.
        rate_hz: the export's frame rate. source: the file.
    """

    t_mocap_s: np.ndarray
    names: tuple[str, ...]
    xyz_mm: np.ndarray
    rate_hz: float
    source: str = ""

    def seen(self) -> np.ndarray:
        """(N, M) bool: where each marker is seen."""
        return np.isfinite(self.xyz_mm).all(axis=2)


@dataclass(frozen=True, eq=False)
class MarkerBodyFit:
    """A rigid body fitted from named markers.

    Attributes:
        trajectory: the body's marker frame per frame (invalid where < 3 markers seen or they are collinear).
        rms_mm: (N,) RMS distance (mm) between the seen markers and the fitted layout; NaN where invalid.
        n_seen: (N,) markers of the set seen per frame.
        layout_mm: (K, 3) the markers in the body frame (mm), in the order of ``markers``.
        markers: the set's marker names.
    """

    trajectory: Trajectory
    rms_mm: np.ndarray
    n_seen: np.ndarray
    layout_mm: np.ndarray
    markers: tuple[str, ...]


def read_markers(path: str | Path, *, units: str = "auto", up_axis: str = "auto",
                 text: str | None = None) -> MarkerTable:
    """Every labelled marker of a Vicon Nexus (``Trajectories`` section) or Motive (``Marker`` columns)
    CSV export. Units and up axis as for :func:`~multilog_bpy.mocap.read_mocap` (never guessed)."""
    from .detect import detect_format

    path = Path(path)
    text = read_text(path) if text is None else text
    fmt = detect_format(text, path)
    if fmt == "vicon":
        return _vicon_markers(path, text, units, up_axis)
    if fmt == "motive":
        return _motive_markers(path, text, units, up_axis)
    raise InputError(f"a {fmt} file holds no markers (only Motive and Vicon exports do)", path)


def _world_fix(up_axis: str, default_y: bool, path: Path):
    if up_axis not in ("auto", "y", "z"):
        raise InputError(f"unknown up axis {up_axis!r} (use y or z)", path)
    return C_ZUP_FROM_YUP if up_axis == "y" or (up_axis == "auto" and default_y) else None


def _table(path, t, names, xyz, rate, fix) -> MarkerTable:
    if fix is not None:
        xyz = xyz @ fix[:3, :3].T
    return MarkerTable(np.asarray(t, np.float64), tuple(names), xyz, float(rate), str(path))


def _vicon_markers(path: Path, text: str, units: str, up_axis: str) -> MarkerTable:
    from .vicon import _column_groups, _section_rate, sections

    for start, block in sections(text.split("\n")):
        if split_csv_line(block[0])[0].lower() != "trajectories":
            continue
        h = next((k for k, line in enumerate(block)
                  if [c.lower() for c in split_csv_line(line)[:2]] == ["frame", "sub frame"]), None)
        if h is None or h < 2:
            raise FormatError("Trajectories section without 'Frame, Sub Frame' header", path, row=start + 1)
        header = split_csv_line(block[h])
        groups = _column_groups(header, split_csv_line(block[h - 1]), path, start + h)
        rate = _section_rate(block[:h - 1])
        if not rate or rate <= 0:
            raise FormatError("missing frame rate in the Trajectories section", path, row=start + 2)
        data = h + 1
        unit_cells = split_csv_line(block[data]) if data < len(block) else []
        file_units = {c.lower() for c in unit_cells[2:] if c} or None
        if file_units is not None:
            data += 1
            if len(file_units) > 1 or not file_units <= set(LENGTH_TO_MM):
                raise FormatError(f"unsupported marker units {sorted(file_units)}", path, row=start + h + 2)
        unit = resolve_units(next(iter(file_units)) if file_units else None, units, path)
        cols = []
        for label, c0, gcols in groups:
            axes = [header[c].upper() for c in gcols if header[c]]
            if axes != ["X", "Y", "Z"]:
                raise FormatError(f"marker {label!r}: columns {axes} are not X, Y, Z", path, row=start + h + 1,
                                  column=c0 + 1)
            cols.extend(gcols[:3])
        arr = parse_numeric_rows(block[data:], start + data + 1, len(header), [0] + cols, path,
                                 labels=header, required=[0])
        xyz = arr[:, 1:].reshape(len(arr), len(groups), 3) * LENGTH_TO_MM[unit]
        return _table(path, (arr[:, 0] - 1.0) / rate, [g[0] for g in groups], xyz, rate,
                      _world_fix(up_axis, False, path))
    raise InputError("no Trajectories (marker) section in the Vicon export", path)


def _motive_markers(path: Path, text: str, units: str, up_axis: str) -> MarkerTable:
    from .motive import _conventions, _header, _metadata, _norm

    lines = text.split("\n")
    meta, meta_col = _metadata(lines[0])
    h = _header(lines, path)
    _, scale, fix = _conventions(meta, meta_col, units, up_axis, path)
    names: list[str] = []
    cols: list[int] = []
    for c in range(2, len(h.frame_cells)):
        if "marker" in _norm(h.types[c]) and _norm(h.props[c]) == "position" and h.frame_cells[c].upper() == "X":
            if [h.frame_cells[c + k].upper() for k in range(3)] != ["X", "Y", "Z"]:
                raise FormatError(f"marker {h.names[c]!r}: Position needs X, Y, Z", path, row=h.frame_row + 1,
                                  column=c + 1)
            names.append(h.names[c])
            cols.extend([c, c + 1, c + 2])
    data_lines = [ln for ln in lines[h.frame_row + 1:]]
    while data_lines and not data_lines[-1].strip(", "):
        data_lines.pop()
    arr = parse_numeric_rows(data_lines, h.frame_row + 2, len(h.frame_cells), [1] + cols, path,
                             labels=h.frame_cells, required=[1])
    rate = float(meta.get("Export Frame Rate", meta.get("Capture Frame Rate", "0")) or 0)
    xyz = arr[:, 1:].reshape(len(arr), len(names), 3) * scale
    return _table(path, arr[:, 0], names, xyz, rate, fix)


def kabsch(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(4, 4) T minimising sum |T P_i - Q_i|^2 over rotations + translations (P, Q: (K, 3), K >= 3)."""
    cp, cq = P.mean(axis=0), Q.mean(axis=0)
    U, _, Vt = np.linalg.svd((P - cp).T @ (Q - cq))
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cq - R @ cp
    return T


def fit_marker_body(table: MarkerTable, body: str, markers: list[str] | tuple[str, ...]) -> MarkerBodyFit:
    """Fit body ``body`` from the named ``markers`` of ``table`` in every frame (see the module doc).

    Raises InputError naming the file when a marker is not in the export, fewer than 3 are named, or no
    frame sees all of them (the layout needs one)."""
    markers = tuple(markers)
    where = f"marker body {body!r}"
    if len(markers) < MIN_MARKERS or len(set(markers)) != len(markers):
        raise InputError(f"{where}: needs >= {MIN_MARKERS} distinct markers, got {list(markers)}", table.source)
    missing = [m for m in markers if m not in table.names]
    if missing:
        more = ", ..." if len(table.names) > 8 else ""
        raise InputError(f"{where}: marker(s) {', '.join(missing)} not in the export "
                         f"({len(table.names)} markers: {', '.join(table.names[:8])}{more})", table.source)
    X = table.xyz_mm[:, [table.names.index(m) for m in markers]]  # (N, K, 3)
    seen = np.isfinite(X).all(axis=2)
    full = np.flatnonzero(seen.all(axis=1))
    if full.size == 0:
        raise InputError(f"{where}: no frame sees all {len(markers)} markers (the layout needs one)",
                         table.source)
    ref = X[full[0]] - X[full[0]].mean(axis=0)
    aligned = [_apply(np.linalg.inv(kabsch(ref, X[i])), X[i]) for i in full]
    layout = np.mean(aligned, axis=0)
    layout -= layout.mean(axis=0)
    n = len(table.t_mocap_s)
    T = np.full((n, 4, 4), np.nan)
    rms = np.full(n, np.nan)
    n_seen = seen.sum(axis=1)
    for i in np.flatnonzero(n_seen >= MIN_MARKERS):
        s = seen[i]
        P = layout[s]
        if np.linalg.svd(P - P.mean(axis=0), compute_uv=False)[1] <= MIN_SPREAD_MM:
            continue  # collinear: the rotation about their line is free
        T[i] = kabsch(P, X[i, s])
        rms[i] = float(np.sqrt(np.mean(np.sum((_apply(T[i], P) - X[i, s]) ** 2, axis=1))))
    valid = np.isfinite(rms)
    traj = Trajectory(body=body, t_mocap_s=table.t_mocap_s, T_mocap_marker=T, valid=valid, source=table.source)
    return MarkerBodyFit(traj, rms, n_seen, layout, markers)


def _apply(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ T[:3, :3].T + T[:3, 3]
