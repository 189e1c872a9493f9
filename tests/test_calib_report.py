"""The HTML report shows a calibration's held-out error and flag (a hand-made calibration file)."""

from __future__ import annotations

import json

import numpy as np

from multilog_bpy.calibration import Calibration, CameraCalibration, write_calibration
from multilog_bpy.camera import Camera
from multilog_bpy.dataset.report import build_report


def test_report_shows_held_out_error_and_flag(tmp_path):
    root = tmp_path / "ds"
    (root / "test" / "000000").mkdir(parents=True)
    (root / "test" / "000000" / "scene_gt.json").write_text("{}")  # an empty BOP scene
    cam = Camera("c", 64, 48, np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]]), np.zeros(5))
    cams = {"good": CameraCalibration(camera=cam.with_(name="good"), T_mocap_cam=np.eye(4), rms_px=0.21,
                                      extra={"fit_rms_measured_poses_px": 0.412, "held_out_rms_px": 0.487,
                                             "held_out_flagged": False}),
            "bad": CameraCalibration(camera=cam.with_(name="bad"), T_mocap_cam=np.eye(4), rms_px=0.25,
                                     extra={"fit_rms_measured_poses_px": 0.5, "held_out_rms_px": 2.345,
                                            "held_out_flagged": True})}
    write_calibration(root / "calibration" / "s.json", Calibration(cameras=cams))
    info = {"sessions": [{"name": "s", "calibration": "calibration/s.json"}]}
    (root / "dataset_info.json").write_text(json.dumps(info))
    html = build_report(root)
    assert "held-out px" in html and "rms px (measured poses)" in html
    assert "0.412" in html and "0.487" in html
    assert "2.345 FLAGGED" in html and html.count("FLAGGED") == 2  # the bad camera's cell + the legend
