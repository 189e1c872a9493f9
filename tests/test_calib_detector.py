"""The board detector on small, far, tilted boards (squares of 8-15 px, strong distortion) rendered by
calib.simulate.render_board_image: it finds at least what OpenCV's plain calls find together (classic with
adaptive threshold, SB, SB with EXHAUSTIVE | ACCURACY, classic on the image upsampled 2x), with sub-pixel
corners against the true projections."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from multilog_bpy.calib.board import detect_corners
from multilog_bpy.calib.simulate import render_board_image
from multilog_bpy.camera import Camera
from multilog_bpy.transforms import make_T

COLS, ROWS, SQ = 8, 12, 70.0  # an A0-like board of 8 x 12 inner corners
CAM = Camera("c", 1024, 768, np.array([[600.0, 0, 512], [0, 600.0, 384], [0, 0, 1]]),
             np.array([-0.32, 0.11, 0.0, 0.0, -0.015]))  # ceiling camera, strong barrel distortion


def _boards(n, seed=0):
    rng = np.random.default_rng(seed)
    grid = np.array([[i * SQ, j * SQ, 0.0] for j in range(ROWS) for i in range(COLS)])
    out = []
    while len(out) < n:
        d = 600.0 * SQ / rng.uniform(8.0, 15.0)  # squares of 8-15 px
        u, v = rng.uniform(0.15, 0.85) * 1024, rng.uniform(0.15, 0.85) * 768
        ray = np.array([(u - 512) / 600, (v - 384) / 600, 1.0])
        R = Rotation.from_euler("xyz", [rng.uniform(-45, 45), rng.uniform(-45, 45), rng.uniform(-30, 30)],
                                degrees=True).as_matrix()
        T = make_T(R, d * ray / np.linalg.norm(ray) - R @ [(COLS - 1) * SQ / 2, (ROWS - 1) * SQ / 2, 0.0])
        uv, _ = CAM.project(grid @ T[:3, :3].T + T[:3, 3])
        if uv.min() > 10 and uv[:, 0].max() < 1014 and uv[:, 1].max() < 758:
            out.append((render_board_image(CAM, T, COLS, ROWS, SQ), uv))
    return out


def _plain_opencv_finds(img) -> bool:
    size = (COLS, ROWS)
    big = cv2.resize(img, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
    return bool(cv2.findChessboardCorners(img, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH)[0]
                or cv2.findChessboardCornersSB(img, size)[0]
                or cv2.findChessboardCornersSB(img, size, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)[0]
                or cv2.findChessboardCorners(big, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH)[0])


def test_small_tilted_boards_found_as_often_as_opencv_together_and_subpixel():
    boards = _boards(8)
    union = ours = 0
    errs = []
    for img, uv in boards:
        union += _plain_opencv_finds(img)
        c = detect_corners(img, COLS, ROWS)
        if c is not None:
            ours += 1
            errs.append(min(np.linalg.norm(c - uv, axis=1).mean(), np.linalg.norm(c[::-1] - uv, axis=1).mean()))
    assert union >= 6  # the set is hard but not hopeless
    assert ours >= union, (ours, union)
    # seen on 27 such boards: mean corner error 0.06-0.29 px, median 0.14 px
    assert np.median(errs) < 0.2 and max(errs) < 0.35, errs
