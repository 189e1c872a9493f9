"""The evidence core: edges, background, occluding contours and scores against hand-built cases."""

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from multilog_bpy.camera import Camera
from multilog_bpy.errors import InputError
from multilog_bpy.evidence import (
    ContourMesh,
    build_background,
    chamfer,
    contour_of,
    edge_map,
    foreground,
    foreground_agreement,
    image_edges,
    mask_edges,
    outline_band,
    robust_weights,
    signed_residuals,
    visible_on_outline,
)
from multilog_bpy.mesh import box_mesh
from multilog_bpy.transforms import T_from_euler
from multilog_bpy.tuning.silhouette import Projector, render_silhouette


def square(shape, x0, y0, s):
    m = np.zeros(shape, bool)
    m[y0:y0 + s, x0:x0 + s] = True
    return m


def test_nearest_lookup_matches_brute_force():
    rng = np.random.default_rng(0)
    pts = rng.uniform([0, 0], [79.4, 59.4], size=(50, 2))
    nrm = rng.normal(size=(50, 2))
    em = edge_map(pts, nrm, (60, 80))
    # one point per rounded pixel (the first kept), unit normals
    assert len(em) == len({(int(np.floor(x + .5)), int(np.floor(y + .5))) for x, y in pts})
    assert np.allclose(np.linalg.norm(em.normals, axis=1), 1.0)
    q = rng.uniform([0, 0], [79, 59], size=(500, 2))
    idx = em.lookup(q)
    pix = np.floor(q + 0.5)
    ref = cKDTree(np.floor(em.points_px + 0.5)).query(pix)[0]
    got = np.linalg.norm(np.floor(em.points_px[idx] + 0.5) - pix, axis=1)
    assert np.all(got <= ref * 1.03 + 1e-6)  # the nearest edge pixel (OpenCV's 5x5 transform: within 3 %)
    assert np.mean(got <= ref + 1e-6) > 0.9
    assert np.allclose(em.dist_px[pix[:, 1].astype(int), pix[:, 0].astype(int)], ref, rtol=0.03)
    assert em.lookup(np.array([[-3.0, 5.0], [np.nan, 1.0]])).tolist() == [-1, -1]


def test_mask_edges_are_half_pixel_midpoints():
    m = square((40, 50), 10, 12, 20)  # columns 10..29, rows 12..31
    em = mask_edges(m)
    assert len(em) == 4 * 20 - 1  # the top-left corner's two midpoints share pixel (10, 12): one kept
    left = em.points_px[np.isclose(em.normals[:, 0], -1)]
    right = em.points_px[np.isclose(em.normals[:, 0], 1)]
    assert np.allclose(left[:, 0], 9.5) and np.allclose(right[:, 0], 29.5)
    top = em.points_px[np.isclose(em.normals[:, 1], -1)]
    assert np.allclose(top[:, 1], 11.5)
    # an invalid region removes its boundary
    valid = np.ones_like(m)
    valid[:, :20] = False
    assert not np.any(mask_edges(m, valid).points_px[:, 0] < 20)


@pytest.mark.parametrize("d", [1, 3, 5])
def test_shifted_silhouette_scores_worse_by_a_known_amount(d):
    s = 40
    truth = square((100, 120), 30, 30, s)
    shifted = square((100, 120), 30 + d, 30, s)
    em = mask_edges(truth)
    # foreground agreement: IoU of two s x s squares offset by d along x = (s - d) / (s + d)
    fa = foreground_agreement(shifted, truth)
    assert fa.iou == pytest.approx((s - d) / (s + d))
    assert fa.precision == pytest.approx((s - d) / s)
    assert foreground_agreement(truth, truth).iou == 1.0
    # the contour: the left and right sides' point-to-line residuals are exactly +-d (outward normals:
    # the shifted left side lies inside the true square, the right side outside)
    pts, nrm = contour_of(shifted)
    r, ok = signed_residuals(pts, em, max_px=10)
    mid = (pts[:, 1] > 35) & (pts[:, 1] < 65)
    sides = mid & (np.abs(nrm[:, 0]) == 1)
    assert ok[sides].all()
    assert np.allclose(np.abs(r[sides]), d)
    assert np.allclose(r[sides & (nrm[:, 0] < 0)], -d)  # left side: d px inside the true square (normals point out)
    # top/bottom points away from the corners lie on the true edges
    tb = (np.abs(nrm[:, 1]) == 1) & (pts[:, 0] > 30 + d + 1) & (pts[:, 0] < 30 + s - 2)
    assert np.allclose(r[tb], 0)
    # the chamfer score is the mean distance to the nearest true edge point (an independent brute force)
    ref = cKDTree(em.points_px).query(pts)[0]
    sc = chamfer(pts, em, max_px=10)
    assert sc.mean_px == pytest.approx(ref.mean(), abs=0.02)  # lookup by pixel: near the exact nearest
    # hand bound: the vertical sides (half the contour) are d away, the rest on their edges but near the corners
    assert d / 2 * (1 - 4 * d / (2 * s)) <= sc.mean_px <= d / 2 + d * 4 * d / (4 * s)
    # the truth against itself: 0 but for the corner point that shares its pixel (0.707 px off, 1 of 160)
    assert chamfer(contour_of(truth)[0], em).mean_px == pytest.approx(np.sqrt(0.5) / 160)
    assert chamfer(pts, em).mean_px > chamfer(contour_of(square((100, 120), 30 + d - 1, 30, s))[0], em).mean_px


def step_image(x_edge, shape=(40, 60), dark=0.02, bright=0.8):
    """A vertical step edge at x = x_edge (px, pixel centres at integers), area-sampled in linear light
    (``dark``, ``bright`` in 0..1) and sRGB-encoded, as a renderer or a camera writes it."""
    H, W = shape
    x = np.arange(W)
    cover = np.clip(x + 0.5 - x_edge, 0, 1)  # share of each pixel right of the edge
    lin = dark + (bright - dark) * cover
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    return np.repeat(np.round(srgb * 255)[None], H, 0).astype(np.uint8)


@pytest.mark.parametrize("x_edge", [25.5, 25.8, 26.2])
def test_image_edges_are_subpixel(x_edge):
    # without linearising, the encoded mix of a cut pixel is brighter than halfway: the edge moves dark-wards
    # (an edge on a pixel border cuts no pixel: no bias)
    biased = np.median(image_edges(step_image(x_edge), linear=False).points_px[:, 0])
    if x_edge % 1 == 0.5:
        assert biased == pytest.approx(x_edge, abs=0.05)
    else:
        assert biased < x_edge - 0.12
    em = image_edges(step_image(x_edge), linear=True)
    inner = (em.points_px[:, 1] > 5) & (em.points_px[:, 1] < 34)
    assert inner.sum() >= 25
    assert np.allclose(em.points_px[inner, 0], x_edge, atol=0.12)
    assert np.allclose(em.normals[inner], [1.0, 0.0], atol=1e-6)  # towards the bright side
    # a query 2 px left of the edge has residual -2 (normal points right)
    r, ok = em.residuals(np.array([[x_edge - 2.0, 20.0]]))
    assert ok[0] and r[0] == pytest.approx(-2.0, abs=0.12)


def test_image_edges_flat_image_has_none():
    em = image_edges(np.full((20, 30, 3), 128, np.uint8))
    assert len(em) == 0
    assert np.all(np.isinf(em.dist_px))
    assert em.residuals(np.array([[3.0, 4.0]]))[1].tolist() == [False]


def test_background_from_moving_object_frames():
    rng = np.random.default_rng(1)
    room = rng.integers(0, 255, size=(30, 40, 3), dtype=np.uint8)
    frames, covered = [], []
    for k in range(5):
        f = room.copy()
        obj = square((30, 40), 5 + 6 * k, 10, 8)
        f[obj] = (255, 0, 255)
        f[0:5, 0:5] = (10, 20, 30)  # a "static object", covered in every frame
        frames.append(f)
        cov = cv2.dilate(obj.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        cov[0:6, 0:6] = True
        covered.append(cov)
    bg = build_background(frames, covered)
    free = bg.valid()
    assert free.sum() > 0.9 * (30 * 40 - 36)
    assert np.array_equal(bg.image[free], room[free])
    assert np.all(bg.n_free[0:5, 0:5] == 0)
    assert np.all(bg.image[0:5, 0:5] == (10, 20, 30))  # never free: the median of all frames
    fg, valid = foreground(frames[2], bg, open_px=0)
    obj = square((30, 40), 17, 10, 8)
    assert np.array_equal(fg, obj & valid)
    assert not fg[0:5, 0:5].any() and not valid[0:5, 0:5].any()
    # without cover masks the median is still the room where the object passes in < half the frames
    bg2 = build_background(frames)
    assert np.all(bg2.n_free == 5)
    with pytest.raises(InputError, match="frame 1"):
        build_background([room, room[:10]])
    with pytest.raises(InputError, match="2 cover masks for 1 frames"):
        build_background([room], [covered[0], covered[1]])


def test_background_only_where_asked_is_the_whole_models_there():
    """``where``: the same medians and free counts there as the whole image's model, by hand at one pixel
    (odd and even free counts, a pixel never free), unknown (``n_free`` 0, image 0) elsewhere; chunks of any
    size give the same model."""
    rng = np.random.default_rng(4)
    frames = [rng.integers(0, 256, (23, 31, 3), dtype=np.uint8) for _ in range(7)]
    covered = [rng.random((23, 31)) < 0.4 for _ in range(7)]
    covered[0][5, 6] = covered[1][5, 6] = covered[2][5, 6] = False
    for c in covered[3:]:
        c[5, 6] = True                                        # free in frames 0-2: the middle of three
    for c in covered:
        c[7, 8] = True                                        # never free: the median of all seven
    where = rng.random((23, 31)) < 0.5
    where[5, 6] = where[7, 8] = True
    full = build_background(frames, covered)
    part = build_background(frames, covered, where=where, rows_per_chunk=3)
    assert np.array_equal(part.image[where], full.image[where]) and np.array_equal(part.n_free[where],
                                                                                   full.n_free[where])
    assert not part.n_free[~where].any() and not part.image[~where].any() and not part.valid()[~where].any()
    assert np.array_equal(full.image[5, 6], np.sort([f[5, 6] for f in frames[:3]], axis=0)[1])
    assert full.n_free[5, 6] == 3 and full.n_free[7, 8] == 0
    assert np.array_equal(full.image[7, 8], np.sort([f[7, 8] for f in frames], axis=0)[3])
    for chunk in (1, 5, 100):
        other = build_background(frames, covered, rows_per_chunk=chunk)
        assert np.array_equal(other.image, full.image) and np.array_equal(other.n_free, full.n_free)
    with pytest.raises(InputError, match="where to model"):
        build_background(frames, covered, where=where[:5])


def test_background_median_of_even_count():
    a = np.zeros((2, 2, 3), np.uint8)
    b = np.full((2, 2, 3), 11, np.uint8)
    bg = build_background([a, b])
    assert np.all(bg.image == 6)  # (0 + 11 + 1) // 2


K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])


def test_box_contour_lies_on_the_silhouette_outline():
    cam = Camera("c", 640, 480, K)
    mesh = box_mesh([300.0, 200.0, 150.0])
    T_cam_obj = T_from_euler("xyz", [25, -35, 10], [40.0, -20.0, 2500.0])
    cm = ContourMesh.from_mesh(mesh)
    assert cm.n_edges == 18  # 12 box edges + 6 face diagonals
    assert np.all(cm.opposite >= 0)  # closed
    e = cm.contour_edges(T_cam_obj)
    proj = Projector.for_camera(cam)
    ends = proj.project(np.stack([cm.vertices_mm[cm.edges[e, 0]], cm.vertices_mm[cm.edges[e, 1]]]).reshape(-1, 3)
                        @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]).reshape(2, -1, 2)
    pts, src = cm.sample(e, np.linalg.norm(ends[0] - ends[1], axis=1), step_px=1.0)
    uv = proj.project(pts @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3])
    # a convex body's occluding contour is the convex hull of its projected vertices
    vv = proj.project(cm.vertices_mm @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3])
    hull = cv2.convexHull(vv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    d = np.array([abs(cv2.pointPolygonTest(hull.astype(np.float32), (float(x), float(y)), True)) for x, y in uv])
    assert d.max() < 1e-3
    # and covers it: the hull's perimeter / 1 px step points
    perimeter = cv2.arcLength(hull.astype(np.float32), True)
    assert len(uv) >= perimeter - 1
    sil = render_silhouette(cam, mesh, T_cam_obj)
    assert visible_on_outline(uv, outline_band(sil)).mean() > 0.99
    # the silhouette's own pixel contour agrees with the projected contour to within half a pixel
    em = mask_edges(sil)
    assert np.median(np.abs(em.residuals(uv, max_px=3)[0])) < 0.5


def test_open_mesh_border_is_contour():
    from multilog_bpy.mesh import Mesh

    quad = Mesh(np.array([[0, 0, 0], [100, 0, 0], [100, 100, 0], [0, 100, 0]], float), np.array([[0, 1, 2], [0, 2, 3]]))
    cm = ContourMesh.from_mesh(quad)
    T = T_from_euler("xyz", [10, 0, 0], [0, 0, 1000.0])
    assert sorted(cm.contour_edges(T).tolist()) == sorted(np.flatnonzero(cm.opposite[:, 1] < 0).tolist())
    assert len(cm.contour_edges(T)) == 4


def test_robust_weights():
    w = robust_weights(np.array([0.0, 2.0, -2.0, 20.0]), 2.0)
    assert w.tolist() == pytest.approx([1.0, 0.5, 0.5, 1 / 101])


def _textured(shape=(151, 203), seed=3):
    """A photo-like BGR image: blurred colour noise (edges of every strength everywhere) and two boxes."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, shape + (3,)).astype(np.float32), (0, 0), 2.0)
    img = np.clip((img - img.mean()) * 4 + 128, 0, 255).astype(np.uint8)
    img[30:80, 40:90] = (30, 200, 60)
    img[90:140, 120:200] = (220, 40, 40)
    return img


def test_edges_in_regions_have_the_whole_images_gradients_inside_them():
    """The QA finds edges only near its instances (``image_edges(regions=...)``): inside each box (and one
    pixel around it, for the thinning) the gradients are the whole image's to the last bit, for a box away
    from the borders at an odd column, one on the right and bottom borders and one on the left and top;
    outside them 0."""
    from multilog_bpy.evidence.edges import _gradients, _region_gradients, _sobel_gradients

    img = _textured()
    H, W = img.shape[:2]
    boxes = [(37, 21, 121, 93), (151, 99, W + 5, H + 5), (-4, -3, 30, 25)]
    fx, fy = _sobel_gradients(img, 1.0, False)
    rx, ry = _region_gradients(img, 1.0, False, boxes)
    near = np.zeros((H, W), bool)
    for x0, y0, x1, y1 in boxes:
        near[max(y0 - 1, 0):y1 + 1, max(x0 - 1, 0):x1 + 1] = True
    assert np.array_equal(rx[near], fx[near]) and np.array_equal(ry[near], fy[near])
    assert not rx[~near].any() and not ry[~near].any()
    # the 1/8 scale of _gradients is exact (a power of two)
    gx, _ = _gradients(img, 1.0, False)
    assert np.array_equal(gx * 8, fx)


def test_edges_in_regions_equal_the_whole_images_but_for_weak_edges_joined_outside():
    """Strong edges inside a box are the whole image's (the same sub-pixel points, normals, strengths);
    Canny's hysteresis is the one difference: a weak edge (here a 19-level step, ~6 levels/px after the
    blur, between the thresholds 3 and 8) is kept over the whole image because it continues a strong one
    (a step of 60 levels fading to it) above the box, and dropped inside the box, where it joins no strong
    edge."""
    img = np.full((80, 60, 3), 100, np.uint8)
    img[8:60, 12:30] = 160                                     # strong square
    step = np.interp(np.arange(80), [30, 50], [60, 19])        # a step strong above, fading to weak below
    img[:, 40:] = (100 + np.round(step))[:, None, None].astype(np.uint8)
    box = (5, 52, 58, 78)
    full = image_edges(img)
    part = image_edges(img, regions=[(0, 0, 36, 70), box])
    x, y = full.points_px[:, 0], full.points_px[:, 1]
    in_square = (x < 33) & (y < 66)
    px, py = part.points_px[:, 0], part.points_px[:, 1]
    p_square = (px < 33) & (py < 66)
    assert in_square.sum() > 100
    for f in ("points_px", "normals", "strength"):
        assert np.array_equal(getattr(full, f)[in_square], getattr(part, f)[p_square])
    weak_full = (np.abs(x - 39.5) < 1) & (y > 55) & (y < 75)
    weak_part = (np.abs(px - 39.5) < 1) & (py > 55) & (py < 75)
    assert weak_full.sum() == 19 and weak_part.sum() == 0       # every row 56..74, and none
