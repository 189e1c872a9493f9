"""The calibration file (``multilog-calibration/2``): every camera's intrinsics, pose in the mocap frame and
clock (offset, drift, reference instant), plus the board's marker-to-corner offset. See ``docs/calibration-format.md``.

Lengths in mm, times in s. ``T_mocap_cam`` maps OpenCV camera-frame points into the mocap (world) frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .camera import Camera
from .errors import InputError, MultilogError
from .fileio import read_json, write_json
from .transforms import T_from_list, T_to_list, invert_T

CALIBRATION_FORMAT = "multilog-calibration/2"
CALIBRATION_FORMATS_READ = ("multilog-calibration/1", CALIBRATION_FORMAT)
"""Formats read: version 1 files have no drift (read as drift 0, reference 0)."""


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """One camera's calibration.

    Attributes:
        camera: intrinsics (K, dist, image size).
        T_mocap_cam: (4, 4) camera pose in the mocap frame (mm).
        clock_offset_s, clock_drift_ppm, clock_ref_s: the clock model
            ``t_mocap_s = t_cam_s + clock_offset_s + clock_drift_ppm * 1e-6 * (t_cam_s - clock_ref_s)``
            (:meth:`t_mocap_s`, ``mocap.sync.image_t_mocap_s``).
        rms_px: reprojection RMS of the solve that produced it (NaN if unknown).
        n_views: board views used.
        extra: further JSON-serialisable fields kept verbatim (uncertainties, dropped views, ...).
    """

    camera: Camera
    T_mocap_cam: np.ndarray
    clock_offset_s: float = 0.0
    rms_px: float = float("nan")
    n_views: int = 0
    extra: dict = field(default_factory=dict)
    clock_drift_ppm: float = 0.0
    clock_ref_s: float = 0.0

    def t_mocap_s(self, t_cam_s) -> np.ndarray:
        """Mocap-clock instants (N,) s of camera-clock times ``t_cam_s`` by this camera's clock model."""
        from .mocap.sync import image_t_mocap_s
        return image_t_mocap_s(t_cam_s, self.clock_offset_s, self.clock_drift_ppm, self.clock_ref_s)

    @property
    def T_cam_mocap(self) -> np.ndarray:
        return invert_T(self.T_mocap_cam)

    def to_dict(self) -> dict:
        d = dict(self.extra)
        d.update(self.camera.to_dict())
        d.update({"T_mocap_cam": T_to_list(self.T_mocap_cam), "clock_offset_s": float(self.clock_offset_s),
                  "clock_drift_ppm": float(self.clock_drift_ppm), "clock_ref_s": float(self.clock_ref_s),
                  "rms_px": None if not np.isfinite(self.rms_px) else float(self.rms_px),
                  "n_views": int(self.n_views)})
        return d


@dataclass(frozen=True, eq=False)
class Calibration:
    """All cameras of a rig plus the board offset.

    Attributes:
        cameras: name -> CameraCalibration.
        T_marker_corner0: (4, 4) board marker frame <- first inner corner frame (mm).
        extra: further top-level fields kept verbatim (method, session name, ...).
    """

    cameras: dict[str, CameraCalibration]
    T_marker_corner0: np.ndarray = field(default_factory=lambda: np.eye(4))
    extra: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> CameraCalibration:
        try:
            return self.cameras[name]
        except KeyError:
            raise InputError(f"calibration has no camera {name!r} (it has: {', '.join(sorted(self.cameras))})") \
                from None

    def with_camera(self, name: str, **changes) -> "Calibration":
        cams = dict(self.cameras)
        cams[name] = replace(self.cameras[name], **changes)
        return replace(self, cameras=cams)

    def to_dict(self) -> dict:
        d = dict(self.extra)
        d.update({"format": CALIBRATION_FORMAT,
                  "cameras": {n: c.to_dict() for n, c in sorted(self.cameras.items())},
                  "board": {"T_marker_corner0": T_to_list(self.T_marker_corner0)}})
        return d


_CAM_KEYS = ("width", "height", "K", "dist", "T_mocap_cam", "clock_offset_s", "clock_drift_ppm", "clock_ref_s",
             "rms_px", "n_views")

_CLOCK_KEYS = ("clock_offset_s", "clock_drift_ppm", "clock_ref_s")
"""Required in a version-2 file (version 1: offset optional, no drift: read as 0)."""


def calibration_from_dict(d: dict, source: str | Path | None = None) -> Calibration:
    """Parse a ``multilog-calibration/2`` (or ``/1``: drift 0) dict; raises InputError naming ``source`` and
    the field."""
    if not isinstance(d, dict) or d.get("format") not in CALIBRATION_FORMATS_READ:
        got = d.get("format") if isinstance(d, dict) else type(d).__name__
        raise InputError(f"not a calibration file: format is {got!r}, expected one of "
                         f"{', '.join(CALIBRATION_FORMATS_READ)}", source)
    cams_in = d.get("cameras")
    if not isinstance(cams_in, dict) or not cams_in:
        raise InputError("'cameras' must be a non-empty object", source)
    cams = {}
    for name, c in cams_in.items():
        try:
            if not isinstance(c, dict):
                raise InputError(f"cameras.{name}: expected an object")
            camera = Camera.from_dict(name, c)
            T = T_from_list(c.get("T_mocap_cam"), what=f"cameras.{name}.T_mocap_cam")
            rms = c.get("rms_px")
            missing = [k for k in _CLOCK_KEYS if k not in c] if d["format"] == CALIBRATION_FORMAT else []
            if missing:  # written by every version-2 writer: a missing one is a damaged file, not a default
                raise InputError(f"cameras.{name}: {', '.join(missing)} missing (required in {CALIBRATION_FORMAT})")
            cams[name] = CameraCalibration(
                camera=camera, T_mocap_cam=T, clock_offset_s=float(c.get("clock_offset_s", 0.0)),
                clock_drift_ppm=float(c.get("clock_drift_ppm", 0.0)), clock_ref_s=float(c.get("clock_ref_s", 0.0)),
                rms_px=float("nan") if rms is None else float(rms), n_views=int(c.get("n_views", 0)),
                extra={k: v for k, v in c.items() if k not in _CAM_KEYS})
        except MultilogError as exc:
            raise InputError(exc.message if exc.path is None else str(exc), source) from None
        except (TypeError, ValueError) as exc:
            raise InputError(f"cameras.{name}: {exc}", source) from None
    board = d.get("board", {})
    try:
        T_marker_corner0 = T_from_list(board.get("T_marker_corner0", np.eye(4).tolist()),
                                       what="board.T_marker_corner0")
    except MultilogError as exc:
        raise InputError(exc.message, source) from None
    extra = {k: v for k, v in d.items() if k not in ("format", "cameras", "board")}
    return Calibration(cameras=cams, T_marker_corner0=T_marker_corner0, extra=extra)


def read_calibration(path: str | Path) -> Calibration:
    """Read a calibration JSON file."""
    return calibration_from_dict(read_json(path), path)


def write_calibration(path: str | Path, calibration: Calibration) -> None:
    """Write ``calibration`` as deterministic JSON, atomically."""
    write_json(path, calibration.to_dict())
