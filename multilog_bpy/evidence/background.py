"""A camera's background: the room without the tracked objects, from the recording's own frames.

The cameras are fixed, so every pixel sees the room whenever no tracked object covers it. Given the frames
``(H, W, 3) uint8`` and, per frame, where the tracked objects may be (their projected silhouettes, dilated
by a margin for the camera's and the clock's error: ``covered (H, W) bool``), the background of a pixel is
the per-channel median of that pixel over the frames where it is not covered (``n_free`` of them).

A pixel covered in every frame (an object that never moves, or one that covers it all along) has no free
frame: its background is the median over all frames (an object that never moves *is* part of the room
then) and ``n_free`` is 0, so :func:`foreground` calls it unknown there, never foreground: edges, not
the foreground, must place such objects.

:func:`foreground` compares a frame with the background: a pixel is foreground when some channel differs by
more than ``threshold`` grey levels; ``valid`` says where the comparison means something (``n_free >=
min_free``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError

COVER_SENTINEL = np.uint16(65535)


@dataclass(frozen=True, eq=False)
class BackgroundModel:
    """One camera's background (see module).

    Attributes:
        image: (H, W, 3) uint8 BGR, the background.
        n_free: (H, W) int32, frames in which the pixel was free of every tracked object (0: the median of
            all frames was used).
        n_frames: frames the model was built from.
    """

    image: np.ndarray
    n_free: np.ndarray
    n_frames: int

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.image.shape[0]), int(self.image.shape[1]))

    def valid(self, min_free: int = 1) -> np.ndarray:
        """``(H, W) bool``: pixels seen free of tracked objects in at least ``min_free`` frames."""
        return self.n_free >= int(min_free)


def _as_bgr(img: np.ndarray, i: int) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 2:
        a = cv2.cvtColor(a, cv2.COLOR_GRAY2BGR)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise InputError(f"background: frame {i} is not an (H, W, 3) uint8 image (shape {a.shape}, {a.dtype})")
    return a


def build_background(frames: Sequence[np.ndarray], covered: Sequence[np.ndarray] | None = None, *,
                     rows_per_chunk: int = 128, where: np.ndarray | None = None) -> BackgroundModel:
    """The :class:`BackgroundModel` of ``frames`` (each ``(H, W, 3) uint8`` BGR or ``(H, W)`` grey, all one
    size) with ``covered[i] (H, W) bool`` where tracked objects may be in frame i (None: nothing covered).

    The median of an even number of free values is the mean of the two middle ones (rounded half up).
    ``where (H, W) bool``: the model only there (elsewhere unknown: ``n_free`` 0, image 0), None: everywhere.
    Memory: the frames plus ``2 * F * rows_per_chunk * W * 3`` bytes.
    """
    if not len(frames):
        raise InputError("background: no frames")
    imgs = [_as_bgr(f, i) for i, f in enumerate(frames)]
    H, W = imgs[0].shape[:2]
    for i, f in enumerate(imgs):
        if f.shape[:2] != (H, W):
            raise InputError(f"background: frame {i} is {f.shape[1]}x{f.shape[0]}, frame 0 is {W}x{H}")
    if covered is None:
        cov = [np.zeros((H, W), bool)] * len(imgs)
    else:
        if len(covered) != len(imgs):
            raise InputError(f"background: {len(covered)} cover masks for {len(imgs)} frames")
        cov = [np.asarray(c, dtype=bool) for c in covered]
        for i, c in enumerate(cov):
            if c.shape != (H, W):
                raise InputError(f"background: cover mask {i} is {c.shape[1]}x{c.shape[0]}, frames are {W}x{H}")
    if where is not None and np.shape(where) != (H, W):
        raise InputError(f"background: the mask of where to model is {np.shape(where)}, frames are {H}x{W}")
    F = len(imgs)
    out = np.zeros((H * W, 3), np.uint8)
    n_free = np.zeros(H * W, np.int32)
    flat = [im.reshape(H * W, 3) for im in imgs]
    flat_cov = [c.reshape(H * W) for c in cov]
    pix = np.arange(H * W) if where is None else np.flatnonzero(np.asarray(where, dtype=bool).reshape(-1))
    chunk = max(int(rows_per_chunk), 1) * W
    for s0 in range(0, len(pix), chunk):
        p = pix[s0:s0 + chunk]
        stack = np.stack([f[p] for f in flat]).astype(np.uint16)  # (F, n, 3)
        c = np.stack([cv[p] for cv in flat_cov])  # (F, n)
        nf = F - c.sum(0)
        none = nf == 0
        cc = c & ~none[None]  # where nothing is free, every frame counts
        stack[cc] = COVER_SENTINEL
        stack.sort(axis=0)
        n_use = np.where(none, F, nf)[None, :, None]
        lo = np.take_along_axis(stack, (n_use - 1) // 2, axis=0)[0].astype(np.uint32)
        hi = np.take_along_axis(stack, n_use // 2, axis=0)[0].astype(np.uint32)
        out[p] = ((lo + hi + 1) // 2).astype(np.uint8)
        n_free[p] = nf
    out = out.reshape(H, W, 3)
    n_free = n_free.reshape(H, W)
    out.setflags(write=False)
    n_free.setflags(write=False)
    return BackgroundModel(out, n_free, F)


def difference(image: np.ndarray, background: BackgroundModel) -> np.ndarray:
    """``(H, W) float32``: the largest per-channel absolute difference (grey levels) of ``image`` from the
    background."""
    img = _as_bgr(image, 0)
    if img.shape[:2] != background.shape:
        raise InputError(f"foreground: image is {img.shape[1]}x{img.shape[0]}, background "
                         f"{background.shape[1]}x{background.shape[0]}")
    d = cv2.split(cv2.absdiff(img, background.image))
    out = d[0]
    for c in d[1:]:
        out = cv2.max(out, c)
    return out.astype(np.float32)


def foreground(image: np.ndarray, background: BackgroundModel, *, threshold: float = 25.0,
               min_free: int = 1, open_px: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(foreground (H, W) bool, valid (H, W) bool)`` of ``image`` against ``background`` (see module).

    ``open_px``: a morphological opening of this radius removes specks (compression noise) from the
    foreground; 0 keeps it raw. Foreground is False wherever ``valid`` is False.
    """
    fg = difference(image, background) > float(threshold)
    if open_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_px + 1, 2 * open_px + 1))
        fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, k).astype(bool)
    valid = background.valid(min_free)
    return fg & valid, valid
