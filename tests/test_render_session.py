"""``scripts/render_annotations.py`` on a hand-made session: the same dataset as ``multilog annotate``."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

pytest.importorskip("bpy", reason="bpy is a hard dependency")

from sessionkit import BOX_MM, write_minimal_session  # noqa: E402

from multilog_bpy.calibration import Calibration, CameraCalibration, write_calibration  # noqa: E402
from multilog_bpy.camera import Camera  # noqa: E402
from multilog_bpy.transforms import make_T  # noqa: E402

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


def _dataset_files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.suffix in (".png", ".jpg") or p.name in ("scene_gt.json", "scene_gt_info.json",
                                                                             "scene_camera.json")}


@pytest.mark.slow
def test_script_and_cli_share_one_code_path(session_and_calibration, tmp_path):
    """`python scripts/render_annotations.py ...` writes the same dataset as `multilog annotate ...`, and
    its geometry is right: KLT 3 m below a camera looking straight down."""
    from multilog_bpy.cli import main

    root, cal = session_and_calibration
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "render_annotations.py"), str(root),
                           "--calibration", str(cal), "--out", str(tmp_path / "script"), "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert main(["annotate", str(root), "--calibration", str(cal), "--out", str(tmp_path / "cli"),
                 "--no-progress"]) == 0
    a, b = _dataset_files(tmp_path / "script"), _dataset_files(tmp_path / "cli")
    assert a.keys() == b.keys() and len(a) >= 3 * 3 and a == b
    gt_paths = sorted((tmp_path / "cli").rglob("scene_gt.json"))
    assert len(gt_paths) == 3  # one camera: every image is its own snap (scene)
    assert sum(len(v) for p in gt_paths for v in json.loads(p.read_text()).values()) == 3
    gt_path = gt_paths[0]
    gt = json.loads(gt_path.read_text())
    info = json.loads((gt_path.parent / "scene_gt_info.json").read_text())
    first = gt[sorted(gt, key=int)[0]][0]
    assert first["obj_id"] == 3
    # The KLT stands still, tracked with identity rotation in the Y-up export: T_mocap_model = C @ I.
    R, t = np.array(first["cam_R_m2c"]).reshape(3, 3), np.array(first["cam_t_m2c"])
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * np.array(BOX_MM) / 2
    p = corners @ R.T + t
    assert np.allclose(sorted(p[:, 2]), [3000 - 200] * 4 + [3000 + 200] * 4, atol=1e-3)  # 400 mm tall (y-up)
    uv = p[:, :2] / p[:, 2:] * 100 + [31.5, 23.5]
    x, y, w, h = info[sorted(info, key=int)[0]][0]["bbox_obj"]
    assert np.all(np.abs(np.array([x, y, x + w, y + h]) - [*uv.min(0), *uv.max(0)]) <= 1.0)
    depth = cv2.imread(str(next(gt_path.parent.glob("depth/*.png"))), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(sorted(gt_path.parent.glob("mask_visib/*.png"))[0]), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and mask.shape == (48, 64)
    assert np.all(depth[mask == 0] == 0)
    scale = json.loads((gt_path.parent / "scene_camera.json").read_text())[sorted(gt, key=int)[0]]["depth_scale"]
    assert np.all(np.abs(depth[mask == 255] * scale - 2800.0) <= scale)  # the top face, 2.8 m below the camera


def test_script_bad_input_is_one_line(session_and_calibration, tmp_path):
    root, _ = session_and_calibration
    bad = subprocess.run([sys.executable, str(REPO / "scripts" / "render_annotations.py"), str(root),
                          "--calibration", str(root / "nope.json"), "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "nope.json" in bad.stderr and "Traceback" not in bad.stderr
