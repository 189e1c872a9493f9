"""The Blender extension: validated and built by Blender's own tool, registered in pip bpy, and its operators
run headless on a tiny synthetic session: build scene, nudge, auto-tune, save, render."""

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from multilog_bpy.calibration import read_calibration, write_calibration  # noqa: E402
from multilog_bpy.transforms import T_from_euler, pose_error  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.bpy


@pytest.mark.slow
def test_extension_validates_and_builds(tmp_path):
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "build_addon.py"), "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    zip_path = Path(out.stdout.strip().splitlines()[-1])
    assert zip_path.is_file()
    with zipfile.ZipFile(zip_path) as z:
        names = z.namelist()
        manifest = z.read("blender_manifest.toml").decode()
    for f in ("__init__.py", "operators.py", "panels.py", "properties.py", "blender_manifest.toml"):
        assert f in names
    wheels = [n for n in names if n.startswith("wheels/")]
    assert any(w.startswith("wheels/multilog_bpy-") for w in wheels), wheels
    assert any("opencv_python_headless" in w for w in wheels) and any("scipy" in w for w in wheels)
    assert 'blender_version_min = "4.2.0"' in manifest and "platforms" in manifest
    # the package is bundled as a wheel, not copied as source
    assert not any(n.startswith("multilog_bpy/") for n in names)


@pytest.fixture
def addon():
    sys.path.insert(0, str(REPO))
    import blender_addon
    from multilog_bpy.blender.scene_reset import reset_scene

    reset_scene()
    blender_addon.register()
    yield blender_addon
    blender_addon.unregister()
    sys.path.remove(str(REPO))


@pytest.mark.slow  # the tiny session: a Cycles synth run
def test_operators_headless(addon, tiny_session, tmp_path):
    truth = read_calibration(tiny_session / "truth" / "calibration.json")
    cams = sorted(truth.cameras)
    cam = cams[0]
    # a camera 20 mm and 0.15 deg off, 10 ms late: the panel's tuning must bring it back
    T_err = T_from_euler("xyz", [0.1, -0.1, 0.05], [12.0, -10.0, 12.0])
    start = truth.with_camera(cam, T_mocap_cam=truth[cam].T_mocap_cam @ T_err,
                              clock_offset_s=truth[cam].clock_offset_s + 0.010)
    cal_path = tmp_path / "start.json"
    write_calibration(cal_path, start)

    s = bpy.context.scene.multilog
    from multilog_bpy.choices import IMAGE_MODEL, LAYOUT, TUNE_EVIDENCE, TUNE_METHOD  # the CLI's, defined once

    for prop, ch in (("layout", LAYOUT), ("image_model", IMAGE_MODEL), ("tune_method", TUNE_METHOD),
                     ("tune_evidence", TUNE_EVIDENCE)):
        assert tuple(s.bl_rna.properties[prop].enum_items.keys()) == ch.values and getattr(s, prop) == ch.default
    s.session_path = str(tiny_session)
    s.calibration_path = str(cal_path)
    s.tuned_path = str(tmp_path / "tuned.json")
    s.dataset_path = str(tmp_path / "dataset")
    assert bpy.ops.multilog.build_scene() == {"FINISHED"}
    s = bpy.context.scene.multilog
    assert [c.name for c in s.cameras] == cams
    assert bpy.context.scene.objects[cam].type == "CAMERA"
    s.camera_index = 0

    # look through: overlay photo + masks + silhouettes behind the camera, IoU filled in
    assert bpy.ops.multilog.look_through() == {"FINISHED"}
    bgs = bpy.context.scene.objects[cam].data.background_images
    assert any(b.image and b.image.name.startswith("multilog_overlay") for b in bgs)
    iou0 = s.cameras[0].iou
    assert 0.0 <= iou0 < 1.0 and s.cameras[0].n_masks > 0

    # a nudge moves the camera by exactly one step along its own x axis
    from multilog_bpy.blender.interactive import camera_state

    T_before, _ = camera_state(bpy.context.scene, cam)
    s.step_mm = 7.0
    assert bpy.ops.multilog.nudge_camera(axis="tx", sign=1.0) == {"FINISHED"}
    T_after, _ = camera_state(bpy.context.scene, cam)
    np.testing.assert_allclose(T_after[:3, 3] - T_before[:3, 3], 7.0 * T_before[:3, 0], atol=1e-2)
    assert bpy.ops.multilog.nudge_camera(axis="tx", sign=-1.0) == {"FINISHED"}

    s.tune_method = "optimize"  # the masks' IoU search: the IoU must rise
    assert bpy.ops.multilog.auto_tune() == {"FINISHED"}
    assert s.cameras[0].iou > iou0 + 0.01, (iou0, s.cameras[0].iou)
    assert bpy.ops.multilog.save_calibration() == {"FINISHED"}
    tuned = read_calibration(tmp_path / "tuned.json")
    assert tuned.extra.get("tuned_in") == "blender"
    # what was saved is what the scene shows, and scores the IoU the panel displays
    T_scene, off_scene = camera_state(bpy.context.scene, cam)
    np.testing.assert_allclose(tuned[cam].T_mocap_cam, T_scene, atol=1e-6)
    assert tuned[cam].clock_offset_s == pytest.approx(off_scene)
    moved_mm, moved_deg = pose_error(tuned[cam].T_mocap_cam, start[cam].T_mocap_cam)
    assert moved_mm > 0.1 or moved_deg > 0.001
    from multilog_bpy.blender.interactive import open_workspace

    ws = open_workspace(tiny_session, cal_path)
    assert ws.objective(cam).mean_iou(tuned[cam].T_mocap_cam, tuned[cam].clock_offset_s) == \
        pytest.approx(s.cameras[0].iou, abs=1e-6)
    # untouched cameras are saved as they came
    for other in cams[1:]:
        np.testing.assert_allclose(tuned[other].T_mocap_cam, start[other].T_mocap_cam, atol=1e-3)
    # the same choice of evidence as `multilog tune --evidence`: the readout and Auto-tune on the photos
    assert s.cameras[0].evidence == "masks" and s.cameras[0].contour_px >= 0  # auto: this camera has masks
    s.tune_method, s.tune_evidence = "contour", "photos"
    assert bpy.ops.multilog.nudge_camera(axis="tx", sign=1.0) == {"FINISHED"}
    px0 = s.cameras[0].contour_px
    assert s.cameras[0].evidence == "photos" and s.cameras[0].iou < 0 and px0 > 0 and "photos" in s.status
    assert bpy.ops.multilog.auto_tune() == {"FINISHED"}
    assert 0 <= s.cameras[0].contour_px < px0, (px0, s.cameras[0].contour_px, s.status)

    # render annotations: the same code path as `multilog annotate`, in a child process
    assert bpy.ops.multilog.render_annotations() == {"FINISHED"}, s.status
    ds = Path(s.dataset_path)
    assert s.progress == 100.0
    gt_files = sorted(ds.rglob("scene_gt.json"))
    assert gt_files, list(ds.iterdir())
    assert sum(len(json.loads(p.read_text())) for p in gt_files) > 0
    from multilog_bpy.dataset.validate import validate_dataset

    assert validate_dataset(ds)["violations"] == []


def test_open_workspace_applies_the_session_rules_of_scene(tiny_session, tmp_path):
    """The add-on's workspace loads a session only as ``multilog scene`` would: a misspelt key or a truncated
    frame (its camera background) is refused with the session-check line; a truncated hand mask (not used)
    passes."""
    import shutil

    from multilog_bpy.blender.interactive import open_workspace
    from multilog_bpy.session_rules import SessionRuleError

    cal = tiny_session / "truth" / "calibration.json"
    s = tmp_path / "s"
    shutil.copytree(tiny_session, s)
    toml = s / "session.toml"
    good = toml.read_text()
    toml.write_text(good.replace("T_marker_model =", "T_marker_modl =", 1))
    with pytest.raises(SessionRuleError, match=r"session\.toml.*unknown key 'T_marker_modl'"):
        open_workspace(s, cal)
    toml.write_text(good)
    frame = s / "cameras/cam01/frames/frame_000000.jpg"
    frame_bytes = frame.read_bytes()
    frame.write_bytes(frame_bytes[: len(frame_bytes) // 2])
    with pytest.raises(SessionRuleError, match=r"frame_000000\.jpg.*truncated JPEG"):
        open_workspace(s, cal)
    frame.write_bytes(frame_bytes)
    mask = s / "masks/cam01/frame_000000__box_1.png"         # a hand mask: kind "mask", not read by `scene`
    mask.write_bytes(mask.read_bytes()[:60])
    ws = open_workspace(s, cal)
    assert Path(ws.session.root).resolve() == s.resolve()
    assert sorted(c.name for c in ws.session.cameras) == sorted(read_calibration(cal).cameras)
