"""A synthetic session written as a "raw export" (issue 16): what acquisition software leaves, for
``multilog session init`` to turn back into a session.

From a session folder (a studio's output) it writes, with no ``session.toml`` and no ``timestamps.csv``
of ours:

- ``mocap/``: the session's mocap export (Motive CSV, Y up, metres), each object body's pose written at its
  model's origin (``T_mocap_marker @ T_marker_model``: the rigid body's pivot set on the CAD model's origin
  in the acquisition software, as a user does so that no marker offset must be measured by hand); the board
  body as it is (calibrate finds its offset). ``pivots_at_models=False``: the export copied as it is;
- ``meshes/<model>.ply``: one mesh per model, named like its bodies (``pallet_1`` -> ``pallet.ply``), the
  first model (lowest obj_id) in metres as CAD tools write, the others in mm;
- ``cameras/<name>/``: for a video camera, ``frames/<name>.mp4`` (H.264, presentation times on the camera
  clock less ``t0``, the camera's first frame time rounded down to the second) with its ``board/`` and
  ``intrinsics/`` photos as JPEGs listed with the same clock in ``board/times.csv`` (``filename,time``);
  for the others, every image as a JPEG named with its epoch time (``<name>_<EPOCH + t_cam_s>.jpg``;
  ``<name>_<t_cam_s>.jpg`` when the camera's clock already counts epoch seconds); for a hardware-triggered
  camera (images with ``mocap_frame``) the JPEGs of each folder are listed in its ``times.csv``
  (``filename,time,mocap_frame``: the frame number, and the epoch time where the image has one).

:func:`raw_export` returns, per camera, the constant by which the export's times differ from the
session's (``t_export = t_cam_s + shift``), what a test compares against.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import cv2
import numpy as np

from ..fileio import atomic_write_text
from ..imageio import read_camera_image
from ..mesh import read_ply, write_ply
from ..session import load_session
from ..sessioninit.naming import model_key
from ..videoio import write_video

EPOCH_S = 1_700_000_000.0
EPOCH_MIN_S = 1_000_000_000.0
"""Camera times from here on are taken as epoch seconds already (no EPOCH_S added to them)."""
JPEG_QUALITY = 95


def raw_export(session_dir: str | Path, out_dir: str | Path, *, video_cameras: tuple[str, ...] = (),
               pivots_at_models: bool = True) -> dict:
    """Write ``session_dir`` as a raw export into ``out_dir`` (new); see the module doc. Returns
    ``{camera: shift_s}``. ``pivots_at_models=False`` copies the mocap export as it is (object bodies at
    their marker frames: session init's identity ``T_marker_model`` is then wrong by the session's)."""
    s = load_session(session_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=False)
    (out / "mocap").mkdir()
    if pivots_at_models:
        _mocap_at_model_pivots(s, out / "mocap")
    else:
        for f in s.mocap.files:
            shutil.copy2(f, out / "mocap" / f.name)
    _meshes(s, out / "meshes")
    shifts = {}
    for cam in s.cameras:
        recs = s.images(cam.name)
        cdir = out / "cameras" / cam.name
        if cam.name in video_cameras:
            frames = [r for r in recs if r.kind == "frames"]
            t0 = math.floor(min(r.t_cam_s for r in frames))
            write_video(cdir / "frames" / f"{cam.name}.mp4", [read_camera_image(s.root / r.path) for r in frames],
                        [r.t_cam_s - t0 for r in frames])
            for kind in ("board", "intrinsics"):
                rows = ["filename,time"]
                for k, r in enumerate(x for x in recs if x.kind == kind):
                    name = f"{kind}_{k:04d}.jpg"
                    _jpeg(s.root / r.path, cdir / kind / name)
                    rows.append(f"{name},{r.t_cam_s - t0:.6f}")
                if len(rows) > 1:
                    atomic_write_text(cdir / kind / "times.csv", "\n".join(rows) + "\n")
            shifts[cam.name] = -float(t0)
        elif any(r.mocap_frame is not None for r in recs):
            # hardware-triggered (issue 13): the acquisition software logs each image's mocap frame number
            # (and a time where the camera stamped one), one times.csv per folder
            shifts[cam.name] = shift = _epoch_shift([r.t_cam_s for r in recs])
            for kind in ("board", "intrinsics", "frames"):
                rows = ["filename,time,mocap_frame"]
                for k, r in enumerate(x for x in recs if x.kind == kind):
                    name = f"{kind}_{k:04d}.jpg"
                    _jpeg(s.root / r.path, cdir / kind / name)
                    t = f"{shift + r.t_cam_s:.6f}" if math.isfinite(r.t_cam_s) else ""
                    rows.append(f"{name},{t},{'' if r.mocap_frame is None else r.mocap_frame}")
                if len(rows) > 1:
                    atomic_write_text(cdir / kind / "times.csv", "\n".join(rows) + "\n")
        else:
            # a clock that already counts epoch seconds (a studio's clock_origin_s) keeps its times
            shift = _epoch_shift([r.t_cam_s for r in recs])
            for r in recs:
                _jpeg(s.root / r.path, cdir / r.kind / f"{cam.name}_{shift + r.t_cam_s:.6f}.jpg")
            shifts[cam.name] = shift
    return shifts


def _epoch_shift(times_s) -> float:
    """What a camera's times get added to become epoch seconds: 0 when they already count them."""
    finite = [t for t in times_s if math.isfinite(t)]
    return 0.0 if finite and min(finite) >= EPOCH_MIN_S else EPOCH_S


def _mocap_at_model_pivots(s, folder: Path) -> None:
    """The session's mocap export (one take: every body on one time base) rewritten with each object body's
    pose ``T_mocap_marker @ T_marker_model``, in Motive's default layout (Y up, metres); the board as it is."""
    from ..errors import InputError
    from ..mocap import Trajectory, load_session_trajectories, write_motive_csv

    trajs = load_session_trajectories(s)
    first = next(iter(trajs.values()))
    if len(s.mocap.files) != 1 or any(not np.array_equal(t.t_mocap_s, first.t_mocap_s) for t in trajs.values()):
        raise InputError("a raw export with model pivots needs one mocap take with one time base", s.root)
    for o in s.objects:
        tr = trajs[o.body]
        trajs[o.body] = Trajectory(body=tr.body, t_mocap_s=tr.t_mocap_s, valid=tr.valid,
                                   T_mocap_marker=tr.T_mocap_marker @ o.T_marker_model)
    write_motive_csv(folder / s.mocap.files[0].name, trajs, up_axis="y", units="m")


def _jpeg(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".jpg", read_camera_image(src), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    assert ok
    dst.write_bytes(buf.tobytes())


def _meshes(s, folder: Path) -> None:
    folder.mkdir()
    done: set[Path] = set()
    for o in sorted(s.objects, key=lambda o: o.obj_id):
        if o.mesh in done:
            continue
        mesh = read_ply(o.mesh)
        if not done:  # the first model in metres
            mesh = dataclasses.replace(mesh, vertices_mm=mesh.vertices_mm / 1000.0)
        done.add(o.mesh)
        write_ply(folder / f"{model_key(o.body)}.ply", mesh)
