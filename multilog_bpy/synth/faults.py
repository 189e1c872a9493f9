"""Fault injection: a copy of a session whose mocap or clocks are wrong in known ways (issue 14's QA goals).

The faults a QA must catch, each applied to the copy only (the source session is never written):

* ``offset``: a body's poses off by ``offset_mm`` along the marker frame's x and ``offset_deg`` about its z
  during ``[t_start_s, t_end_s]`` (a re-fitted rigid body for a few seconds);
* ``flip``: a body turned 180 deg about its marker frame's z during ``[t_start_s, t_end_s]`` (a marker swap);
* ``marker_frame``: a body's marker frame shifted by ``offset_mm`` along its x for the whole take (the rigid
  body re-defined in Motive after ``T_marker_model`` was measured);
* ``clock``: a camera's frame time stamps (``timestamps.csv``, frames only) late by ``clock_s``.

Pose faults right-multiply the marker pose, ``T_mocap_marker' = T_mocap_marker @ E``. :func:`write_faulty_session`
writes the copy (images linked, not copied; the mocap rewritten as a Motive CSV in mm) and ``faults.json``, the
injected faults, beside its ``session.toml``: what a benchmark compares the QA's flags with.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_write_text
from ..transforms import T_from_euler

FAULT_KINDS = ("offset", "flip", "marker_frame", "clock")


@dataclass(frozen=True)
class Fault:
    """One injected fault (see the module docstring); ``target`` is a mocap body, or a camera for ``clock``.
    ``t_start_s``/``t_end_s`` (mocap clock) bound ``offset`` and ``flip``; the others last the whole take."""

    kind: str
    target: str
    t_start_s: float = -np.inf
    t_end_s: float = np.inf
    offset_mm: float = 0.0
    offset_deg: float = 0.0
    clock_s: float = 0.0

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise InputError(f"fault kind {self.kind!r} is not one of {', '.join(FAULT_KINDS)}")

    def E(self) -> np.ndarray:
        """(4, 4) the error in the marker frame (mm, deg): ``reported = true @ E``; identity for ``clock``."""
        if self.kind == "flip":
            return T_from_euler("xyz", [0.0, 0.0, 180.0], [0.0, 0.0, 0.0])
        if self.kind in ("offset", "marker_frame"):
            return T_from_euler("xyz", [0.0, 0.0, self.offset_deg], [self.offset_mm, 0.0, 0.0])
        return np.eye(4)

    def covers(self, t_mocap_s) -> np.ndarray:
        """(M,) bool: the mocap instants the fault changes (bounds included)."""
        t = np.atleast_1d(np.asarray(t_mocap_s, np.float64))
        return (t >= self.t_start_s) & (t <= self.t_end_s)


def apply_pose_faults(trajectories: dict, faults: list[Fault]) -> dict:
    """body -> Trajectory with the pose faults (``offset``, ``flip``, ``marker_frame``) applied; the others
    as given (the same objects). A fault naming a body that is not there is an InputError."""
    out = dict(trajectories)
    for f in faults:
        if f.kind == "clock":
            continue
        if f.target not in out:
            raise InputError(f"fault {f.kind!r}: no mocap body {f.target!r} (bodies: {', '.join(sorted(out))})")
        tr = out[f.target]
        T = tr.T_mocap_marker.copy()
        m = f.covers(tr.t_mocap_s) & tr.valid
        T[m] = T[m] @ f.E()
        out[f.target] = replace(tr, T_mocap_marker=T)
    return out


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.symlink(src, dst, target_is_directory=src.is_dir())
    except OSError:
        (shutil.copytree if src.is_dir() else shutil.copy2)(src, dst)


def write_faulty_session(src: str | Path, dst: str | Path, faults: list[Fault]) -> Path:
    """Copy the session at ``src`` to ``dst`` (a new folder) with ``faults`` injected; returns ``dst``.

    Image folders, meshes and everything else are linked (copied where links fail); ``session.toml`` is
    rewritten to read ``mocap/take.csv`` (Motive, mm, Z-up: every body of the source export, faults applied)
    with the source's other keys; a camera with a ``clock`` fault gets its frames' ``t_cam_s`` increased by
    ``clock_s``. ``faults.json`` lists the faults.
    """
    import tomllib

    from ..mocap import load_session_trajectories, write_motive_csv
    from ..session import load_session

    src, dst = Path(src), Path(dst)
    session = load_session(src)
    if dst.exists():
        raise InputError("the faulty copy's folder exists already", dst)
    trajs = apply_pose_faults(load_session_trajectories(session), faults)
    dst.mkdir(parents=True)
    for p in sorted(session.root.iterdir()):
        if p.name not in ("session.toml", "cameras", "mocap"):
            _link_or_copy(p, dst / p.name)
    clock = {f.target: f.clock_s for f in faults if f.kind == "clock"}
    for cam in session.cameras:
        cdir, out = session.camera_dir(cam.name), dst / "cameras" / cam.name
        out.mkdir(parents=True)
        for p in sorted(cdir.iterdir()):
            if p.name != "timestamps.csv":
                _link_or_copy(p, out / p.name)
        lines = (cdir / "timestamps.csv").read_text(encoding="utf-8").splitlines()
        if cam.name in clock:
            for i, line in enumerate(lines[1:], 1):
                rel, _, t = line.partition(",")
                if rel.strip().startswith("frames/"):
                    lines[i] = f"{rel},{float(t) + clock[cam.name]:.9f}"
        atomic_write_text(out / "timestamps.csv", "\n".join(lines) + "\n")
    (dst / "mocap").mkdir()
    first = next(iter(trajs.values()))
    write_motive_csv(dst / "mocap" / "take.csv", {b: tr for b, tr in trajs.items()
                                                  if np.array_equal(tr.t_mocap_s, first.t_mocap_s)},
                     up_axis="z", units="mm")
    with open(session.root / "session.toml", "rb") as fh:
        data = tomllib.load(fh)
    text = (session.root / "session.toml").read_text(encoding="utf-8")
    mocap_keys = {"files": '["mocap/take.csv"]', "format": '"motive"', "up_axis": '"z"', "units": '"mm"'}
    head, sep, rest = text.partition("[mocap]")
    body, nxt, tail = rest.partition("\n[")
    kept = [ln for ln in body.splitlines() if ln.split("=")[0].strip() not in (*mocap_keys, "file", "bodies")]
    new_body = "\n".join([""] + [f"{k} = {v}" for k, v in mocap_keys.items()] + [ln for ln in kept if ln.strip()])
    if not sep or "marker_bodies" in data.get("mocap", {}):
        raise InputError("cannot rewrite the [mocap] table (none, or marker bodies)", session.root / "session.toml")
    atomic_write_text(dst / "session.toml", head + sep + new_body + "\n" + nxt + tail)
    atomic_write_text(dst / "faults.json", json.dumps([{k: (None if isinstance(v, float) and not np.isfinite(v)
                                                            else v) for k, v in asdict(f).items()}
                                                       for f in faults], indent=1, sort_keys=True) + "\n")
    return dst


def read_faults(path: str | Path) -> list[Fault]:
    """The faults of a ``faults.json`` written by :func:`write_faulty_session`."""
    out = []
    for d in json.loads(Path(path).read_text(encoding="utf-8")):
        d = {**d, "t_start_s": -np.inf if d["t_start_s"] is None else d["t_start_s"],
             "t_end_s": np.inf if d["t_end_s"] is None else d["t_end_s"]}
        out.append(Fault(**d))
    return out
