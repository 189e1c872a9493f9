"""Checkerboard detection and corner orderings.

Detected corners are returned as ``(N, 2) float64`` px (OpenCV convention), N = cols * rows, in OpenCV's
order: row by row, x fastest, which is the order of ``BoardSpec.corners_corner0_mm()`` *if* OpenCV started
at corner0. It need not have: a cols x rows grid found in an image can be read starting from any of its
four corners (OpenCV picks one by image heuristics, the classic and the SB detectors even disagree), so a
detection is only known up to a symmetry of the grid. :func:`grid_orderings` lists those symmetries as index
permutations; :mod:`multilog_bpy.calib.localize` decides between them with the mocap pose of the board (the
ordering that makes all views agree on one camera pose, the board's front facing the camera). Mirrored
orderings are listed as well: they fit a board seen from behind and are rejected by that facing test.

Detector: ``"classic"`` is ``findChessboardCorners`` + ``cornerSubPix`` (what the OpenCV reference figures of
``/work/shared/data/opencv-left`` used, and ~20x faster than SB); ``"sb"`` is ``findChessboardCornersSB``
with ``CALIB_CB_ACCURACY``, then ``cornerSubPix``; ``"auto"`` tries classic, then SB (which finds the small,
distant boards that the classic detector misses).
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError

log = logging.getLogger(__name__)

DETECTORS = ("auto", "classic", "sb")


def read_gray(path: str | Path) -> np.ndarray:
    """Read an image file as (H, W) uint8 grayscale; InputError naming the file if unreadable."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError("cannot read image", path)
    return img


def _subpix_window(corners: np.ndarray, cols: int, rows: int, max_half: int) -> int:
    """Half window for cornerSubPix: 0.4 x the smallest corner spacing, in [2, max_half] px."""
    g = corners.reshape(rows, cols, 2)
    d = []
    if cols > 1:
        d.append(np.linalg.norm(np.diff(g, axis=1), axis=-1).min())
    if rows > 1:
        d.append(np.linalg.norm(np.diff(g, axis=0), axis=-1).min())
    return int(max(2, min(max_half, int(0.4 * min(d)))))


def detect_corners(image: np.ndarray, cols: int, rows: int, *, detector: str = "auto",
                   subpix_half_window: int = 5) -> np.ndarray | None:
    """Find the inner corners of a cols x rows checkerboard.

    Args:
        image: (H, W) uint8 grayscale or (H, W, 3) BGR image.
        cols, rows: inner corners along the board's x and y.
        detector: one of DETECTORS (see the module docstring).
        subpix_half_window: largest half window of cornerSubPix (px); smaller where squares are small.
    Returns:
        (cols*rows, 2) float64 px in OpenCV's order, or None when the board is not found.
    """
    if detector not in DETECTORS:
        raise InputError(f"detector must be one of {', '.join(DETECTORS)}, got {detector!r}")
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    size = (int(cols), int(rows))
    if detector in ("auto", "classic"):
        ok, c = cv2.findChessboardCorners(
            gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK)
        if ok:
            win = _subpix_window(c.reshape(-1, 2), cols, rows, subpix_half_window)
            c = cv2.cornerSubPix(gray, c, (win, win), (-1, -1),
                                 (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001))
            return c.reshape(-1, 2).astype(np.float64)
        if detector == "classic":
            return None
    ok, c = cv2.findChessboardCornersSB(gray, size, flags=cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    # SB's own corners are ~0.1 px off on small boards; cornerSubPix with the adaptive window halves that
    # (demo-studio board images: mean error 0.107 -> 0.066 px against the true projections)
    c = c.reshape(-1, 1, 2).astype(np.float32)
    win = _subpix_window(c.reshape(-1, 2), cols, rows, subpix_half_window)
    c = cv2.cornerSubPix(gray, c, (win, win), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001))
    return c.reshape(-1, 2).astype(np.float64)


def grid_orderings(cols: int, rows: int, *, mirrors: bool = True) -> list[tuple[str, np.ndarray]]:
    """The symmetries of a cols x rows grid as index permutations.

    Each entry is ``(name, perm)`` with ``perm: (cols*rows,) int``: when a detection ``uv`` was read
    starting from another corner, ``uv[perm]`` is in the corner0 order. 'identity' and 'rot180' always,
    'rot90'/'rot270' (and their mirrors) only for square grids, mirrors ('flip_x', 'flip_y') if asked.
    """
    idx = np.arange(cols * rows).reshape(rows, cols)
    out = [("identity", idx), ("rot180", idx[::-1, ::-1])]
    if mirrors:
        out += [("flip_x", idx[:, ::-1]), ("flip_y", idx[::-1, :])]
    if cols == rows:
        out += [("rot90", np.rot90(idx, 1)), ("rot270", np.rot90(idx, 3))]
        if mirrors:
            out += [("transpose", idx.T), ("antitranspose", np.rot90(idx, 2).T)]
    return [(n, p.ravel().copy()) for n, p in out]


def coverage_fraction(corners_list: list[np.ndarray], width: int, height: int, grid: int = 8) -> float:
    """Fraction of a grid x grid tiling of the image that holds at least one detected corner (0..1)."""
    hit = np.zeros((grid, grid), bool)
    for c in corners_list:
        ix = np.clip((c[:, 0] + 0.5) / width * grid, 0, grid - 1).astype(int)
        iy = np.clip((c[:, 1] + 0.5) / height * grid, 0, grid - 1).astype(int)
        hit[iy, ix] = True
    return float(hit.mean())
