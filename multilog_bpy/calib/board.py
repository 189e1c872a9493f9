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
with ``EXHAUSTIVE | ACCURACY``, then the classic detector on the image upsampled 2x, each followed by
``cornerSubPix``; ``"auto"`` tries classic, then those (which find the
small, distant boards that the classic detector misses). Corners are refined in two cornerSubPix passes (a coarse
wide window, then OpenCV's usual 5 px one) and a grid with a corner off its neighbours' smooth grid is
rejected (:func:`grid_is_regular`).
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError

log = logging.getLogger(__name__)

DETECTORS = ("auto", "classic", "sb")
DETECTOR_VERSION = 1
"""Bump when :func:`detect_corners` changes what it returns for an image: the board detection cache
(:mod:`.detection_cache`) keys every entry by it (and by OpenCV's version and the settings below)."""
SUBPIX_HALF_WINDOW = 5
COARSE_HALF_WINDOW = 12


def read_gray(path: str | Path, bayer: str | None = None) -> np.ndarray:
    """Read an image file as (H, W) uint8 grayscale; ImageError (an InputError) naming the file and what is
    wrong with it (truncated JPEG, corrupt PNG, ...) if unreadable (``imageio.read_image``). ``bayer``: the
    camera's raw Bayer pattern (``[[cameras]] bayer``): the mosaic is demosaiced first, as annotate and
    ``session init`` read the same files (``imageio.read_camera_image``)."""
    from ..imageio import read_camera_image, read_image

    if bayer:
        return cv2.cvtColor(read_camera_image(path, bayer), cv2.COLOR_BGR2GRAY)
    return read_image(path, cv2.IMREAD_GRAYSCALE)


def _subpix_window(corners: np.ndarray, cols: int, rows: int, max_half: int) -> int:
    """Half window for cornerSubPix: 0.4 x the smallest corner spacing, in [2, max_half] px."""
    g = corners.reshape(rows, cols, 2)
    d = []
    if cols > 1:
        d.append(np.linalg.norm(np.diff(g, axis=1), axis=-1).min())
    if rows > 1:
        d.append(np.linalg.norm(np.diff(g, axis=0), axis=-1).min())
    return int(max(2, min(max_half, int(0.4 * min(d)))))


CLASSIC_FLAGS = (cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK,
                 cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_FAST_CHECK)
"""findChessboardCorners flags, tried in turn: the usual ones, then without NORMALIZE_IMAGE (the whole
image's histogram equalisation loses mid-sized boards in a bright hall: demo studio, boards of 100-200 px
against a light floor are found only without it)."""
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)


def _refine(gray: np.ndarray, c: np.ndarray, cols: int, rows: int, half_window: int, coarse_half_window: int):
    """cornerSubPix in two passes: a coarse one with a wide window (0.4 x the corner spacing, up to
    ``coarse_half_window``) that pulls corners found several px off (close-up boards with 35-45 px squares:
    the classic detector leaves single corners 7-9 px off, out of reach of a 5 px window), then the fine
    pass with up to ``half_window`` (OpenCV's usual (5, 5), which the reference figures of
    ``/work/shared/data/opencv-left`` used; it converges to the same corner from anywhere in its reach)."""
    c = c.reshape(-1, 1, 2).astype(np.float32)
    coarse = _subpix_window(c.reshape(-1, 2), cols, rows, coarse_half_window)
    fine = _subpix_window(c.reshape(-1, 2), cols, rows, half_window)
    if coarse > fine:
        c = cv2.cornerSubPix(gray, c, (coarse, coarse), (-1, -1), SUBPIX_CRITERIA)
    c = cv2.cornerSubPix(gray, c, (fine, fine), (-1, -1), SUBPIX_CRITERIA)
    return c.reshape(-1, 2).astype(np.float64)


def grid_is_regular(corners: np.ndarray, cols: int, rows: int, *, tol_px: float = 3.0,
                    tol_frac: float = 0.3) -> bool:
    """False when a corner sits off the smooth grid its neighbours span: the second difference along a row
    or column (``c[i-1] - 2 c[i] + c[i+1]``, small under perspective and lens distortion) exceeds
    ``max(tol_px, tol_frac x the local spacing)``. Catches single corners a detector put on the wrong edge
    (seen: 8 px off on very oblique boards), which would otherwise enter the calibration as outliers."""
    g = corners.reshape(rows, cols, 2)
    for a in (g, g.transpose(1, 0, 2)):
        if a.shape[1] < 3:
            continue
        d2 = np.linalg.norm(a[:, :-2] - 2 * a[:, 1:-1] + a[:, 2:], axis=-1)
        spacing = 0.5 * (np.linalg.norm(a[:, 1:-1] - a[:, :-2], axis=-1)
                         + np.linalg.norm(a[:, 2:] - a[:, 1:-1], axis=-1))
        if np.any(d2 > np.maximum(tol_px, tol_frac * spacing)):
            return False
    return True


def detect_corners(image: np.ndarray, cols: int, rows: int, *, detector: str = "auto",
                   subpix_half_window: int = SUBPIX_HALF_WINDOW, coarse_half_window: int = COARSE_HALF_WINDOW
                   ) -> np.ndarray | None:
    """Find the inner corners of a cols x rows checkerboard.

    Args:
        image: (H, W) uint8 grayscale or (H, W, 3) BGR image.
        cols, rows: inner corners along the board's x and y.
        detector: one of DETECTORS (see the module docstring).
        subpix_half_window: largest half window of the fine cornerSubPix pass (px); smaller where squares
            are small.
        coarse_half_window: largest half window of the coarse pass before it (0.4 x the corner spacing).
    Returns:
        (cols*rows, 2) float64 px in OpenCV's order, or None when the board is not found.
    """
    if detector not in DETECTORS:
        raise InputError(f"detector must be one of {', '.join(DETECTORS)}, got {detector!r}")
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    size = (int(cols), int(rows))
    find = cv2.findChessboardCorners
    attempts = [(gray, 1, find, f) for f in (*CLASSIC_FLAGS, cv2.CALIB_CB_ADAPTIVE_THRESH)] \
        if detector in ("auto", "classic") else []
    if detector != "classic":
        attempts += [(gray, 1, cv2.findChessboardCornersSB, f) for f in SB_FLAGS]
        # last resort for boards of ~8-12 px squares: the classic detector on the image upsampled 2x (pixel
        # centres: u_big = 2 u + 0.5), refined on the original; None: the upsampled image, made when reached
        attempts += [(None, 2, find, f) for f in UPSAMPLED_FLAGS]
    big = None
    for img, scale, find, flags in attempts:
        if img is None:
            if big is None:
                big = cv2.resize(gray, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
            img = big
        ok, c = find(img, size, flags=flags)
        if not ok:
            continue
        # SB's own corners are ~0.1 px off on small boards; cornerSubPix with the adaptive window halves that
        # (demo-studio board images: mean error 0.107 -> 0.066 px against the true projections)
        c = _refine(gray, (c.reshape(-1, 2) - (scale - 1) * 0.5) / scale, cols, rows, subpix_half_window,
                    coarse_half_window)
        if grid_is_regular(c, cols, rows):
            return c
        log.debug("%s: irregular grid (a corner off its neighbours' grid), dropped", find.__name__)
    return None


SB_FLAGS = (cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY,)
"""findChessboardCornersSB flags, tried in turn (then the classic detector on a 2x upsampled image). Each
fallback costs 0.2-1.8 s of CPU on a 1296 x 1024 image without a findable board (most of a board walk's
misses: partly in view, too oblique). On 150 board images of the rendered demo studio every OpenCV call was
run: SB plain and SB with ACCURACY | NORMALIZE_IMAGE found no board that the attempts kept here miss, nor did
the classic detector without FAST_CHECK on the upsampled image; they are not tried (session 4 tried all
nine attempts). On the 154 board images of cam01-cam05 both find the same 132 boards
(``benchmarks/calib_detector.py``; 208 of the 242 images in all)."""
UPSAMPLED_FLAGS = (cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_FAST_CHECK, CLASSIC_FLAGS[0])
"""findChessboardCorners flags on the 2x upsampled image, tried in turn (the second, with NORMALIZE_IMAGE, is
the only one of the detector's attempts to find one of the 242 boards, cam01/board_0018 of the demo studio
measured in ``benchmarks/calib_detector.py``)."""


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
