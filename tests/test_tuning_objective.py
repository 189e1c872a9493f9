"""The IoU objective: hand-derived IoUs, pose caching, invalid poses, hold-out split, mask reading."""

import cv2
import numpy as np
import pytest

from multilog_bpy.camera import Camera
from multilog_bpy.errors import FormatError, InputError
from multilog_bpy.mesh import Mesh
from multilog_bpy.mocap.trajectory import Trajectory
from multilog_bpy.transforms import make_T, translation_T
from multilog_bpy.tuning.objective import CameraObjective, MaskObservation, TrackedObject, read_mask, split_holdout
from multilog_bpy.tuning.silhouette import prepare_mesh

CAM = Camera("cam", 640, 480, [[1000.0, 0, 319.5], [0, 1000.0, 239.5], [0, 0, 1]])


def square_object(track):
    # a flat 200 x 200 mm square facing the camera (model frame = marker frame)
    v = np.array([[-100.0, -100.0, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]])
    return TrackedObject("sq", prepare_mesh(Mesh(v, [[0, 1, 2], [0, 2, 3]])), track)


def static_track(T, t0=0.0, t1=10.0):
    t = np.linspace(t0, t1, 101)
    return Trajectory("sq", t, np.repeat(T[None], len(t), 0), np.ones(len(t), bool))


class CountingTrack:
    def __init__(self, track):
        self.track, self.calls = track, 0

    def sample(self, t, max_gap_s=0.05):
        self.calls += 1
        return self.track.sample(t, max_gap_s)


def test_iou_hand_derived_for_shifted_mask():
    # Camera at the mocap origin looking along +z; square at 2000 mm: 100 x 100 px centred on (319.5, 239.5),
    # i.e. columns 270..369, rows 190..289.
    track = CountingTrack(static_track(translation_T([0, 0, 2000.0])))
    obj = square_object(track)
    full = np.zeros((480, 640), bool)
    full[190:290, 280:380] = True  # drawn 10 px to the right
    obs = MaskObservation.from_mask("frames/0.png", "sq", 1.0, full)
    assert obs.rect == (280, 190, 380, 290) and obs.area == 10000
    objective = CameraObjective(CAM, [obs], {"sq": obj})
    sil = objective.silhouette(0, np.eye(4), 0.0)
    assert sil.sum() == 10000 and sil[190:290, 270:370].all()
    # intersection 90 x 100, union 110 x 100
    assert objective.mean_iou(np.eye(4), 0.0) == pytest.approx(90 / 110, abs=1e-12)
    # moving the camera 20 mm to the left (-x) moves the square 10 px right in the image: perfect overlap
    assert objective.mean_iou(translation_T([-20.0, 0, 0]), 0.0) == pytest.approx(1.0)
    # rotating the camera about its centre by atan(10/1000) to the left does the same
    a = np.arctan2(10.0, 1000.0)
    R = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    assert objective.mean_iou(make_T(R, [0, 0, 0]), 0.0) > 0.97
    # poses are sampled once per clock offset, however many camera poses are tried
    assert track.calls == 1
    objective.mean_iou(np.eye(4), 0.5)
    objective.mean_iou(translation_T([5.0, 0, 0]), 0.5)
    assert track.calls == 2
    assert objective.n_evaluations == 5


def test_invalid_pose_scores_zero_and_masks_outside_image():
    obj = square_object(static_track(translation_T([0, 0, 2000.0]), 0.0, 2.0))
    full = np.zeros((480, 640), bool)
    full[190:290, 270:370] = True
    objective = CameraObjective(CAM, [MaskObservation.from_mask("a", "sq", 1.0, full)], {"sq": obj})
    assert objective.mean_iou(np.eye(4), 0.0) == pytest.approx(1.0)
    assert objective.mean_iou(np.eye(4), 5.0) == 0.0  # t_mocap 6 s is after the end of the track
    assert not objective.silhouette(0, np.eye(4), 5.0).any()
    # camera turned away (object behind it) or far to the side: IoU 0, no error
    assert objective.mean_iou(make_T(np.diag([1.0, -1.0, -1.0]), [0, 0, 0]), 0.0) == 0.0
    assert objective.mean_iou(translation_T([5000.0, 0, 0]), 0.0) == 0.0


def test_silhouette_partly_outside_the_image_counts_only_inside():
    # square 100 px wide centred on column 619.5: columns 570..669, of which 570..639 are in the image
    obj = square_object(static_track(translation_T([600.0, 0, 2000.0])))
    full = np.zeros((480, 640), bool)
    full[190:290, 570:640] = True
    objective = CameraObjective(CAM, [MaskObservation.from_mask("a", "sq", 1.0, full)], {"sq": obj})
    assert objective.mean_iou(np.eye(4), 0.0) == pytest.approx(1.0)


def test_unknown_object_and_empty_mask():
    obj = square_object(static_track(np.eye(4)))
    full = np.zeros((480, 640), bool)
    with pytest.raises(InputError, match="empty"):
        MaskObservation.from_mask("a", "sq", 0.0, full)
    full[0, 0] = True
    with pytest.raises(InputError, match="unknown object"):
        CameraObjective(CAM, [MaskObservation.from_mask("a", "other", 0.0, full)], {"sq": obj})


def test_split_holdout_by_image():
    full = np.zeros((480, 640), bool)
    full[10:20, 10:20] = True
    obs = [MaskObservation.from_mask(f"frames/{k}.png", name, float(k), full) for k in range(8) for name in "ab"]
    fit, hold = split_holdout(obs, 0.25)
    assert sorted(fit + hold) == list(range(16))
    held_images = {obs[i].image for i in hold}
    assert held_images == {"frames/2.png", "frames/6.png"}  # every 4th image from the middle of the first block
    assert not held_images & {obs[i].image for i in fit}
    assert split_holdout(obs, 0.25) == (fit, hold)
    assert split_holdout(obs, 0.0) == (list(range(16)), [])
    assert split_holdout(obs[:2], 0.5) == ([0, 1], [])  # one image: nothing to hold out
    with pytest.raises(InputError):
        split_holdout(obs, 1.0)


def test_read_mask(tmp_path):
    cam = Camera("cam", 64, 48, CAM.K)
    img = np.zeros((48, 64), np.uint8)
    img[5:15, 20:30] = 255
    cv2.imwrite(str(tmp_path / "m.png"), img)
    m = read_mask(tmp_path / "m.png", cam)
    assert m.dtype == bool and m.sum() == 100 and m[5, 20] and not m[4, 20]
    rgba = np.zeros((48, 64, 4), np.uint8)
    rgba[..., :3] = 255  # white everywhere, the alpha channel holds the mask
    rgba[30:40, 1:3, 3] = 255
    cv2.imwrite(str(tmp_path / "a.png"), rgba)
    assert read_mask(tmp_path / "a.png", cam).sum() == 20
    cv2.imwrite(str(tmp_path / "small.png"), img[:40])
    with pytest.raises(FormatError, match="small.png.*64x40 px"):
        read_mask(tmp_path / "small.png", cam)
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(FormatError, match="bad.png"):
        read_mask(tmp_path / "bad.png", cam)


def test_visible_masks_of_overlapping_objects():
    # Square A at 2000 mm (columns 270..369), square B in front at 1000 mm shifted right so that it hides
    # A's right part. Hand masks show what is visible: B whole, A without the hidden part.
    vA = translation_T([0, 0, 2000.0])
    vB = translation_T([120.0, 0, 1000.0])  # centre at column 439.5, 200 px wide: columns 340..539
    a = square_object(static_track(vA))
    b = TrackedObject("b", a.mesh, static_track(vB))
    mA = np.zeros((480, 640), bool)
    mA[190:290, 270:340] = True
    mB = np.zeros((480, 640), bool)
    mB[140:340, 340:540] = True
    obs = [MaskObservation.from_mask("i", "sq", 1.0, mA), MaskObservation.from_mask("i", "b", 1.0, mB)]
    objective = CameraObjective(CAM, obs, {"sq": a, "b": b})
    np.testing.assert_allclose(objective.ious(np.eye(4), 0.0), [1.0, 1.0])
    amodal = CameraObjective(CAM, obs, {"sq": a, "b": b}, exclude_other_masks=False)
    np.testing.assert_allclose(amodal.ious(np.eye(4), 0.0), [0.7, 1.0])  # 70 of A's 100 columns visible
    # a subset (e.g. the fit split) keeps the exclusion learnt from the whole image
    assert objective.subset([0]).mean_iou(np.eye(4), 0.0) == pytest.approx(1.0)


def test_enclosed_holes_are_filled_like_an_annotator_would():
    # A square frame (four 40 mm bars around a 120 mm hole) at 2000 mm: 100 px outside, 60 px hole.
    # The hand mask outlines the whole frame, hole included.
    from multilog_bpy.mesh import box_mesh
    from multilog_bpy.tuning.synthetic import merge_meshes
    bars = [box_mesh((200, 40, 10), (0, y, 0)) for y in (-80, 80)] + \
           [box_mesh((40, 200, 10), (x, 0, 0)) for x in (-80, 80)]
    obj = TrackedObject("sq", prepare_mesh(merge_meshes(*bars)), static_track(translation_T([0, 0, 2000.0])))
    full = np.zeros((480, 640), bool)
    full[190:290, 270:370] = True
    obs = [MaskObservation.from_mask("i", "sq", 1.0, full)]
    filled = CameraObjective(CAM, obs, {"sq": obj})
    assert filled.mean_iou(np.eye(4), 0.0) == pytest.approx(1.0)
    assert filled.silhouette(0, np.eye(4), 0.0).sum() == 10000
    raw = CameraObjective(CAM, obs, {"sq": obj}, fill_holes=False)
    # hole 120 mm = 60 px wide, but the bars' 10 mm depth narrows it a little: about 1 - 60*60/10000
    assert raw.mean_iou(np.eye(4), 0.0) == pytest.approx(1 - 3600 / 10000, abs=0.02)


def test_soft_surrogate_reaches_where_iou_is_flat():
    from multilog_bpy.tuning.search import optimize

    obj = square_object(static_track(translation_T([0, 0, 2000.0])))
    full = np.zeros((480, 640), bool)
    full[190:290, 270:370] = True
    objective = CameraObjective(CAM, [MaskObservation.from_mask("i", "sq", 1.0, full)], {"sq": obj})
    # camera moved 300 mm sideways: the square lands 150 px off its mask, no overlap
    far, near = translation_T([300.0, 0, 0]), translation_T([100.0, 0, 0])
    assert objective.mean_iou(far, 0.0) == 0.0
    s_far, s_near = objective.mean_iou(far, 0.0, soft_px=256), objective.mean_iou(near, 0.0, soft_px=256)
    assert 0 < s_far < s_near < objective.mean_iou(np.eye(4), 0.0, soft_px=256)
    res = optimize(objective, far, 0.0, tune_clock=False, progress=False)
    assert res.accepted and res.iou_after > 0.99
    # one flat square cannot tell a small move along the view from a scale change: judge by reprojection
    corners = np.array([[-100.0, -100, 2000], [100, -100, 2000], [100, 100, 2000], [-100, 100, 2000]])
    uv_true, _ = CAM.project(corners)
    uv_tuned, _ = CAM.project_world(np.linalg.inv(res.T_mocap_cam), corners)
    assert np.linalg.norm(uv_tuned - uv_true, axis=1).max() < 1.5  # one square: pixel quantisation
    plain = optimize(objective, far, 0.0, tune_clock=False, soft_px=(), progress=False)
    assert not plain.accepted  # without the surrogate there is nothing to climb
