"""The dataset's PNG encoder (multilog_bpy.dataset.png): exact round trips through libpng (OpenCV) and through
a strict reading by hand (chunk CRCs, zlib's adler32, filter bytes), for masks and 16-bit depth."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

from multilog_bpy.dataset import bop, png


def _read_png_by_hand(data: bytes) -> np.ndarray:
    assert data[:8] == png.PNG_SIGNATURE
    pos, chunks = 8, []
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        (crc,) = struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF, kind
        chunks.append((kind, body))
        pos += 12 + n
    assert [k for k, _ in chunks] == [b"IHDR", b"IDAT", b"IEND"]
    W, H, depth, ctype, comp, filt, inter = struct.unpack(">IIBBBBB", chunks[0][1])
    assert (ctype, comp, filt, inter) == (0, 0, 0, 0) and depth in (8, 16)
    raw = zlib.decompress(chunks[1][1])  # checks the adler32 trailer
    bpp = depth // 8
    rows = np.frombuffer(raw, np.uint8).reshape(H, 1 + W * bpp)
    assert not rows[:, 0].any()  # filter 0 everywhere
    pix = rows[:, 1:].copy()
    return pix.view(">u2").astype(np.uint16).reshape(H, W) if bpp == 2 else pix.reshape(H, W)


def _cases():
    rng = np.random.default_rng(5)
    yield np.zeros((7, 5), np.uint8)
    yield np.full((1, 9), 255, np.uint8)
    yield (rng.random((1024, 1296)) < 0.5).astype(np.uint8) * 255
    for H in (1, 2, 3, 17, 64, 65, 1023, 1024):  # every power-of-two decomposition of the zero rows
        a = np.zeros((H, 37), np.uint8)
        a[H // 2, 3:30] = 255
        yield a
    top = np.zeros((300, 101), np.uint8)
    top[0, 0] = 1
    yield top
    bottom = np.zeros((300, 101), np.uint16)
    bottom[-1, -1] = 65535
    yield bottom
    d = np.zeros((1024, 1296), np.uint16)
    d[200:640, 300:900] = rng.integers(1, 65536, (440, 600), dtype=np.uint16)  # high and low bytes differ
    yield d


@pytest.mark.parametrize("k", range(len(list(_cases()))))
def test_gray_png_round_trip(k):
    img = list(_cases())[k]
    data = png.encode_gray_png(img)
    assert np.array_equal(_read_png_by_hand(data), img)
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert back.dtype == img.dtype and np.array_equal(back.reshape(img.shape), img)
    assert png.encode_gray_png(img) == data  # deterministic (cached zero segments included)


def test_mask_png_is_0_255_and_matches_opencv_pixels():
    m = np.zeros((1024, 1296), bool)
    cv2.fillConvexPoly(m.view(np.uint8), np.array([[300, 200], [560, 260], [520, 470], [280, 420]]), 1)
    data = bop.encode_mask(m)
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert back.dtype == np.uint8 and set(np.unique(back)) == {0, 255}
    assert np.array_equal(back, np.where(m, 255, 0).astype(np.uint8))
    assert len(data) < len(cv2.imencode(".png", back)[1])  # no bigger than OpenCV's file
    empty = cv2.imdecode(np.frombuffer(bop.encode_mask(np.zeros((4, 6), bool)), np.uint8), cv2.IMREAD_UNCHANGED)
    assert empty.shape == (4, 6) and not empty.any()
    assert bop.encode_mask(m.astype(np.uint8) * 7) == data  # any non-zero value is inside


def test_band_png_and_bad_input():
    band = np.arange(12, dtype=np.uint16).reshape(2, 6) + 1000
    data = png.encode_band_png(band, 3, 8)
    back = _read_png_by_hand(data)
    assert back.shape == (8, 6) and np.array_equal(back[3:5], band) and not back[:3].any() and not back[5:].any()
    with pytest.raises(ValueError, match="do not fit"):
        png.encode_band_png(band, 7, 8)
    with pytest.raises(ValueError, match="uint8 or uint16"):
        png.encode_gray_png(np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match="non-empty"):
        png.encode_mask_png(np.zeros((0, 3), bool))


def test_depth_quantisation_touches_only_the_band():
    d = np.zeros((50, 40), np.float32)
    d[10:12, 5:9] = [1000.4, 1000.6, np.inf, -3.0]
    d[30, 0] = np.nan
    q, n_over = bop.depth_to_uint16(d, 1.0)
    assert n_over == 0 and q.dtype == np.uint16
    assert q[10:12, 5:9].tolist() == [[1000, 1001, 0, 0]] * 2 and q.sum() == 2 * 2001


def _mask_cases():
    rng = np.random.default_rng(11)
    yield np.ones((3, 4), bool)                       # every row ends inside a run of 255
    one = np.zeros((5, 7), bool)
    one[4, 6] = True                                  # the last pixel only
    yield one
    wide = np.zeros((40, 1296), bool)
    wide[3:30, 1:1296] = True                         # runs far longer than one 258-byte match
    wide[10, :] = True
    wide[20, ::2] = True                              # runs of one pixel
    yield wide
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(1, 60, 2))
        yield rng.random((h, w)) < rng.random()
    blob = np.zeros((1024, 1296), bool)
    cv2.circle(blob.view(np.uint8), (700, 500), 260, 1, -1)
    yield blob


@pytest.mark.parametrize("k", range(len(list(_mask_cases()))))
def test_mask_png_deflated_from_runs_round_trips(k):
    """Masks are deflated from their runs (our own Huffman code and adler32): zlib's inflate (which checks the
    adler32 trailer) and libpng give back the exact 0/255 pixels."""
    m = list(_mask_cases())[k]
    want = np.where(m, 255, 0).astype(np.uint8)
    data = bop.encode_mask(m)
    assert np.array_equal(_read_png_by_hand(data), want)
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(back.reshape(m.shape), want)


def test_mask_png_of_a_crop_equals_that_of_the_full_mask():
    from multilog_bpy.dataset.types import MaskCrop

    rng = np.random.default_rng(3)
    full = np.zeros((300, 400), bool)
    full[120:180, 250:330] = rng.random((60, 80)) < 0.6
    full[120, 250] = full[179, 329] = True
    data = bop.encode_mask(full)
    # the crop, with and without empty border rows and columns, at its place in the image
    for x0, y0, x1, y1 in ((250, 120, 330, 180), (240, 100, 400, 200), (0, 0, 400, 300)):
        crop = MaskCrop(x0, y0, full[y0:y1, x0:x1], 300, 400)
        assert bop.encode_mask(crop) == data
    assert np.array_equal(_read_png_by_hand(bop.encode_mask(MaskCrop(0, 0, np.zeros((0, 0), bool), 6, 4))),
                          np.zeros((6, 4), np.uint8))
    with pytest.raises(ValueError, match="does not fit"):
        png.encode_mask_crop_png(np.ones((3, 3), bool), 398, 0, 300, 400)


def test_depth_band_png_equals_the_full_image_png():
    rng = np.random.default_rng(4)
    d = np.zeros((200, 150), np.uint16)
    d[60:90, 20:100] = rng.integers(1, 65536, (30, 80), dtype=np.uint16)
    band = d[40:120]                                  # a band with zero rows of its own at both ends
    assert bop.encode_depth(band, 40, 200) == bop.encode_depth(d)
    assert np.array_equal(_read_png_by_hand(bop.encode_depth(band, 40, 200)), d)
    empty = bop.encode_depth(np.zeros((0, 150), np.uint16), 0, 200)
    assert np.array_equal(_read_png_by_hand(empty), np.zeros((200, 150), np.uint16))
