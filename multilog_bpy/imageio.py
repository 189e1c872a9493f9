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


def image_problem(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> tuple[np.ndarray | None, str | None]:
    """(image, None) when ``path`` reads, else (None, the ImageError's message without the path)."""
    try:
        return read_image(path, flags), None
    except ImageError as exc:
        return None, exc.message
