"""``build_scene`` / ``multilog scene``: cameras, keyframed mocap poses (layered actions), frame mapping,
lost tracking, board, background photos, .blend round trip."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="bpy is a hard dependency")

from sessionkit import write_minimal_session  # noqa: E402

from multilog_bpy.calibration import Calibration, CameraCalibration, write_calibration  # noqa: E402
from multilog_bpy.camera import Camera  # noqa: E402
from multilog_bpy.mocap import trajectory_from_arrays  # noqa: E402
from multilog_bpy.session import load_session  # noqa: E402
from multilog_bpy.transforms import T_from_euler, make_T, quat_xyzw_from_T  # noqa: E402

pytestmark = pytest.mark.bpy

RATE = 120.0
T_MOCAP_CAM = make_T(np.diag([1.0, -1.0, -1.0]), [100.0, 200.0, 3500.0])
CAMERA = Camera("cam0", 64, 48, np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]]),
                dist=np.array([-0.1, 0.01, 0.0, 0.0, 0.0]))


def moving_trajectory(body: str, n: int = 60, lost=(20, 26)):
    t = 0.02 + np.arange(n) / RATE  # starts at 0.02 s on the mocap clock
    Ts = np.stack([T_from_euler("xyz", [3 * i, 2 * i, 90 + 5 * i], [100 + 4 * i, 200 - i, 500 + 2 * i])
                   for i in range(n)])
    valid = np.ones(n, bool)
    valid[lost[0]:lost[1]] = False
    return trajectory_from_arrays(body, t, quat_xyzw_from_T(Ts), Ts[:, :3, 3], valid)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    from multilog_bpy.blender.scene import build_scene

    root = write_minimal_session(tmp_path_factory.mktemp("scene") / "s", n_frames=3)
    session = load_session(root)
    cal = Calibration(cameras={"cam0": CameraCalibration(camera=CAMERA, T_mocap_cam=T_MOCAP_CAM,
                                                         clock_offset_s=0.01)},
                      T_marker_corner0=make_T(np.eye(3), [10.0, 20.0, 0.0]))
    write_calibration(root / "calibration.json", cal)
    trajs = {"KLT1": moving_trajectory("KLT1"), "Board": moving_trajectory("Board", lost=(0, 0))}
    bg = root.parent / "bg"
    scene = build_scene(session, cal, trajs, background_dir=bg, progress=False)
    return scene, session, cal, trajs, root, bg


def _T_mm(obj):
    from multilog_bpy.blender.units import T_mm_from_matrix

    return T_mm_from_matrix(obj.matrix_world)


def test_timeline_and_cameras(built):
    from multilog_bpy.blender.animation import t_mocap_from_frame
    from multilog_bpy.transforms import CV_FROM_BLENDER_CAM

    scene, session, cal, *_ = built
    assert scene.render.fps / scene.render.fps_base == pytest.approx(RATE)
    assert scene["multilog_t0_mocap_s"] == pytest.approx(0.02)
    assert t_mocap_from_frame(1, 0.02, RATE) == pytest.approx(0.02)
    assert scene.frame_start == 1 and scene.frame_end == 60
    cam = bpy.data.objects["cam0"]
    assert cam.type == "CAMERA" and scene.camera == cam
    np.testing.assert_allclose(_T_mm(cam), T_MOCAP_CAM @ CV_FROM_BLENDER_CAM, atol=1e-4)
    assert list(cam["multilog_K"]) == pytest.approx(CAMERA.pinhole(0.0).K.ravel().tolist())
    assert (scene.render.resolution_x, scene.render.resolution_y) == (64, 48)


def test_object_keys_follow_the_trajectory(built):
    from multilog_bpy.blender.animation import frame_from_t_mocap

    scene, session, cal, trajs, *_ = built
    obj = bpy.data.objects["klt_1"]
    assert obj.pass_index == 1 and obj["multilog_obj_id"] == 3
    action = obj.animation_data.action
    assert action.is_action_layered and len(action.layers) == 1
    bag = action.layers[0].strips[0].channelbag(obj.animation_data.action_slot)
    paths = sorted({(fc.data_path, fc.array_index) for fc in bag.fcurves})
    assert ("location", 2) in paths and ("rotation_quaternion", 3) in paths and ("hide_render", 0) in paths
    traj = trajs["KLT1"]
    T_marker_model = session.objects[0].T_marker_model
    for i in (0, 7, 19, 26, 59):  # sample instants: exact
        scene.frame_set(int(round(frame_from_t_mocap(traj.t_mocap_s[i], 0.02, RATE))))
        np.testing.assert_allclose(_T_mm(obj), traj.T_mocap_marker[i] @ T_marker_model, atol=1e-3)
        assert not obj.hide_render
    for i in (20, 25):  # lost tracking: hidden
        scene.frame_set(int(round(frame_from_t_mocap(traj.t_mocap_s[i], 0.02, RATE))))
        assert obj.hide_render and obj.hide_viewport
    # between samples (sub-frame): close to the exact SLERP pose
    scene.frame_set(10, subframe=0.5)
    want = traj.sample(0.02 + 9.5 / RATE).T_mocap_marker[0] @ T_marker_model
    got = _T_mm(obj)
    np.testing.assert_allclose(got[:3, 3], want[:3, 3], atol=1e-3)
    np.testing.assert_allclose(got[:3, :3], want[:3, :3], atol=1e-4)


def test_board_and_backgrounds(built):
    from multilog_bpy.blender.animation import frame_from_t_mocap

    scene, session, cal, trajs, root, bg = built
    board = bpy.data.objects["Board"]
    scene.frame_set(5)
    np.testing.assert_allclose(_T_mm(board), trajs["Board"].T_mocap_marker[4] @ cal.T_marker_corner0, atol=1e-3)
    assert len(board.data.vertices) == 4 * (9 + 1) * (6 + 1)
    data = bpy.data.objects["cam0"].data
    recs = session.images("cam0", "frames")
    assert len(data.background_images) == len(recs) == 3
    assert sorted(p.name for p in (bg / "cam0").iterdir()) == ["000000.jpg", "000001.jpg", "000002.jpg"]
    frames = frame_from_t_mocap(np.array([r.t_cam_s for r in recs]) + 0.01, 0.02, RATE)
    for k, f in enumerate(frames):
        scene.frame_set(int(np.ceil(f)))
        alphas = [b.alpha for b in data.background_images]
        assert alphas == [1.0 if j == k else 0.0 for j in range(3)], (k, f, alphas)


def test_cli_writes_a_blend_that_reopens(built, tmp_path):
    from multilog_bpy.cli import main

    root = built[4]
    out = tmp_path / "scene.blend"
    assert main(["scene", str(root), "--calibration", str(root / "calibration.json"), "--out", str(out)]) == 0
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]   # no .tmp.blend1 left (issue 21)
    assert out.exists() and (tmp_path / "scene_backgrounds" / "cam0" / "000001.jpg").exists()
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert {"cam0", "klt_1", "Board"} <= set(bpy.data.objects.keys())
    assert all(img.filepath.startswith("//scene_backgrounds/") for img in bpy.data.images if img.source == "FILE")
    assert bpy.context.scene["multilog_rate_hz"] == pytest.approx(120.0)
    bpy.ops.wm.read_factory_settings(use_empty=True)
