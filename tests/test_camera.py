"""Camera model: projection against hand-derived numbers, undistortion round trips, Blender numbers."""

import cv2
import numpy as np
import pytest

from multilog_bpy.camera import Camera, K_from_blender_settings, blender_settings_from_camera
from multilog_bpy.errors import GeometryError

DIST = [-0.25, 0.08, 0.001, -0.0005, 0.0]


def cam(W=1296, H=1024, fx=700.0, fy=690.0, cx=650.2, cy=510.7, dist=()):
    return Camera("c", W, H, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dist)


def test_pinhole_projection_by_hand():
    c = cam()
    uv, front = c.project([[1000.0, -500.0, 5000.0], [0, 0, -1.0]])
    # u = fx X/Z + cx = 700 * 0.2 + 650.2; v = 690 * -0.1 + 510.7
    np.testing.assert_allclose(uv[0], [790.2, 441.7])
    assert front.tolist() == [True, False] and np.isnan(uv[1]).all()


def test_distortion_matches_opencv_formula():
    c = cam(dist=DIST)
    X = np.array([[800.0, 600.0, 4000.0]])
    x, y = 0.2, 0.15
    r2 = x * x + y * y
    k1, k2, p1, p2, k3 = DIST
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    uv, _ = c.project(X)
    np.testing.assert_allclose(uv[0], [700 * xd + 650.2, 690 * yd + 510.7], atol=1e-9)
    uv_p, _ = c.project(X, distort=False)
    np.testing.assert_allclose(uv_p[0], [700 * x + 650.2, 690 * y + 510.7])


def test_undistort_and_distort_maps_are_inverse():
    c = cam(W=648, H=512, fx=350, fy=345, cx=325.1, cy=255.3, dist=DIST)
    p = c.pinhole(alpha=0.0)
    assert p.is_pinhole and p.size == c.size
    rng = np.random.default_rng(0)
    X = np.stack([rng.uniform(-1, 1, 200), rng.uniform(-0.8, 0.8, 200), np.ones(200)], -1) * 3000
    uv_raw, _ = c.project(X)
    uv_pin, _ = p.project(X)
    inside = (uv_pin[:, 0] > 5) & (uv_pin[:, 0] < p.width - 6) & (uv_pin[:, 1] > 5) & (uv_pin[:, 1] < p.height - 6)
    inside &= (uv_raw[:, 0] > 5) & (uv_raw[:, 0] < c.width - 6) & (uv_raw[:, 1] > 5) & (uv_raw[:, 1] < c.height - 6)
    mx, my = c.undistort_maps(p)
    # For a pinhole pixel, the map says where to sample the raw image: it must be the raw projection.
    for (u, v), (ur, vr) in zip(uv_pin[inside], uv_raw[inside], strict=True):
        iu, iv = int(round(u)), int(round(v))
        # bilinear evaluation of the map at the exact (u, v)
        su = cv2.getRectSubPix(mx, (1, 1), (u, v))[0, 0]
        sv = cv2.getRectSubPix(my, (1, 1), (u, v))[0, 0]
        assert abs(su - ur) < 0.02 and abs(sv - vr) < 0.02, (iu, iv)
    dx, dy = c.distort_maps(p)
    for (u, v), (ur, vr) in zip(uv_pin[inside], uv_raw[inside], strict=True):
        su = cv2.getRectSubPix(dx, (1, 1), (ur, vr))[0, 0]
        sv = cv2.getRectSubPix(dy, (1, 1), (ur, vr))[0, 0]
        assert abs(su - u) < 0.02 and abs(sv - v) < 0.02


def test_undistort_image_straightens_a_line():
    c = cam(W=648, H=512, fx=350, fy=345, cx=325.1, cy=255.3, dist=DIST)
    p = c.pinhole(alpha=0.0)
    # a straight 3D line near the image edge is curved in the raw image and straight after undistortion
    X = np.stack([np.linspace(-1500, 1500, 400), np.full(400, -1100.0), np.full(400, 2500.0)], -1)
    uv, _ = c.project(X)
    raw = np.zeros((c.height, c.width), np.uint8)
    pts = np.round(uv[(uv[:, 0] >= 0) & (uv[:, 0] < c.width) & (uv[:, 1] >= 0)]).astype(int)
    raw[pts[:, 1], pts[:, 0]] = 255
    und = c.undistort_image(raw, p)
    ys, xs = np.nonzero(und > 40)
    fit = np.polyfit(xs, ys, 1)
    resid_und = np.abs(np.polyval(fit, xs) - ys).max()
    fit_raw = np.polyfit(pts[:, 0], pts[:, 1], 1)
    resid_raw = np.abs(np.polyval(fit_raw, pts[:, 0]) - pts[:, 1]).max()
    assert resid_raw > 5 and resid_und < 1.5


@pytest.mark.parametrize("W,H,fx,fy,cx,cy", [
    (1296, 1024, 700, 690, 660.3, 498.2),   # landscape, fx > fy
    (480, 640, 500, 530, 100.0, 600.0),     # portrait, fx < fy, principal point far off centre
    (640, 480, 800, 800, 319.5, 239.5),     # centred, square pixels
    (300, 900, 400, 380, 150, 449.5),       # tall portrait, fx > fy
])
def test_blender_settings_round_trip(W, H, fx, fy, cx, cy):
    c = cam(W, H, fx, fy, cx, cy)
    s = blender_settings_from_camera(c)
    np.testing.assert_allclose(K_from_blender_settings(s), c.K, atol=1e-9)
    assert min(s.pixel_aspect_x, s.pixel_aspect_y) == 1.0
    assert s.sensor_fit in ("HORIZONTAL", "VERTICAL")
    if cx == (W - 1) / 2 and cy == (H - 1) / 2:
        assert s.shift_x == 0 and s.shift_y == 0
    # hand-derived: horizontal fit, square pixels: lens = fx * sensor / W
    if fx == fy and W >= H:
        assert s.lens_mm == pytest.approx(fx * 36.0 / W)


def test_camera_validation():
    with pytest.raises(GeometryError, match="3x3"):
        Camera("x", 10, 10, np.eye(2))
    with pytest.raises(GeometryError, match="fx, fy > 0"):
        Camera("x", 10, 10, [[-1, 0, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(GeometryError, match="dist"):
        Camera("x", 10, 10, np.eye(3), [0.1, 0.2, 0.3])
    with pytest.raises(GeometryError, match="skew"):
        blender_settings_from_camera(Camera("x", 10, 10, [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]))
    c = cam(dist=DIST)
    assert Camera.from_dict("c", c.to_dict()).K.tolist() == c.K.tolist()
