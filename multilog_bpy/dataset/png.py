"""A fast PNG encoder for the dataset's masks and depth maps: grayscale, 8 or 16 bit, mostly zero.

A BOP mask or depth image is zero outside a band of rows around its objects. OpenCV's encoder filters and
deflates every pixel (3-4 ms for a 1296 x 1024 mask, 6-8 ms for a depth map); here only the rows between
the first and the last non-zero row are deflated. The all-zero rows above and below are deflate segments
made once per row length and count and reused: a deflate stream may be cut into independently compressed
segments, each ended by a sync flush (byte aligned, not final), followed by one empty final block. Every
row uses PNG filter 0 (none), zlib level 1 with the run-length strategy, as OpenCV's default flags.

The files are ordinary PNG (``IHDR`` grayscale, ``IDAT``, ``IEND``): libpng (``cv2.imdecode(...,
IMREAD_UNCHANGED)``) and a strict reading by hand (chunk CRCs, zlib's adler32, filter bytes) give back exactly
the array written (tests/test_png.py). Output is deterministic.
"""

from __future__ import annotations

import struct
import zlib
from functools import lru_cache

import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_LEVEL = 1
_FINAL_EMPTY_BLOCK = zlib.compressobj(_LEVEL, zlib.DEFLATED, -15).flush()  # b"\x03\x00"


def _compressor():
    return zlib.compressobj(_LEVEL, zlib.DEFLATED, -15, 8, zlib.Z_RLE)


def _deflate_segment(data) -> bytes:
    c = _compressor()
    return c.compress(data) + c.flush(zlib.Z_SYNC_FLUSH)


@lru_cache(maxsize=256)
def _zero_segment(n_bytes: int) -> bytes:
    return _deflate_segment(bytes(n_bytes))


def _zero_rows(n_rows: int, row_bytes: int) -> list:
    """Deflate segments of ``n_rows`` all-zero scanlines (filter byte included): a power-of-two
    decomposition of the count, so that a few cached segments serve every count."""
    out, k = [], 0
    while n_rows:
        if n_rows & 1:
            out.append(_zero_segment((1 << k) * row_bytes))
        n_rows >>= 1
        k += 1
    return out


def _adler_zeros(value: int, n_bytes: int) -> int:
    """adler32 continued over ``n_bytes`` zero bytes."""
    # adler32 over zeros: a = a, b = b + n * a (mod 65521)
    a, b = value & 0xFFFF, (value >> 16) & 0xFFFF
    b = (b + (n_bytes % 65521) * a) % 65521
    return (b << 16) | a


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def row_band(a: np.ndarray) -> tuple[int, int]:
    """First and one-past-last row of ``a`` holding a non-zero value ((0, 0) when none)."""
    rows = np.flatnonzero(a.any(1))
    return (int(rows[0]), int(rows[-1]) + 1) if rows.size else (0, 0)


def encode_gray_png(image: np.ndarray) -> bytes:
    """PNG bytes of a (H, W) uint8 or uint16 grayscale image (16-bit samples big-endian, as PNG wants)."""
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16) or 0 in img.shape:
        raise ValueError(f"encode_gray_png wants a non-empty (H, W) uint8 or uint16 array, got "
                         f"{img.shape} {img.dtype}")
    r0, r1 = row_band(img)
    return encode_band_png(img[r0:r1], r0, img.shape[0])


def encode_mask_png(mask: np.ndarray) -> bytes:
    """A 0/255 uint8 mask PNG of a (H, W) mask (non-zero = inside); only the rows holding pixels are
    converted."""
    m = np.asarray(mask)
    if m.ndim != 2 or 0 in m.shape:
        raise ValueError(f"encode_mask_png wants a non-empty (H, W) array, got {m.shape}")
    r0, r1 = row_band(m)
    band = m[r0:r1]
    band = (band.view(np.uint8) if band.dtype == np.bool_ else (band != 0).view(np.uint8)) * np.uint8(255)
    return encode_band_png(band, r0, m.shape[0])


def encode_band_png(band: np.ndarray, r0: int, height: int) -> bytes:
    """PNG of a (height, W) grayscale image that is zero except rows ``[r0, r0 + len(band))`` = ``band``
    ((n, W) uint8 or uint16)."""
    band = np.asarray(band)
    if band.ndim != 2 or band.dtype not in (np.uint8, np.uint16) or band.shape[1] == 0:
        raise ValueError(f"encode_band_png wants an (n, W) uint8 or uint16 band, got {band.shape} {band.dtype}")
    H, W = int(height), band.shape[1]
    r0 = int(r0)
    r1 = r0 + band.shape[0]
    if H <= 0 or r0 < 0 or r1 > H:
        raise ValueError(f"encode_band_png: rows [{r0}, {r1}) do not fit an image of height {H}")
    bpp = band.dtype.itemsize
    row_bytes = 1 + W * bpp
    segments = _zero_rows(r0, row_bytes)
    adler = _adler_zeros(1, r0 * row_bytes)
    if r1 > r0:
        raw = np.zeros((r1 - r0, row_bytes), np.uint8)  # filter byte 0 (none) on every row
        src = band.astype(">u2", copy=False) if bpp == 2 else band
        raw[:, 1:] = np.ascontiguousarray(src).view(np.uint8).reshape(r1 - r0, W * bpp)
        segments.append(_deflate_segment(raw))
        adler = zlib.adler32(raw, adler)
    segments += _zero_rows(H - r1, row_bytes)
    adler = _adler_zeros(adler, (H - r1) * row_bytes)
    idat = b"\x78\x01" + b"".join(segments) + _FINAL_EMPTY_BLOCK + struct.pack(">I", adler & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", W, H, 8 * bpp, 0, 0, 0, 0)
    return PNG_SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")
