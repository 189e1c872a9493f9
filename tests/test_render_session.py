"""``scripts/render_annotations.py`` / ``render_session`` on a hand-made session: files, JSON, geometry."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

pytest.importorskip("bpy", reason="bpy is a hard dependency")

from multilog_bpy.calibration import Calibration, CameraCalibration, write_calibration  # noqa: E402
from multilog_bpy.camera import Camera  # noqa: E402
from multilog_bpy.transforms import make_T  # noqa: E402

from sessionkit import BOX_MM, write_minimal_session  # noqa: E402

pytestmark = pytest.mark.bpy
REPO = __import__("pathlib").Path(__file__).resolve().parents[1]

# Camera 3 m above the KLT (which sits at (100, 200, 500) mm in the Z-up world), looking straight down.
T_MOCAP_CAM = make_T(np.diag([1.0, -1.0, -1.0]), [100.0, 200.0, 3500.0])
CAMERA = Camera("cam0", 64, 48, np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]]))


@pytest.fixture(scope="module")
def session_and_calibration(tmp_path_factory):
    root = write_minimal_session(tmp_path_factory.mktemp("sess") / "s", n_frames=3)
    cal = Calibration(cameras={"cam0": CameraCalibration(camera=CAMERA, T_mocap_cam=T_MOCAP_CAM,
                                                         clock_offset_s=0.01)})
    write_calibration(root / "calibration.json", cal)
    return root, root / "calibration.json"


def test_render_session_writes_consistent_annotations(session_and_calibration, tmp_path):
    from multilog_bpy.blender.render_session import render_session

    root, cal = session_and_calibration
    summary = render_session(root, cal, tmp_path / "out", progress=False)
    assert summary["images"] == 3 and summary["instances"] == 3 and summary["dropped"] == 0
    ann = json.loads((tmp_path / "out" / "annotations.json").read_text())
    assert ann["mode"] == "undistorted" and ann["depth_scale"] == 0.1
    assert [i["image"] for i in ann["images"]] == [f"cameras/cam0/frames/{i:06d}.png" for i in range(3)]
    inst = ann["images"][0]["instances"][0]
    assert inst["obj_name"] == "klt_1" and inst["obj_id"] == 3
    # The KLT stands still, tracked with identity rotation in the Y-up export: T_mocap_model = C @ I.
    T = np.array(inst["T_cam_obj"])
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * np.array(BOX_MM) / 2
    p = corners @ T[:3, :3].T + T[:3, 3]
    assert np.allclose(sorted(p[:, 2]), [3000 - 200] * 4 + [3000 + 200] * 4, atol=1e-6)  # 400 mm tall (y-up)
    uv = p[:, :2] / p[:, 2:] * 100 + [31.5, 23.5]
    x, y, w, h = inst["bbox_obj"]
    assert np.all(np.abs(np.array([x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5])
                         - [*uv.min(0), *uv.max(0)]) <= 1.0)
    assert inst["px_count_all"] == inst["px_count_visib"] > 100
    mask = cv2.imread(str(tmp_path / "out" / "cam0" / "mask_visib" / "000000_000000.png"), cv2.IMREAD_UNCHANGED)
    assert mask.shape == (48, 64) and int((mask == 255).sum()) == inst["px_count_visib"]
    depth = cv2.imread(str(tmp_path / "out" / "cam0" / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16
    assert np.all(depth[mask == 0] == 0)
    assert np.all(np.abs(depth[mask == 255] * 0.1 - 2800.0) < 0.11)  # the top face, 2.8 m below the camera


def test_script_runs_with_plain_python(session_and_calibration, tmp_path):
    root, cal = session_and_calibration
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "render_annotations.py"), str(root),
                           "--calibration", str(cal), "--out", str(tmp_path / "o"), "--raw", "-q"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "3 images, 3 instances, 0 dropped" in proc.stdout
    ann = json.loads((tmp_path / "o" / "annotations.json").read_text())
    assert ann["mode"] == "raw" and len(ann["images"]) == 3
    bad = subprocess.run([sys.executable, str(REPO / "scripts" / "render_annotations.py"), str(root),
                          "--calibration", str(root / "nope.json"), "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "nope.json" in bad.stderr and "Traceback" not in bad.stderr
