"""Compare a calibration with the truth (a synthetic session's ``truth/calibration.json``).

Per camera: centre error (mm, distance between the camera centres in the mocap frame), rotation error
(deg, angle of ``R_est^T R_true``), focal error (px, the larger of |dfx|, |dfy|), principal-point error
(px, Euclidean), clock error (s: the largest over the camera's images of |estimated instant - true
instant|, both by the clock model; images with ``mocap_frame`` are exact in both, error 0; with no images
given, the offset difference at the truth's reference instant) beside the bound calibrate gave for it
(``clock_bound_s``, ``calib.clock.instant_uncertainty_s``; None where it gave none). Board: translation
(mm) and rotation (deg) error of ``T_marker_corner0``. All errors are non-negative.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..calibration import Calibration, read_calibration
from ..errors import InputError
from ..transforms import pose_error

TRUTH_CALIBRATION = Path("truth") / "calibration.json"


def clock_error_s(est, true, t_cam_s) -> float:
    """Largest |estimated - true| mocap instant (s) over camera times ``t_cam_s`` (NaN entries: images
    stamped with ``mocap_frame``, exact); with none, at the truth's reference instant."""
    t = np.asarray(t_cam_s, np.float64).reshape(-1)
    t = t[np.isfinite(t)]
    if t.size == 0:
        t = np.array([true.clock_ref_s])
    return float(np.abs(est.t_mocap_s(t) - true.t_mocap_s(t)).max())


def evaluate_calibration(calibration: Calibration, truth: Calibration, t_cam_by_camera: dict | None = None) -> dict:
    """Errors of ``calibration`` against ``truth``; ``t_cam_by_camera`` (camera -> (N,) t_cam_s of its
    images, NaN for hardware-triggered ones) gives the instants the clock error is taken over.

    Returns ``{"cameras": {name: {"center_mm", "rotation_deg", "f_px", "c_px", "clock_s"}}, "board":
    {"translation_mm", "rotation_deg"}, "summary": {...}, "missing": [names]}``; cameras of the truth that
    the calibration lacks are listed in "missing".
    """
    cams, missing = {}, []
    for name in sorted(truth.cameras):
        t = truth.cameras[name]
        if name not in calibration.cameras:
            missing.append(name)
            continue
        c = calibration.cameras[name]
        dt, dr = pose_error(c.T_mocap_cam, t.T_mocap_cam)
        cams[name] = {
            "center_mm": float(dt), "rotation_deg": float(dr),
            "f_px": float(max(abs(c.camera.fx - t.camera.fx), abs(c.camera.fy - t.camera.fy))),
            "c_px": float(np.hypot(c.camera.cx - t.camera.cx, c.camera.cy - t.camera.cy)),
            "clock_s": clock_error_s(c, t, (t_cam_by_camera or {}).get(name, [])),
            # what calibrate said the clock error may be over the images (None: not estimated, or older files)
            "clock_bound_s": (c.extra.get("clock") or {}).get("instant_uncertainty_max_s"),
        }
    bt, br = pose_error(calibration.T_marker_corner0, truth.T_marker_corner0)
    out = {"cameras": cams, "board": {"translation_mm": float(bt), "rotation_deg": float(br)}, "missing": missing}
    if cams:
        ce = np.array([v["center_mm"] for v in cams.values()])
        re = np.array([v["rotation_deg"] for v in cams.values()])
        out["summary"] = {"median_center_mm": float(np.median(ce)), "max_center_mm": float(ce.max()),
                          "median_rotation_deg": float(np.median(re)), "max_rotation_deg": float(re.max())}
    return out


def evaluate_session(session_root: str | Path, calibration_path: str | Path) -> dict:
    """Evaluate ``calibration_path`` against ``SESSION/truth/calibration.json``.

    Raises InputError when the session has no truth (only synthetic sessions do).
    """
    root = Path(session_root)
    if root.suffix == ".toml":
        root = root.parent
    truth_path = root / TRUTH_CALIBRATION
    if not truth_path.is_file():
        raise InputError("no truth/calibration.json: only sessions with a known truth (synthetic) can be "
                         "evaluated", root)
    times = {}
    if (root / "session.toml").is_file():
        from ..session import load_session

        session = load_session(root)
        times = {c.name: np.array([r.t_cam_s for r in session.images(c.name) if r.kind != "intrinsics"])
                 for c in session.cameras
                 if (session.camera_dir(c.name) / "timestamps.csv").is_file()}
    return evaluate_calibration(read_calibration(calibration_path), read_calibration(truth_path), times)
