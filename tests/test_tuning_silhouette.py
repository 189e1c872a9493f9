"""The CPU silhouette rasteriser: exact pixel sets, union of triangles, clipping, distortion."""

import subprocess
import sys

import cv2
import numpy as np
import pytest

from multilog_bpy.camera import Camera
from multilog_bpy.errors import GeometryError
from multilog_bpy.mesh import box_mesh
from multilog_bpy.transforms import T_from_euler, invert_T
from multilog_bpy.tuning.silhouette import (
    Projector,
    SilhouetteMesh,
    clip_near,
    prepare_mesh,
    project_clamped,
    rasterize_triangles,
    render_silhouette,
    subdivide,
)
from multilog_bpy.tuning.synthetic import _reference_silhouette, look_at, pallet_mesh

K = np.array([[1000.0, 0.0, 320.0], [0.0, 1000.0, 240.0], [0.0, 0.0, 1.0]])


def rect_tris(x0, y0, x1, y1):
    return np.array([[[x0, y0], [x1, y0], [x1, y1]], [[x0, y0], [x1, y1], [x0, y1]]], dtype=np.float64)


def test_rectangle_exact_pixels():
    # Pixel centres inside [10.2, 30.6] x [20.7, 40.1]: columns 11..30, rows 21..40 (hand-derived).
    m = rasterize_triangles(rect_tris(10.2, 20.7, 30.6, 40.1), (0, 0, 64, 48))
    expected = np.zeros((48, 64), bool)
    expected[21:41, 11:31] = True
    assert np.array_equal(m, expected)


def test_union_not_even_odd_and_any_winding():
    # Two overlapping squares (one wound backwards): the overlap must stay filled.
    a = rect_tris(5.5, 5.5, 25.5, 25.5)
    b = rect_tris(15.5, 15.5, 35.5, 35.5)[:, ::-1]
    m = rasterize_triangles(np.concatenate([a, b]), (0, 0, 40, 40))
    assert m.sum() == 2 * 400 - 100  # 20x20 each, 10x10 overlap
    assert m[20, 20]


def test_region_crop_and_border_straddling():
    rng = np.random.default_rng(1)
    tri = rng.uniform(-200, 700, (60, 3, 2))
    full = rasterize_triangles(tri, (-300, -300, 900, 900))
    crop = rasterize_triangles(tri, (0, 0, 640, 480))  # many triangles cross the border
    assert np.array_equal(crop, full[300:780, 300:940])
    part = rasterize_triangles(tri, (100, 50, 260, 170))
    assert np.array_equal(part, full[350:470, 400:560])
    assert rasterize_triangles(tri, (5, 5, 5, 9)).shape == (4, 0)


def test_matches_point_in_triangle_at_pixel_centres():
    rng = np.random.default_rng(0)
    tri = rng.uniform(-50, 690, (150, 3, 2))
    ours = rasterize_triangles(tri, (0, 0, 640, 480))
    u, v = np.meshgrid(np.arange(640.0), np.arange(480.0))
    truth = np.zeros((480, 640), bool)
    for t in tri:  # exact centre sampling, triangle by triangle, either winding
        e = [(t[(k + 1) % 3, 0] - t[k, 0]) * (v - t[k, 1]) - (t[(k + 1) % 3, 1] - t[k, 1]) * (u - t[k, 0])
             for k in range(3)]
        truth |= ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))
    assert truth.sum() > 100000
    assert (ours != truth).sum() <= 2  # only float ties on an edge may differ
    ref = np.zeros((480, 640), np.uint8)
    for t in tri:  # OpenCV's fill also sets pixels its edges touch: a superset
        cv2.fillConvexPoly(ref, np.round(t * 256).astype(np.int32), 1, lineType=cv2.LINE_8, shift=8)
    assert not (ours & ~ref.astype(bool)).any()


def test_row_running_sums_are_numpys_cumsum_both_ways():
    """The rasteriser's row sums (OpenCV's integral over the flat array, float32) equal numpy's cumsum per
    row, also where hundreds of spans overlap, and the fallback for more spans than float32 counts exactly
    gives the same."""
    from multilog_bpy.tuning.silhouette import _row_prefix_positive

    rng = np.random.default_rng(4)
    h, w = 37, 53
    stride = w + 1
    rows = rng.integers(0, h, 5000)
    c0 = rng.integers(0, w, 5000)
    c1 = np.minimum(c0 + rng.integers(0, 20, 5000), w - 1)
    rows = np.r_[rows, np.full(300, 5)]             # 300 spans over one stretch of row 5
    c0, c1 = np.r_[c0, np.full(300, 10)], np.r_[c1, np.full(300, 12)]
    diff = np.bincount(rows * stride + c0, minlength=h * stride) - np.bincount(rows * stride + c1 + 1,
                                                                               minlength=h * stride)
    truth = np.cumsum(diff.reshape(h, stride), axis=1) > 0
    assert truth.any() and not truth.all()
    assert np.array_equal(_row_prefix_positive(diff, h, stride, len(rows)), truth)
    assert np.array_equal(_row_prefix_positive(diff, h, stride, 1 << 24), truth)     # numpy's path


def test_flat_edges_on_rows_and_stacked_triangles_match_point_in_triangle():
    """Triangles with a horizontal top or bottom edge exactly on a pixel row, and one triangle repeated 400
    times (counts beyond a byte), give exactly the pixel centres inside or on them."""
    rng = np.random.default_rng(5)
    tri = rng.uniform(-5, 70, (80, 3, 2))
    tri[:40, 1, 1] = tri[:40, 0, 1] = np.round(tri[:40, 0, 1])        # flat edges on rows
    tri[40:, 2, 1] = tri[40:, 1, 1] = np.round(tri[40:, 1, 1])
    tri = np.concatenate([tri, np.repeat(tri[:1], 400, axis=0)])
    ours = rasterize_triangles(tri, (0, 0, 64, 48))
    u, v = np.meshgrid(np.arange(64.0), np.arange(48.0))
    truth = np.zeros((48, 64), bool)
    for t in tri[:81]:
        e = [(t[(k + 1) % 3, 0] - t[k, 0]) * (v - t[k, 1]) - (t[(k + 1) % 3, 1] - t[k, 1]) * (u - t[k, 0])
             for k in range(3)]
        truth |= ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))
    assert truth.sum() > 1000
    assert (ours != truth).sum() <= 2  # only float ties on a slanted edge may differ


def test_projection_matches_opencv_and_never_folds_back():
    cam = Camera("c", 640, 480, K, [-0.3, 0.0, 0.0, 0.0, 0.0])
    proj = Projector.for_camera(cam)
    # r_d = r (1 - 0.3 r^2) peaks at r = 1/sqrt(0.9): the limit stays below it
    assert proj.r_limit < 1 / np.sqrt(0.9)
    rng = np.random.default_rng(2)
    p = rng.uniform([-300, -250, 500], [300, 250, 1500], (500, 3))
    uv_cv, _ = cam.project(p)
    inside = np.hypot(p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]) <= proj.r_limit
    assert inside.sum() > 400
    np.testing.assert_allclose(proj.project(p)[inside], uv_cv[inside], atol=1e-9)
    # A point at normalised radius 1.73 (60 deg off axis): OpenCV folds it into the image (r_d = 0.176),
    # we keep it out.
    far = np.array([[1730.0, 0.0, 1000.0]])
    uv_fold, _ = cam.project(far)
    assert 0 <= uv_fold[0, 0] < 640  # the polynomial brought it back into the image
    assert proj.project(far)[0, 0] > 640
    # radius keeps growing beyond the limit
    r = np.linspace(0.1, 5.0, 200)
    uv = project_clamped(cam, np.stack([r * 1000, np.zeros_like(r), np.full_like(r, 1000.0)], 1), proj.r_limit)
    assert np.all(np.diff(uv[:, 0]) > 0)


def test_near_plane_clipping_against_ray_casting():
    # A large triangle reaching behind the camera (pinhole): compare with per-pixel ray casting.
    cam = Camera("c", 640, 480, K)
    tri_cam = np.array([[-400.0, 300.0, 800.0], [500.0, 200.0, 1500.0], [-100.0, -50.0, -900.0]])
    mesh = SilhouetteMesh(tri_cam, np.array([[0, 1, 2]]))
    sil = render_silhouette(cam, mesh, np.eye(4))
    u, v = np.meshgrid(np.arange(640.0), np.arange(480.0))
    d = np.stack([(u - 320) / 1000, (v - 240) / 1000, np.ones_like(u)], -1)
    a, b, c = tri_cam
    n = np.cross(b - a, c - a)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (a @ n) / (d @ n)
        x = d * t[..., None]
        bary_ok = np.ones_like(t, bool)
        for p, q in ((a, b), (b, c), (c, a)):
            bary_ok &= (np.cross(q - p, x - p) @ n) >= 0
    truth = bary_ok & (t > 0)
    assert truth.sum() > 10000
    assert (sil != truth).sum() < 0.01 * truth.sum()
    # clip_near: a triangle wholly behind is dropped, one vertex behind gives two triangles
    assert len(clip_near(np.array([tri_cam * [1, 1, -1]]) - [0, 0, 2000])) == 0
    assert len(clip_near(tri_cam[None])) == 2
    two_behind = tri_cam.copy()
    two_behind[1, 2] = -10
    out = clip_near(two_behind[None])
    assert len(out) == 1 and np.all(out[:, :, 2] >= 1.0 - 1e-9)


def test_subdivide_keeps_surface_and_limits_edges():
    m = pallet_mesh()
    v, f = subdivide(m.vertices_mm, m.faces, 50.0)
    assert np.array_equal(v[:len(m.vertices_mm)], m.vertices_mm)
    tri = v[f]
    edges = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2)
    assert edges.max() <= 50.0 + 1e-9

    def area(t):
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()

    assert area(tri) == pytest.approx(area(m.vertices_mm[m.faces]), rel=1e-12)
    with pytest.raises(GeometryError):
        subdivide(m.vertices_mm, m.faces, 0.0)


def test_distorted_silhouette_matches_independent_reference():
    cam = Camera("c", 1296, 1024, [[1050.0, 0, 652.3], [0, 1048.0, 507.9], [0, 0, 1]],
                 [-0.21, 0.09, 0.0007, -0.0004, -0.015])
    T_cam_mocap = invert_T(look_at((600.0, -4200.0, 3300.0), (0.0, 200.0, 0.0)))
    for mesh, xy in ((pallet_mesh(), (-1800.0, 1500.0)), (box_mesh((600, 400, 300)), (2000.0, -900.0))):
        T = T_cam_mocap @ T_from_euler("xyz", [0, 0, 33], [xy[0], xy[1], 80])
        ours = render_silhouette(cam, prepare_mesh(mesh, cam, min_depth_mm=3000.0), T)
        ref = _reference_silhouette(cam, mesh, T)
        iou = (ours & ref).sum() / (ours | ref).sum()
        assert iou > 0.99, iou
        # without subdividing, the long straight edges ignore the distortion's curvature: worse
        plain = render_silhouette(cam, prepare_mesh(mesh), T)
        assert (plain & ref).sum() / (plain | ref).sum() <= iou + 1e-12


def test_core_import_leaves_bpy_out():
    code = "import sys, multilog_bpy.tuning, multilog_bpy.commands.tune; print('bpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
