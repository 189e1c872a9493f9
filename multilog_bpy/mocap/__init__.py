"""Mocap import and time synchronisation.

Readers (Motive CSV, Vicon CSV, TUM) give one :class:`Trajectory` per rigid body in our Z-up world, mm;
:meth:`Trajectory.sample` gives poses at any ``t_mocap_s``; :mod:`.sync` maps camera clocks and groups images
into snaps. See docs/mocap.md.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._table import read_text
from .detect import FORMATS, detect_format
from .motive import read_motive, write_motive_csv
from .trajectory import C_ZUP_FROM_YUP, DEFAULT_MAX_GAP_S, PoseSamples, Trajectory, trajectory_from_arrays
from .tum import read_tum, write_tum
from .vicon import read_vicon

__all__ = ["Trajectory", "PoseSamples", "read_mocap", "load_session_trajectories", "write_motive_csv",
           "write_tum", "detect_format", "trajectory_from_arrays", "C_ZUP_FROM_YUP", "DEFAULT_MAX_GAP_S"]

log = logging.getLogger(__name__)


def read_mocap(path, *, format: str = "auto", units: str = "auto", up_axis: str = "auto",
               body: str | None = None) -> dict[str, Trajectory]:
    """Read a mocap export into body name -> :class:`Trajectory` (mm, our Z-up world).

    Args:
        path: the export file.
        format: 'auto' (detect from content), 'motive', 'vicon' or 'tum'.
        units: 'auto' (the file's stated units; an error where it states none: never guessed), 'mm', 'cm',
            'm'. TUM files are metres by definition.
        up_axis: 'auto' (Motive: Y-up, Vicon/TUM: Z-up), 'y' (convert by C: p_zup = (x, -z, y)), 'z'.
        body: for TUM, the body name (default: file stem); for the others, keep only this body (an error if
            the file lacks it).
    """
    path = Path(path)
    return _read_text(path, read_text(path), format, units, up_axis, body)


def _read_text(path: Path, text: str, format: str, units: str, up_axis: str, body: str | None):
    fmt = detect_format(text, path) if format == "auto" else format
    if fmt not in FORMATS:
        raise InputError(f"unknown mocap format {format!r} (use auto, {', '.join(FORMATS)})", path)
    if fmt == "motive":
        out = read_motive(path, units=units, up_axis=up_axis, text=text)
    elif fmt == "vicon":
        out = read_vicon(path, units=units, up_axis=up_axis, text=text)
    else:
        return read_tum(path, body=body, units=units, up_axis=up_axis, text=text)
    if body is not None:
        if body not in out:
            raise InputError(f"no rigid body {body!r} (bodies: {', '.join(out) or 'none'})", path)
        out = {body: out[body]}
    return out


def load_session_trajectories(session) -> dict[str, Trajectory]:
    """Read every file of ``session.mocap`` with its format/units/up_axis settings into one dict.

    TUM files take their body names from ``session.mocap.tum_bodies`` (in file order; default the stem).
    A body present in two files raises InputError naming the second file.

    The last result is kept in memory by the files' (path, mtime, size) and the settings: the commands of one
    process (the demo's session check, two calibrations, tune, annotate, scene: a 620 s take is seconds of
    parsing each) read the export once. Its arrays are read-only: change a copy.
    """
    src = session.mocap
    try:
        key = (tuple((str(Path(f).resolve()), Path(f).stat().st_mtime_ns, Path(f).stat().st_size) for f in src.files),
               src.format, src.units, src.up_axis, tuple(src.tum_bodies), repr(src.marker_bodies))
    except OSError:
        key = None
    if key is not None and key in _LOADED:
        return dict(_LOADED[key])
    out = _load_session_trajectories(src)
    if key is not None:
        for tr in out.values():
            for a in (tr.t_mocap_s, tr.T_mocap_marker, tr.valid):
                a.setflags(write=False)
        _LOADED.clear()      # one take in memory
        _LOADED[key] = out
    return dict(out)


_LOADED: dict = {}


def _load_session_trajectories(src) -> dict[str, Trajectory]:
    out: dict[str, Trajectory] = {}
    for i, f in enumerate(src.files):
        body = src.tum_bodies[i] if i < len(src.tum_bodies) else None
        text = read_text(f)
        fmt = detect_format(text, f) if src.format == "auto" else src.format
        got = _read_text(Path(f), text, fmt, src.units, src.up_axis, body if fmt == "tum" else None)
        for name, traj in got.items():
            if name in out:
                raise InputError(f"mocap body {name!r} also in {out[name].source}", f)
            out[name] = traj
    for name, traj in _marker_bodies(src, out).items():
        out[name] = traj
    if not out:
        raise InputError("no rigid body in the mocap export(s) (markers only? name the markers of each body "
                         "in session.toml: [mocap] marker_bodies = { name = [\"marker\", ...] })", src.files[0])
    return out


def _marker_bodies(src, have: dict) -> dict[str, Trajectory]:
    """The session's marker-set bodies (``mocap.marker_bodies``), fitted from the first Motive/Vicon file
    holding all their markers (issue 16; :mod:`.markers`)."""
    from .markers import fit_marker_body, read_markers

    if not src.marker_bodies:
        return {}
    tables = [read_markers(f, units=src.units, up_axis=src.up_axis) for f in src.files
              if detect_format(read_text(f), f) in ("motive", "vicon")]
    out = {}
    for body, markers in src.marker_bodies:
        if body in have:
            raise InputError(f"marker body {body!r} is also a rigid body of {have[body].source}", src.files[0])
        table = next((t for t in tables if set(markers) <= set(t.names)), None)
        if table is None:
            missing = sorted(set(markers) - set().union(*(t.names for t in tables))) if tables else list(markers)
            raise InputError(f"marker body {body!r}: marker(s) {', '.join(missing) or '(split over files)'} "
                             "in no mocap file", src.files[0])
        fit = fit_marker_body(table, body, markers)
        log.info("%s: marker body %r from %d markers: %d of %d frames fitted, median residual %.2f mm",
                 table.source, body, len(markers), fit.trajectory.n_valid, len(fit.trajectory),
                 float(np.nanmedian(fit.rms_mm)) if fit.trajectory.n_valid else float("nan"))
        out[body] = fit.trajectory
    return out
