"""Compare a calibration with the truth (a synthetic session's ``truth/calibration.json``).

Per camera: centre error (mm, distance between the camera centres in the mocap frame), rotation error
(deg, angle of ``R_est^T R_true``), focal error (px, the larger of |dfx|, |dfy|), principal-point error
(px, Euclidean), clock-offset error (s, absolute). Board: translation (mm) and rotation (deg) error of
``T_marker_corner0``. All errors are non-negative.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..calibration import Calibration, read_calibration
from ..errors import InputError
from ..transforms import pose_error

TRUTH_CALIBRATION = Path("truth") / "calibration.json"


def evaluate_calibration(calibration: Calibration, truth: Calibration) -> dict:
    """Errors of ``calibration`` against ``truth``.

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
            "clock_s": float(abs(c.clock_offset_s - t.clock_offset_s)),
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
    return evaluate_calibration(read_calibration(calibration_path), read_calibration(truth_path))
