"""Untracked occluders (issue 15): hand-built photos of known objects with a known rectangle in front.

The photos are made here: a textured room, a box whose triangles have known colours (rasterised with the
core z-buffer at the true pose), and in some frames a flat rectangle ("a person") in front of it. Detection
must find the rectangle's part over the box, nothing elsewhere and nothing in the frames without it.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from multilog_bpy.camera import Camera
from multilog_bpy.dataset.occluders import (
    GAIN_RANGE,
    OBJECT_TOL,
    SCALE,
    Appearance,
    FrameInput,
    OccludedMap,
    detect_occluders,
    occluded_mask,
    occluded_pixels,
    scaled_camera,
    without_slivers,
)
from multilog_bpy.raster import depth_image, face_image
from multilog_bpy.synth.meshes import _Builder
from multilog_bpy.transforms import make_T

W, H = 320, 240
CAM = Camera("c", W, H, np.array([[260.0, 0, 159.5], [0, 260.0, 119.5], [0, 0, 1]]), np.array([-0.1, 0.02, 0, 0, 0]))


def _box():
    b = _Builder(60.0)
    b.box([-300, -200, -150], [300, 200, 150], (0, 0, 0))
    return b.mesh()


BOX = _box()
_N = np.cross(*(BOX.vertices_mm[BOX.faces[:, k]] - BOX.vertices_mm[BOX.faces[:, 0]] for k in (1, 2)))
_SIDE = np.argmax(np.abs(_N), axis=1) * 2 + (np.take_along_axis(_N, np.argmax(np.abs(_N), 1)[:, None], 1)[:, 0] > 0)
FACE_RGB = np.array([[70, 70, 150], [90, 90, 170], [120, 120, 60], [150, 150, 80], [60, 110, 110],
                     [80, 140, 140]], np.uint8)[_SIDE]   # a colour per side, nothing like the rectangle's magenta


def _room(rng) -> np.ndarray:
    base = cv2.resize(rng.integers(70, 140, (24, 32, 3)).astype(np.uint8), (W, H), interpolation=cv2.INTER_CUBIC)
    return base


def _pose(k: int, moving: bool) -> np.ndarray:
    ang = np.radians(25 + (12 * k if moving else 0))
    R = cv2.Rodrigues(np.array([0.5, ang, 0.2]))[0]
    return make_T(R, [(-180 + 45 * k) if moving else 0.0, 0.0, 1800.0])


def _photo(room: np.ndarray, T: np.ndarray, rect: tuple | None, rng) -> tuple[np.ndarray, np.ndarray]:
    """(photo BGR uint8, true visible mask of the box at full resolution)."""
    img = room.copy()
    _, face = face_image(CAM, BOX, T)
    on = face >= 0
    img[on] = FACE_RGB[face[on]]
    vis = on.copy()
    if rect is not None:
        x0, y0, x1, y1 = rect
        img[y0:y1, x0:x1] = (200, 40, 210)
        vis[y0:y1, x0:x1] = False
    noise = rng.normal(0, 2.0, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8), vis


def _frames(moving: bool, rects: dict, photos: dict | None = None):
    """The 8 frames and their truth; ``photos``, where given, receives each frame's full-resolution photo."""
    rng = np.random.default_rng(7)
    room = _room(rng)
    work = scaled_camera(CAM, SCALE)
    frames, truth = [], {}
    for k in range(8):
        T = _pose(k, moving)
        img, vis = _photo(room, T, rects.get(k), rng)
        small = cv2.resize(img, (work.width, work.height), interpolation=cv2.INTER_AREA)
        if photos is not None:
            photos[k] = img
        frames.append(FrameInput(k, "c", work, (lambda s=small: s), ("box",), (BOX,), (T,)))
        truth[k] = (vis, np.isfinite(depth_image(CAM, BOX, T)))
    return frames, truth


@pytest.mark.parametrize("moving", [False, True])
def test_a_known_rectangle_in_front_of_a_known_box_is_found(moving):
    rects = {2: (135, 70, 170, 200), 5: (150, 40, 260, 122)}
    frames, truth = _frames(moving, rects)
    found = detect_occluders(frames)
    assert sorted(found) == list(range(8))
    for k, occ in found.items():
        vis, amodal = truth[k]
        got = occluded_pixels(occ, "box", 0, 0, (H, W), None) & amodal
        want = amodal & ~vis
        if k in rects:
            inter, union = (got & want).sum(), (got | want).sum()
            # found at the working resolution (half): its edge may be a working pixel off all round
            assert want.sum() > 800 and inter / union >= 0.7, (k, inter / union)
            # what is left of the visible mask matches the true visible part (without detection: <= 0.8). 0.84:
            # the moving box's frame 2 went 0.882 -> 0.843 with session 9's take-back (the blurred fringe
            # of the rectangle, which the opening took, comes back with it; on the studio it brings back
            # the occluders' thin parts: +0.015 IoU)
            left = amodal & ~got
            assert (left & vis).sum() / (left | vis).sum() >= 0.84, (k, (left & vis).sum() / (left | vis).sum())
            assert vis.sum() / amodal.sum() <= 0.8
        else:
            assert got.sum() <= 4, (k, got.sum())


def test_a_rectangle_standing_in_the_background_model_is_still_found_in_front_of_a_moving_box():
    """A rectangle that stands still from frame 2 on ("a person who stops") is in the camera's background
    model, where the moving box leaves its pixels free (frames 4-7); in frames 2 and 3, where the box passes
    behind it, it is still found in front of the box (a background match counts only along the box's
    outline; before, it hid the rectangle: nothing found). Frames 4-7: the box has moved on, nothing found.
    (Frames 0 and 1 are not checked: the triangles the rectangle hides in frames 2 and 3 are seen in two
    views of four, so their learned colour can be the rectangle's.)"""
    rect = (95, 85, 125, 155)
    frames, truth = _frames(True, dict.fromkeys(range(2, 8), rect))
    found = detect_occluders(frames)
    for k in range(2, 8):
        vis, amodal = truth[k]
        got = occluded_pixels(found[k], "box", 0, 0, (H, W), None) & amodal
        want = amodal & ~vis
        if k < 4:  # frame 3: a sliver of the box 5 px wide, found at half resolution: IoU 0.5, most of it found
            assert want.sum() > 300 and (got & want).sum() >= 0.65 * want.sum(), (k, (got & want).sum(), want.sum())
            assert k == 3 or (got & want).sum() / (got | want).sum() >= 0.7, (k, got.sum(), want.sum())
        else:
            assert not want.any() and got.sum() <= 4, (k, got.sum())


def test_appearance_is_the_median_over_views_and_ignores_the_hidden_ones():
    look = Appearance(n_faces=3)
    face = np.array([[0, 0, 1, 1, 2, 2]] * 3, np.int32)
    region = np.ones(face.shape, bool)
    face = np.pad(face, 1, constant_values=-1)
    region = np.pad(region, 1)
    for value in (10.0, 12.0, 200.0, 11.0, 13.0):      # one view hidden (200), four true ones
        photo = np.full(face.shape + (3,), value, np.float32)
        photo[:, 5:] = 50.0                               # triangle 2 always 50 (its interior)
        look.add(photo, face, region)
    col, known = look.colours()
    assert known[0] and known[1]
    assert col[0, 0] == 12.0                              # median of 10, 11, 12, 13, 200 (lower middle)
    assert col[2, 0] == 50.0


def test_occluded_pixels_follow_the_undistortion_map():
    label = np.zeros((4, 6), np.uint8)
    label[1, 2] = 1
    occ = OccludedMap(label, ("a", "b"), 0.5)
    # raw image 8 x 12; pixel (x, y) = (4..5, 2..3) lands on working pixel (2, 1)
    got = occluded_pixels(occ, "a", 0, 0, (8, 12), None)
    assert set(zip(*np.nonzero(got), strict=True)) == {(2, 4), (2, 5), (3, 4), (3, 5)}
    assert not occluded_pixels(occ, "b", 0, 0, (8, 12), None).any()
    # an output window of 2 x 2 whose map points at raw (4.2, 2.9): inside; and at (-3, 0): outside
    mx = np.array([[4.2, -3.0], [4.2, 4.2]], np.float32)
    my = np.array([[2.9, 0.0], [2.1, 2.1]], np.float32)
    got = occluded_pixels(occ, "a", 0, 0, (2, 2), (mx, my))
    np.testing.assert_array_equal(got, [[True, False], [True, True]])


# -- annotate: the writer, the QA file, validate, the report -----------------------------------------------------

def _visib(ds, name_of_image: str) -> dict:
    """object name -> (mask_visib (H, W) bool, gt_info entry) of the image whose source is ``name_of_image``."""
    import json

    for sd in sorted((ds / "train").iterdir()):
        src = json.loads((sd / "scene_source.json").read_text())
        info = json.loads((sd / "scene_gt_info.json").read_text())
        for im, s in src.items():
            if s["image"] == name_of_image:
                return {n: (cv2.imread(str(sd / "mask_visib" / f"{int(im):06d}_{g:06d}.png"), 0) > 0, info[im][g])
                        for g, n in enumerate(s["instances"])}
    raise AssertionError(name_of_image)


@pytest.mark.slow  # two annotate runs of the dataset kit's scenario
def test_annotate_removes_a_painted_person_from_one_instance_only(tmp_path):
    import json

    from test_dataset_kit import make_scenario, paint_occluder

    from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate
    from multilog_bpy.dataset.report import build_report
    from multilog_bpy.dataset.validate import validate_dataset

    scen = make_scenario(tmp_path / "s", n_frames=4)
    rect = paint_occluder(scen, "cam_a", 1)
    inp = [SessionInput(scen.session, scen.calibration)]
    annotate(inp, tmp_path / "det", scen.backend(), AnnotateOptions(progress=False))
    annotate(inp, tmp_path / "ign", scen.backend(), AnnotateOptions(progress=False, occluders="ignore"))
    assert not (tmp_path / "ign/occluders.json").exists()
    qa = json.loads((tmp_path / "det/occluders.json").read_text())
    flagged = [r for r in qa["instances"] if r["flags"]]
    assert qa["format"] == "multilog-occluders/1" and qa["examined"] > 10
    assert len(flagged) == 1 and flagged[0]["camera"] == "cam_a" and flagged[0]["flags"] == ["untracked_occluder"]
    f = flagged[0]
    image = "cameras/cam_a/frames/000001.png"
    det, ign = _visib(tmp_path / "det", image), _visib(tmp_path / "ign", image)
    m_det, info = det[f["object"]]
    m_ign, _ = ign[f["object"]]
    # the photo is the raw image; cam_a is a pinhole, so the output image is the raw one
    removed, want = m_ign & ~m_det, m_ign & rect
    assert not (m_det & ~m_ign).any()                                   # a subset of the modelled mask
    assert (removed & want).sum() / (removed | want).sum() >= 0.9
    assert info["px_count_visib"] == m_det.sum() == f["px_count_visib"]
    assert f["px_count_visib_modelled"] == m_ign.sum() and f["px_occluded"] == removed.sum()
    assert abs(info["visib_fract"] - m_det.sum() / info["px_count_all"]) < 1e-6
    assert info["visib_fract"] < f["visib_fract_modelled"]
    from multilog_bpy.dataset.coco import rle_decode

    np.testing.assert_array_equal(rle_decode(f["occluded_rle"]), removed)
    # every other instance of every image is as rendered
    for name in det:
        if name != f["object"]:
            np.testing.assert_array_equal(det[name][0], ign[name][0])
    coco = json.loads((tmp_path / "det/coco_train.json").read_text())
    assert sum(a["area"] for a in coco["annotations"]) == \
        sum(a["area"] for a in json.loads((tmp_path / "ign/coco_train.json").read_text())["annotations"]) \
        - removed.sum()
    assert validate_dataset(tmp_path / "det")["violations"] == []
    # the flag is folded into our QA file (scene_qa.json) too, on that instance alone, with its reason
    occ_qa = []
    for sdir in sorted((tmp_path / "det/train").iterdir()):
        src = json.loads((sdir / "scene_source.json").read_text())
        sqa = json.loads((sdir / "scene_qa.json").read_text())
        occ_qa += [(src[i]["image"], q) for i, es in sqa.items() for q in es if "untracked_occluder" in q["flags"]]
    assert [(im, q["object"]) for im, q in occ_qa] == [(image, f["object"])]
    q = occ_qa[0][1]
    assert len(q["why"]) == len(q["flags"]) and f"{f['px_occluded']} of {m_ign.sum()}" in q["why"][-1]
    stats = json.loads((tmp_path / "det/stats.json").read_text())
    assert stats["total"]["qa"]["flags"].get("untracked_occluder") == 1, stats["total"]["qa"]
    html = build_report(tmp_path / "det")
    assert "Untracked occluders" in html and "1 flagged" in html


# -- the studio at tiny size (Cycles; conftest's tiny_session) ---------------------------------------------------

def test_tiny_studio_annotation_with_detection_validates_and_does_no_harm(tiny_session, tmp_path):
    """The tiny studio annotated at the true calibration with and without detection: the dataset
    validates; instances no untracked thing hides keep their masks (IoU with the truth's visible masks
    within 0.01 of that without detection, at most 10 % flagged); hidden ones gain, most are flagged.
    (Tiny has 5 frames a camera, 2 cameras: little to learn the background and the objects' looks from,
    so the bounds are loose here; the demo's layout measures the goals: benchmarks/occluders.py.)"""
    import importlib.util
    import json
    from pathlib import Path

    from multilog_bpy.dataset.validate import validate_dataset

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "occluders.py"
    spec = importlib.util.spec_from_file_location("bench_occluders", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rows = {}
    for mode in ("ignore", "detect"):
        bench.run_annotate(tiny_session, tmp_path / mode, mode, "numpy")
        rows[mode] = bench.score(tiny_session, tmp_path / mode)
    assert validate_dataset(tmp_path / "detect")["violations"] == []
    det, ign = rows["detect"], rows["ignore"]
    assert len(det) == len(ign) > 50
    clean = [i for i, r in enumerate(det) if not r["untracked"]]
    hidden = [i for i, r in enumerate(det) if r["lowered"] >= 0.1]
    assert len(clean) > 20 and len(hidden) > 5
    assert sum(det[i]["flagged"] for i in clean) <= 0.1 * len(clean)
    assert np.mean([det[i]["iou"] for i in clean]) >= np.mean([ign[i]["iou"] for i in clean]) - 0.01
    assert np.mean([det[i]["iou"] for i in hidden]) >= np.mean([ign[i]["iou"] for i in hidden]) + 0.05
    assert np.mean([det[i]["flagged"] for i in hidden]) >= 0.6
    qa = json.loads((tmp_path / "detect/occluders.json").read_text())
    assert qa["examined"] == sum(not r["dropped"] for r in det)


@pytest.mark.slow  # two annotate runs of the dataset kit's scenario
def test_an_instance_the_occluder_hides_whole_is_dropped_by_min_px_visib(tmp_path):
    """``min_px_visib`` applies after the occluders' pixels are removed: a rectangle painted over all of the
    largest object in one photo drops that instance (with its reason), which ``ignore`` keeps."""
    import json

    from test_dataset_kit import make_scenario, paint_occluder

    from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate
    from multilog_bpy.dataset.validate import validate_dataset

    scen = make_scenario(tmp_path / "s", n_frames=4)
    paint_occluder(scen, "cam_a", 1, frac=1.0)
    image = "cameras/cam_a/frames/000001.png"
    inp = [SessionInput(scen.session, scen.calibration)]
    for mode in ("detect", "ignore"):
        annotate(inp, tmp_path / mode, scen.backend(), AnnotateOptions(progress=False, occluders=mode,
                                                                        min_px_visib=10))
    det, ign = _visib(tmp_path / "detect", image), _visib(tmp_path / "ignore", image)
    gone = set(ign) - set(det)
    assert len(gone) == 1 and set(det) < set(ign)
    name = gone.pop()
    assert ign[name][0].sum() >= 100                                 # well above the minimum as rendered
    drops = [d for d in json.loads((tmp_path / "detect/report.json").read_text())["drops"]
             if d["image"] == image and d["object"] == name]
    assert len(drops) == 1 and drops[0]["reason"].endswith(" visible px < 10 after untracked occluders were removed")
    assert int(drops[0]["reason"].split()[0]) < 10
    qa = json.loads((tmp_path / "detect/occluders.json").read_text())
    assert not [r for r in qa["instances"] if r["object"] == name and r["camera"] == "cam_a"
                and r["im_id"] == drops[0]["im_id"]]
    # every other drop is the same in both runs
    key = lambda d: (d["image"], d["object"] or "", d["reason"])  # noqa: E731
    rest = sorted(map(key, json.loads((tmp_path / "ignore/report.json").read_text())["drops"]))
    assert sorted(map(key, json.loads((tmp_path / "detect/report.json").read_text())["drops"])) == \
        sorted([*rest, key(drops[0])])
    assert validate_dataset(tmp_path / "detect")["violations"] == []


def test_a_darker_shade_of_the_object_is_an_occluder_while_shading_within_the_gain_range_is_not():
    """The object match allows a gain in GAIN_RANGE (0.8-1.25: shading as the object turns). A rectangle
    0.65 x the object's colour (a worker in a darker version of a box's colour, or the forklift's grey
    against a pale box: the gain 0.6-1.6 of before took most such pixels for the object) is 0.15 x 160 = 24
    grey levels off at the best gain 0.8 (> OBJECT_TOL 12): occluded. Where the photo is 0.85 x or 1.2 x
    the colour, the gain explains it: visible. The background is far from all of them."""
    assert GAIN_RANGE == (0.8, 1.25) and OBJECT_TOL == 12.0
    h, w = 30, 45
    pred = np.broadcast_to(np.array([160.0, 140.0, 120.0], np.float32), (h, w, 3)).copy()
    photo = pred.copy()
    photo[:, :15] *= 0.65                       # the occluder
    photo[:, 15:30] *= 0.85                     # the object in shadow
    photo[:, 30:] *= 1.2                        # the object lit brighter
    background = np.broadcast_to(np.array([40.0, 60.0, 200.0], np.float32), (h, w, 3)).copy()
    region = np.ones((h, w), bool)
    occ = occluded_mask(photo, background, pred, region, region)
    assert occ[:, :15].all() and not occ[:, 15:].any()


# --- issue 15, session 8: something standing in front of a standing object; the slivers a removal leaves ---

_VIEWS = {"a": (25.0, 0.0), "b": (40.0, 60.0), "c": (10.0, -60.0)}   # per camera: turn (deg), shift (mm)


def _standing_frames(paint_a, painted=range(8), face_rgb=FACE_RGB):
    """Three cameras looking at the same box, which never moves (so in each camera its pixels are covered in
    every frame and the background model there is the median of all frames, i.e. whatever stands there).
    ``paint_a(img, face) -> (img, hidden)`` alters camera a's photos the same way in the frames ``painted``
    (hidden: the box pixels truly hidden there); ``face_rgb``: the colour of each triangle. Returns (frames,
    {camera: (visible, amodal)} at full resolution, in camera a that of the painted frames)."""
    rng = np.random.default_rng(11)
    work = scaled_camera(CAM, SCALE)
    frames, truth = [], {}
    for cam, (ang, dx) in _VIEWS.items():
        room = _room(rng)
        T = make_T(cv2.Rodrigues(np.array([0.5, np.radians(ang), 0.2]))[0], [dx, 0.0, 1800.0])
        _, face = face_image(CAM, BOX, T)
        plain = room.copy()
        on = face >= 0
        plain[on] = face_rgb[face[on]]
        base, hidden = plain, np.zeros(on.shape, bool)
        if cam == "a":
            base, hidden = paint_a(plain.copy(), face)
        truth[cam] = (on & ~hidden, on)
        for k in range(8):
            img = base if cam == "a" and k in painted else plain
            img = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
            small = cv2.resize(img, (work.width, work.height), interpolation=cv2.INTER_AREA)
            frames.append(FrameInput((cam, k), cam, work, (lambda s=small: s), ("box",), (BOX,), (T,)))
    return frames, truth


def _found(found, cam, k):
    return occluded_pixels(found[(cam, k)], "box", 0, 0, (H, W), None)


def test_a_rectangle_standing_in_front_of_a_standing_box_in_one_camera_is_found_from_the_other_two():
    """A grey rectangle stands in front of the box in camera a in every frame, across the box's outline (the
    forklift parked in front of box_2 in the occluders studio's cam07). Camera a alone cannot tell: its
    background model there is the rectangle. Cameras b and c see the box's triangles in their own colours:
    camera a's background disagrees with that look where the rectangle is, so there the background match
    explains nothing and the photo, which is not the box as b and c see it, is an occluder. (Before session 8
    nothing was found in any frame: the background explained the rectangle.) Nothing is found in b and c,
    nor in camera a outside the rectangle."""
    x0, y0, x1, y1 = 120, 60, 175, 240                                  # crosses the box from top to bottom

    def paint(img, face):
        hidden = np.zeros(face.shape, bool)
        hidden[y0:y1, x0:x1] = face[y0:y1, x0:x1] >= 0
        img[y0:y1, x0:x1] = (96, 96, 96)
        return img, hidden

    frames, truth = _standing_frames(paint)
    found = detect_occluders(frames)
    vis, amodal = truth["a"]
    want = amodal & ~vis
    assert want.sum() > 2000 and (want & ~cv2.erode(amodal.astype(np.uint8), np.ones((3, 3))).astype(bool)).any()
    for k in range(8):
        got = _found(found, "a", k) & amodal
        assert (got & want).sum() / (got | want).sum() >= 0.8, (k, (got & want).sum(), got.sum(), want.sum())
        for cam in ("b", "c"):
            assert _found(found, cam, k).sum() <= 4


def test_a_patch_inside_a_standing_box_that_one_camera_sees_differently_is_not_an_occluder():
    """Camera a sees a darker patch inside one side of the box in every frame, away from its outline (a
    shadow inside a crate, or a sticker only it sees): its background there disagrees with the look from b
    and c just as a standing occluder's does, but nothing in front of an object stays inside its outline, so
    the background still explains it: nothing is found."""
    def paint(img, face):
        on = face >= 0
        inner = cv2.erode(on.astype(np.uint8), np.ones((31, 31), np.uint8)) > 0
        ys, xs = np.nonzero(inner)
        cy, cx = int(np.median(ys)), int(np.median(xs))
        patch = np.zeros(on.shape, bool)
        patch[cy - 12:cy + 12, cx - 12:cx + 12] = True
        patch &= inner
        assert patch.sum() > 300
        img[patch] = (img[patch] * 0.6).astype(np.uint8)
        return img, np.zeros(on.shape, bool)

    frames, _ = _standing_frames(paint)
    found = detect_occluders(frames)
    for k in range(8):
        for cam in _VIEWS:
            assert _found(found, cam, k).sum() <= 4, (cam, k)


def test_what_a_removal_leaves_along_the_outline_goes_with_it():
    """without_slivers keeps whole the components that survive an erosion by one working pixel (3 x 3 output
    px at scale 1, 5 x 5 at scale 0.5), and drops those it takes whole."""
    m = np.zeros((40, 60), bool)
    m[5:20, 5:25] = True                        # a visible part: kept whole, corners too
    m[30, 5:55] = True                          # a 1 px sliver along an outline
    m[34:37, 5:55] = True                       # 3 px: more than a working pixel at scale 1, less at 0.5
    out = without_slivers(m, 1.0)
    assert (out == (m & (np.arange(40) != 30)[:, None])).all()
    out = without_slivers(m, 0.5)
    want = np.zeros_like(m)
    want[5:20, 5:25] = True
    assert (out == want).all()
    assert not without_slivers(np.zeros((4, 4), bool), 0.5).any()


# --- issue 15, session 9: the standing map in chunks; the chroma test; an occluder's neighbouring frames ---

def _standing_case(n_frames: int, h: int = 48, w: int = 64):
    """A camera whose every pixel two standing objects cover in every frame (p left, q right, each showing
    one of 6 triangles per 8 x 8 block, a different one each frame); the background is the triangles' look
    elsewhere, except in a rectangle where something stands (30 grey levels brighter in one channel).
    Returns (background, bg_known, rasters, elsewhere, the rectangle's mask)."""
    from multilog_bpy.dataset.occluders import FrameObjects

    rng = np.random.default_rng(3)
    look = {n: rng.uniform(60, 180, (6, 3)).astype(np.float32) for n in "pq"}
    rasters, plain = [], []
    index = np.where(np.arange(w)[None, :] < w // 2, 0, 1).astype(np.int16).repeat(h, 0)
    for _ in range(n_frames):
        face = cv2.resize(rng.integers(0, 6, (h // 8, w // 8)).astype(np.uint8), (w, h),
                          interpolation=cv2.INTER_NEAREST).astype(np.int32)
        rasters.append(FrameObjects(index, face, ("p", "q")))
        plain.append(np.where((index == 0)[..., None], look["p"][face], look["q"][face]))
    background = np.median(np.stack(plain), 0).astype(np.float32)
    rect = np.zeros((h, w), bool)
    rect[10:30, 20:44] = True
    background[rect, 2] += 30
    elsewhere = {n: (look[n], np.ones(6, bool), np.full(6, 1.0, np.float32)) for n in "pq"}
    return background, np.zeros((h, w), bool), rasters, elsewhere, rect


def test_the_standing_map_in_chunks_is_the_map_in_one_piece_and_its_memory_does_not_grow_with_the_frames():
    """standing_map takes its medians over the frames a chunk of pixels at a time: the same map at any chunk
    size (24 pairs: two pixels at a time; 1000; all at once), the standing rectangle exactly; and its peak memory
    with a chunk of 4096 pairs stays under a fifth of the one-piece peak of 120 frames x 3072 pixels
    (16 bytes a pair: 5.9 MB, what session 8's code stacked)."""
    import tracemalloc

    from multilog_bpy.dataset.occluders import standing_map

    bg, known, rasters, elsewhere, rect = _standing_case(12)
    whole = standing_map(bg, known, rasters, elsewhere, chunk=10 ** 9)
    np.testing.assert_array_equal(whole, rect)
    for chunk in (24, 1000, None):
        np.testing.assert_array_equal(standing_map(bg, known, rasters, elsewhere, chunk=chunk), whole)
    bg, known, rasters, elsewhere, rect = _standing_case(120)
    peaks = {}
    for chunk in (10 ** 9, 4096):
        tracemalloc.start()
        got = standing_map(bg, known, rasters, elsewhere, chunk=chunk)
        peaks[chunk] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        np.testing.assert_array_equal(got, rect)
    assert peaks[10 ** 9] > 120 * 48 * 64 * 16 and peaks[4096] < peaks[10 ** 9] / 5, peaks


_TAN = np.array([[90, 100, 108]], np.float64) * np.array([0.94, 0.97, 1.0, 1.03, 1.06, 1.09])[:, None]
TAN_RGB = _TAN.astype(np.uint8)[_SIDE]     # a tan box (BGR), each side a little brighter than the last
GREY_RECT = (120, 60, 175, 240)            # grey (100, 100, 100): 9.9 off tan after the gain, but of another hue


def _grey_rect(img, face):
    x0, y0, x1, y1 = GREY_RECT
    hidden = np.zeros(face.shape, bool)
    hidden[y0:y1, x0:x1] = face[y0:y1, x0:x1] >= 0
    img[y0:y1, x0:x1] = (100, 100, 100)
    return img, hidden


def test_a_grey_thing_parked_before_a_tan_box_is_standing_by_its_hue_where_the_box_was_seen_without_it(
        monkeypatch):
    """A grey rectangle stands in front of a tan box in camera a in frames 0-5 of 8 (so the background
    there, the median of all frames, is the rectangle); cameras b and c see the box. Grey (100, 100, 100)
    against tan (90, 100, 108) x the side's brightness is 9.9 off after the best gain, under STANDING_TOL
    (12): by grey levels it is the box in a shadow, and the standing map had nothing there (checked below
    with STANDING_CHROMA 0). The residual's spread over the channels is 18: the map finds the rectangle's
    part over the box, since frames 6 and 7 show the box as b and c see it. Nothing in b and c."""
    import multilog_bpy.dataset.occluders as occ_mod
    from multilog_bpy.dataset.occluders import standing_maps

    frames, truth = _standing_frames(_grey_rect, painted=range(6), face_rgb=TAN_RGB)
    vis, amodal = truth["a"]
    work = scaled_camera(CAM, SCALE)
    small = lambda m: cv2.resize(m.astype(np.uint8), (work.width, work.height),  # noqa: E731
                                 interpolation=cv2.INTER_NEAREST) > 0
    want = small(cv2.erode((amodal & ~vis).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
    near = small(cv2.dilate((amodal & ~vis).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
    assert want.sum() > 400
    maps = standing_maps(frames)
    assert (maps["a"] & want).sum() >= 0.9 * want.sum(), ((maps["a"] & want).sum(), want.sum())
    assert (maps["a"] & ~near).sum() <= 4
    assert maps["b"].sum() <= 4 and maps["c"].sum() <= 4
    monkeypatch.setattr(occ_mod, "STANDING_CHROMA", 0.0)
    assert (standing_maps(frames)["a"] & want).sum() <= 0.05 * want.sum()


def test_a_box_side_that_one_camera_sees_greyer_in_every_frame_is_not_standing_by_its_hue():
    """The same grey over the tan box in camera a, but in all 8 frames: no frame shows the box there as b and
    c see it, so a difference of hue alone is how camera a sees that side (the studio's klt_3 in cam04, paler
    and greyer there than elsewhere: its 20 views were flagged without this proviso), not a thing standing."""
    from multilog_bpy.dataset.occluders import standing_maps

    frames, _ = _standing_frames(_grey_rect, painted=range(8), face_rgb=TAN_RGB)
    maps = standing_maps(frames)
    assert all(m.sum() <= 4 for m in maps.values()), {c: int(m.sum()) for c, m in maps.items()}


def test_what_survives_the_opening_takes_back_its_thin_parts_and_a_lone_thin_line_still_goes():
    """occluded_mask opens its occluded pixels (specks and thin lines along edges go); a component that
    survives takes back the pixels of its connected component that the opening took: a 10 x 10 body with a
    1 px arm 15 px long (a person's arm, the forklift's mast seen edge on) is found whole, where the opening
    alone left the arm (before session 9: 15 px missed). A lone 1 px line 20 px long still goes."""
    h, w = 40, 60
    pred = np.broadcast_to(np.array([160.0, 140.0, 120.0], np.float32), (h, w, 3)).copy()
    photo = pred.copy()
    body = np.zeros((h, w), bool)
    body[5:15, 5:15] = True
    arm = np.zeros((h, w), bool)
    arm[9, 15:30] = True
    line = np.zeros((h, w), bool)
    line[30, 20:40] = True
    photo[body | arm | line] = (40.0, 200.0, 60.0)
    background = np.broadcast_to(np.array([90.0, 60.0, 200.0], np.float32), (h, w, 3)).copy()
    region = np.ones((h, w), bool)
    occ = occluded_mask(photo, background, pred, region, region)
    assert occ[body].all() and occ[arm].all()
    assert not occ[25:].any()
    assert not (occ & ~cv2.dilate((body | arm).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)).any()


@pytest.mark.parametrize("moving", [False, True])
def test_the_edge_band_of_a_half_resolution_detection_is_decided_again_on_the_sharp_full_resolution_photo(moving):
    """The detection runs at half resolution, so the rectangle's sharp full-resolution edge (x = 135: in the
    middle of working pixel 67) and its blurred fringe put a working pixel of error all round it. The
    band one working pixel each side of the found edge is decided again on the full-resolution photo
    (refine_band: nearer to the surely occluded or to the surely visible pixels around it): IoU of the
    found pixels with the truly hidden ones 0.869 -> 0.964 (static box) and 0.845 -> 0.928 (moving box),
    wrongly removed 359 -> 64 and 513 -> 205 px of 2615 and 2902 hidden (measured). remove_occluded does
    it when the writer hands it the photo; a photo it cannot read so (16-bit) leaves the detection as it was."""
    from multilog_bpy.dataset.annotate.occluding import remove_occluded
    from multilog_bpy.dataset.occluders import refine_band
    from multilog_bpy.dataset.types import InstanceRender, MaskCrop

    photos: dict = {}
    frames, truth = _frames(moving, {2: (135, 70, 170, 200)}, photos)
    occ = detect_occluders(frames)[2]
    vis, amodal = truth[2]
    want = amodal & ~vis

    def iou(a):
        return (a & want).sum() / (a | want).sum()

    before = occluded_pixels(occ, "box", 0, 0, (H, W), None) & amodal
    after = refine_band(before, amodal, photos[2], SCALE) & amodal
    assert iou(before) <= 0.87 and iou(after) >= 0.92, (iou(before), iou(after))
    assert (after & ~want).sum() <= 0.45 * (before & ~want).sum()
    assert not (after ^ before)[~(cv2.dilate(before.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)].any()
    # the writer's path: the instance's crop, with and without the photo
    ys, xs = np.nonzero(amodal)
    x0, y0 = xs.min(), ys.min()
    crop = MaskCrop(x0, y0, amodal[y0:ys.max() + 1, x0:xs.max() + 1], H, W)
    inst = InstanceRender(obj_name="box", obj_id=1, T_cam_obj=frames[2].T_cam_objs[0], mask=crop, mask_visib=crop,
                          px_count_all=int(amodal.sum()), bbox_obj=(0, 0, 1, 1))

    def left(photo, raw_xy=None):
        (out,), (entry,) = remove_occluded([inst], occ, raw_xy, photo)
        m = out.visib_crop.full()
        assert entry["flags"] == ["untracked_occluder"] and entry["px_occluded"] == (amodal & ~m).sum()
        return (m & vis).sum() / (m | vis).sum()

    assert left(photos[2]) >= left(None) + 0.02
    # an output image resampled from the raw one (here by the identity maps): the photo follows the maps
    identity = tuple(a.astype(np.float32) for a in np.meshgrid(np.arange(W), np.arange(H)))
    assert left(photos[2], identity) == left(photos[2])
    assert left(photos[2].astype(np.uint16) * 257) == left(None)


def test_a_strip_of_the_object_seen_between_two_parts_of_an_occluder_is_not_closed_over():
    """Issue 15, session 12: two magenta bars (the forklift's posts) in front of a grey-blue object leave a
    strip of it 3 px wide between them, which the photo shows as the object: the closing that fills the gaps of
    the occluded pixels keeps it visible (CLOSE_PX, a 3 px cross, does not reach across; CLOSE_BG_PX's 5 px
    ellipse does, but the strip looks like the object). A gap of 2 px is still filled, and so is one of 4 px
    that looks like the background (the occluder's texture). The 5 px ellipse of before filled the strip."""
    h, w = 40, 120
    obj = np.array([150.0, 110.0, 90.0], np.float32)
    bg_col = np.array([40.0, 200.0, 60.0], np.float32)
    pred = np.broadcast_to(obj, (h, w, 3)).copy()
    background = np.broadcast_to(bg_col, (h, w, 3)).copy()
    photo = pred.copy()
    bars = np.zeros((h, w), bool)
    bars[:, 5:20] = bars[:, 23:38] = True        # a 3 px strip of the object at columns 20-22
    bars[:, 40:55] = bars[:, 57:72] = True       # a 2 px gap at columns 55-56
    bars[:, 80:95] = bars[:, 99:114] = True      # a 4 px gap at columns 95-98 that shows the background
    photo[bars] = (210.0, 40.0, 200.0)
    photo[:, 95:99] = bg_col
    region = np.ones((h, w), bool)
    occ = occluded_mask(photo, background, pred, region, region)
    assert occ[:, 5:20].all() and occ[:, 23:38].all() and occ[:, 40:72].all() and occ[:, 80:114].all()
    assert not occ[:, 20:23].any(), occ[:, 20:23].sum()
    assert not occ[:, :5].any() and not occ[:, 72:80].any() and not occ[:, 114:].any()
