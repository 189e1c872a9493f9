"""The board's pattern for ``session init``: inner corners found by trying the common sizes on a few
photos, and which images show the board."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..imageio import ImageError, read_camera_image

COMMON_SIZES = ((9, 6), (8, 6), (7, 5), (10, 7), (11, 8), (9, 7), (8, 5), (7, 6), (6, 4), (11, 7), (12, 9),
                (13, 9), (6, 5), (5, 4), (5, 3), (4, 3))
"""Inner-corner counts (cols, rows) tried, most common first; each also transposed by OpenCV itself."""

MAX_SIDE_PX = 1000
"""Photos are searched at most this large (downscaled): the search is a size test, not the detection."""


def _gray_small(path: Path, bayer: str | None = None) -> np.ndarray:
    img = cv2.cvtColor(read_camera_image(path, bayer), cv2.COLOR_BGR2GRAY)
    s = MAX_SIDE_PX / max(img.shape)
    return cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else img


def shows_board(path: Path, size: tuple[int, int], bayer: str | None = None) -> bool:
    """Whether the board of ``size`` inner corners is found in the image (fast check)."""
    try:
        gray = _gray_small(path, bayer)
    except ImageError:
        return False
    ok, _ = cv2.findChessboardCorners(gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_FAST_CHECK
                                      | cv2.CALIB_CB_NORMALIZE_IMAGE)
    return bool(ok)


def find_pattern(photos: list[Path], n_try: int = 4, bayer: str | None = None) -> tuple[tuple[int, int], int]:
    """``((cols, rows), photos it was found in)``: the first common size found in most of up to ``n_try``
    photos (spread over the list). ``((0, 0), 0)`` when none is found."""
    if not photos:
        return (0, 0), 0
    pick = [photos[int(i)] for i in np.unique(np.linspace(0, len(photos) - 1, min(n_try, len(photos))).round())]
    best, best_n = (0, 0), 0
    for size in COMMON_SIZES:
        n = sum(shows_board(p, size, bayer) for p in pick)
        if n > best_n:
            best, best_n = size, n
        if best_n == len(pick):
            break
    return best, best_n
