"""One verified image reader for every place that reads a photo or a mask.

``cv2.imread`` decodes a JPEG cut in half into an image whose lower half is flat grey and only prints
libjpeg's complaint on stderr; a PNG with a broken chunk may decode as well. :func:`read_image` checks the
container first (PNG: every chunk's CRC and the final ``IEND``; JPEG: the end-of-image marker after the
last scan) and then decodes, raising :class:`ImageError` naming the file and the problem. Nothing here
prints or warns: the caller turns the error into a drop (``annotate``) or a problem line (``session check``).
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_SOI = b"\xff\xd8"


class ImageError(InputError):
    """An image file is missing, truncated, corrupt or not decodable."""


def container_problem(data: bytes) -> str | None:
    """What is wrong with the bytes of a PNG or JPEG file as a container (None when nothing is; other
    formats are left to the decoder)."""
    if data.startswith(PNG_MAGIC):
        return _png_problem(data)
    if data.startswith(JPEG_SOI):
        return _jpeg_problem(data)
    return None


def _png_problem(data: bytes) -> str | None:
    pos = len(PNG_MAGIC)
    while True:
        if pos + 8 > len(data):
            return "truncated PNG (no IEND chunk)"
        length, ctype = struct.unpack(">I4s", data[pos:pos + 8])
        end = pos + 8 + length + 4
        if end > len(data):
            return f"truncated PNG (chunk {ctype.decode('latin-1')!r} runs past the end of the file)"
        crc = struct.unpack(">I", data[end - 4:end])[0]
        if zlib.crc32(data[pos + 4:end - 4]) & 0xFFFFFFFF != crc:
            return f"corrupt PNG (CRC mismatch in chunk {ctype.decode('latin-1')!r} at byte {pos})"
        if ctype == b"IEND":
            return None
        pos = end


def _jpeg_problem(data: bytes) -> str | None:
    sos = data.rfind(b"\xff\xda")
    if sos < 0:
        return "truncated JPEG (no image scan)"
    if data.rfind(b"\xff\xd9") < sos:
        return "truncated JPEG (no end-of-image marker after the last scan)"
    return None


def read_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Decode the image at ``path`` after checking its container; raise ImageError naming the file.

    Args:
        path: a PNG, JPEG or any format OpenCV decodes.
        flags: ``cv2.IMREAD_*`` flags, as for ``cv2.imread``.
    Returns:
        the image as ``cv2.imdecode`` returns it ((H, W) or (H, W, C), BGR order, dtype of the file).
    """
    path = Path(path)
    ref = frame_ref(path)
    if ref is not None:  # issue 16: one frame of a video file, decoded in place (videoio)
        from .videoio import read_video_frame

        img = read_video_frame(*ref)
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if flags == cv2.IMREAD_GRAYSCALE else img
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ImageError("image not found", path) from None
    except OSError as exc:
        raise ImageError(f"image cannot be read: {exc.strerror or exc}", path) from None
    if not data:
        raise ImageError("image file is empty", path)
    problem = container_problem(data)
    if problem:
        raise ImageError(problem, path)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise ImageError("image cannot be decoded", path)
    return img


FRAME_REF_SEP = "#"
"""``frames/cam0.mp4#000012`` names frame 12 (0-based, presentation order) of a video file: how a session's
``timestamps.csv`` lists the frames of a recording kept as a video (issue 16, docs/video.md)."""


def frame_ref(path: str | Path) -> tuple[Path, int] | None:
    """``(video path, frame index)`` when ``path`` names one frame of a video file, else None."""
    from .videoio import VIDEO_SUFFIXES

    path = Path(path)
    stem, sep, index = path.name.rpartition(FRAME_REF_SEP)
    if not sep or not index.isdigit() or Path(stem).suffix.lower() not in VIDEO_SUFFIXES:
        return None
    return path.with_name(stem), int(index)


def image_exists(path: str | Path) -> bool:
    """Whether the image file is there (for a video frame ref ``rec.mp4#N``: the video)."""
    ref = frame_ref(path)
    return (ref[0] if ref else Path(path)).is_file()


def image_problem(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> tuple[np.ndarray | None, str | None]:
    """(image, None) when ``path`` reads, else (None, the ImageError's message without the path)."""
    try:
        return read_image(path, flags), None
    except ImageError as exc:
        return None, exc.message


# -- camera formats (issue 16): 16-bit, mono, raw Bayer ------------------------------------------------------

BAYER_PATTERNS = {"RGGB": cv2.COLOR_BayerRGGB2BGR, "BGGR": cv2.COLOR_BayerBGGR2BGR,
                  "GRBG": cv2.COLOR_BayerGRBG2BGR, "GBRG": cv2.COLOR_BayerGBRG2BGR}
"""Raw Bayer mosaics by the colours of their top-left 2x2 cell, read row by row (``RGGB``: R at (0, 0), G at
(0, 1) and (1, 0), B at (1, 1)), as GigE Vision names them (``BayerRG8`` = ``RGGB``). ``session.toml`` gives
it per camera (``bayer = "RGGB"``); OpenCV's own ``BayerBG`` codes name the same mosaics differently, so only
these four names are accepted."""


def demosaic(raw: np.ndarray, pattern: str, path: str | Path | None = None) -> np.ndarray:
    """Colour image (H, W, 3) BGR, same dtype, from a one-channel raw Bayer frame (uint8 or uint16).

    Raises ImageError naming ``path`` when the frame is not one 8/16-bit channel of even size or the
    pattern is unknown."""
    key = pattern.upper()
    if key not in BAYER_PATTERNS:
        raise ImageError(f"unknown Bayer pattern {pattern!r} (use {', '.join(BAYER_PATTERNS)})", path)
    if raw.ndim != 2 or raw.dtype not in (np.uint8, np.uint16):
        raise ImageError(f"a raw Bayer frame is one 8- or 16-bit channel, got shape {raw.shape} {raw.dtype}",
                         path)
    if raw.shape[0] % 2 or raw.shape[1] % 2:
        raise ImageError(f"a raw Bayer frame has an even size, got {raw.shape[1]}x{raw.shape[0]}", path)
    return cv2.cvtColor(raw, BAYER_PATTERNS[key])


def to_bgr8(img: np.ndarray, path: str | Path | None = None) -> np.ndarray:
    """(H, W, 3) uint8 BGR from a decoded frame: 8- or 16-bit, mono (H, W) or (H, W, 1), BGR or BGRA.

    16-bit values map to 8 bits by rounding ``v / 257`` (65535 -> 255, full range kept)."""
    if img.dtype == np.uint16:
        img = ((img.astype(np.uint32) + 128) // 257).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ImageError(f"unsupported sample type {img.dtype} (8- or 16-bit integers)", path)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if img.ndim == 3 and img.shape[2] == 3:
        return img
    raise ImageError(f"unsupported image shape {img.shape}", path)


def read_camera_image(path: str | Path, bayer: str | None = None) -> np.ndarray:
    """A camera's frame (JPEG, PNG or TIFF; 8 or 16 bit; colour, mono or, with ``bayer``, a raw mosaic) as
    (H, W, 3) uint8 BGR, through :func:`read_image`'s checks."""
    img = read_image(path, cv2.IMREAD_UNCHANGED)
    if bayer:
        img = demosaic(img if img.ndim == 2 else img[:, :, 0] if img.shape[2] == 1 else img, bayer, path)
    return to_bgr8(img, path)


def camera_image_problem(path: str | Path, bayer: str | None = None) -> tuple[np.ndarray | None, str | None]:
    """(BGR uint8 image, None) as :func:`read_camera_image` reads it, else (None, the problem)."""
    try:
        return read_camera_image(path, bayer), None
    except ImageError as exc:
        return None, exc.message
