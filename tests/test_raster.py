"""The core z-buffer (multilog_bpy.raster) against hand-derived numbers and against itself."""

import numpy as np

from multilog_bpy import raster
from multilog_bpy.camera import Camera
from multilog_bpy.mesh import Mesh


def _plane_camera():
    K = np.array([[100.0, 0.0, 9.5], [0.0, 100.0, 9.5], [0.0, 0.0, 1.0]])
    return Camera("c", 20, 20, K)


def test_fill_square_at_known_depth():
    # A square z = 1000 mm, x, y in [-50, 50] mm: projects to u, v in [4.5, 14.5] -> pixels 5..14.
    cam = _plane_camera()
    v = np.array([[-50, -50, 1000], [50, -50, 1000], [50, 50, 1000], [-50, 50, 1000]], float)
    mesh = Mesh(v, np.array([[0, 2, 1], [0, 3, 2]]))        # facing the camera (normal towards -z)
    d = raster.depth_image(cam, mesh, np.eye(4))
    hit = np.isfinite(d)
    assert hit.sum() == 100 and hit[5:15, 5:15].all()
    np.testing.assert_allclose(d[hit], 1000.0)
    assert not np.isfinite(raster.depth_image(cam, Mesh(v, np.array([[0, 1, 2], [0, 2, 3]])), np.eye(4))).any()


def test_window_and_paths_agree():
    rng = np.random.default_rng(3)
    n = 60
    uv = rng.uniform(-40, 80, (3 * n, 2))
    inv_z = 1.0 / rng.uniform(500, 3000, 3 * n)
    faces = np.arange(3 * n).reshape(n, 3)
    full = np.full((120, 120), np.inf)                      # canvas covering pixels -40 .. 79
    raster.fill(uv, inv_z, faces, full, origin=(-40, -40))
    for big_px in (0, 10 ** 9):                             # all one by one / all vectorised
        win = np.full((30, 50), np.inf)                     # pixels x -10 .. 39, y 5 .. 34
        raster.fill(uv, inv_z, faces, win, origin=(-10, 5), big_px=big_px)
        np.testing.assert_array_equal(win, full[45:75, 30:80])
