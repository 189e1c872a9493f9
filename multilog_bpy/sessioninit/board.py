"""The board's pattern for ``session init``: inner corners found by trying the common sizes on a few
photos, and which images show the board."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..imageio import ImageError, read_camera_image

COMMON_SIZES = ((9, 6), (8, 6), (7, 5), (10, 7), (11, 8), (9, 7), (8, 5), (7, 6), (6, 4), (11, 7), (12, 9),
                (13, 9), (6, 5), (5, 4), (5, 3), (4, 3))
"""Inner-corner counts (cols, rows) tried, most common first (OpenCV finds a board turned by 90 degrees as
well: which way the columns run is a ``check:`` line of ``session init``)."""

def shows_board(path: Path, size: tuple[int, int], bayer: str | None = None, detector: str = "auto") -> bool:
    """Whether the board of ``size`` inner corners is found in the image, by calibrate's own detector
    (``calib.board.detect_corners``; ``auto``: classic, then the slower SB detector; regular grid)."""
    from ..calib.board import detect_corners

    try:
        gray = cv2.cvtColor(read_camera_image(path, bayer), cv2.COLOR_BGR2GRAY)
    except ImageError:
        return False
    return detect_corners(gray, size[0], size[1], detector=detector) is not None


def find_pattern(photos: list[Path], n_try: int = 4, bayer: str | None = None) -> tuple[tuple[int, int], int]:
    """``((cols, rows), photos it was found in)``: of the common sizes found in the first photo (of up to
    ``n_try``, spread over the list) that shows any, the one found in most of the photos, the larger on a tie
    (a detector may find part of a board, never more than it). ``((0, 0), 0)`` when none is found."""
    if not photos:
        return (0, 0), 0
    pick = [photos[int(i)] for i in np.unique(np.linspace(0, len(photos) - 1, min(n_try, len(photos))).round())]
    n, size = 0, (0, 0)
    for detector in ("classic", "auto"):  # the fast detector first; SB only where it misses some photos
        # Every size on the first photo showing any; then only the sizes found there on the others.
        found = ((k, [sz for sz in COMMON_SIZES if shows_board(p, sz, bayer, detector)]) for k, p in enumerate(pick))
        k, cands = next(((k, c) for k, c in found if c), (len(pick), []))
        if not cands:
            continue
        scores = [(1 + sum(shows_board(p, sz, bayer, detector) for p in pick[k + 1:]), sz[0] * sz[1], sz)
                  for sz in cands]
        best = max(scores, key=lambda x: (x[0], x[1]))
        if (best[0], best[1]) > (n, size[0] * size[1]):  # the SB pass may do worse than the classic one
            n, size = best[0], best[2]
        if n == len(pick):
            break
    return (size, n) if n else ((0, 0), 0)
