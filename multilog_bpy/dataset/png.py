"""A fast PNG encoder for the dataset's masks and depth maps: grayscale, 8 or 16 bit, mostly zero.

A BOP mask or depth image is zero outside a band of rows around its objects. OpenCV's encoder filters and
deflates every pixel; here only the rows between the first and the last non-zero row are deflated. The
all-zero rows above and below are deflate segments made once per row length and count and reused: a
deflate stream may be cut into independently compressed segments, each ended by a sync flush (byte
aligned, not final), followed by one empty final block. Every row uses PNG filter 0 (none). The band of a
depth map is deflated by zlib (level 1, default strategy); the band of a mask is deflated from its runs of
0 and 255 directly (:func:`encode_mask_crop_png`), from a crop: no full-size mask is made.
``benchmarks/png_encode.py`` times both encoders against zlib's Z_RLE on the same rows (results in
``benchmarks/RESULTS.md``).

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


def _deflate_segment(data, strategy: int = zlib.Z_DEFAULT_STRATEGY) -> bytes:
    """Level 1. Image rows use the default strategy: Z_RLE (OpenCV's default) finds no repeats in 16-bit
    samples (``benchmarks/png_encode.py`` compares the two on depth bands; ``benchmarks/RESULTS.md``).
    The cached all-zero rows use Z_RLE (smaller than the default strategy's for runs of zeros)."""
    c = zlib.compressobj(_LEVEL, zlib.DEFLATED, -15, 8, strategy)
    return c.compress(data) + c.flush(zlib.Z_SYNC_FLUSH)


@lru_cache(maxsize=256)
def _zero_segment(n_bytes: int) -> bytes:
    return _deflate_segment(bytes(n_bytes), zlib.Z_RLE)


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
    return encode_gray_band_png(img, 0, img.shape[0])


def encode_gray_band_png(band: np.ndarray, r0: int, height: int) -> bytes:
    """PNG of a (height, W) grayscale image that is zero except rows ``[r0, r0 + len(band))`` = ``band``
    ((n, W) uint8 or uint16), whose own all-zero rows at either end are left out of the deflated band."""
    b0, b1 = row_band(band)
    return encode_band_png(band[b0:b1], int(r0) + b0 if b1 > b0 else 0, height)


def encode_mask_png(mask: np.ndarray) -> bytes:
    """A 0/255 uint8 mask PNG of a (H, W) mask (non-zero = inside); only the rows holding pixels are
    converted."""
    m = np.asarray(mask)
    if m.ndim != 2 or 0 in m.shape:
        raise ValueError(f"encode_mask_png wants a non-empty (H, W) array, got {m.shape}")
    return encode_mask_crop_png(m, 0, 0, m.shape[0], m.shape[1])


def encode_mask_crop_png(sub: np.ndarray, x: int, y: int, height: int, width: int) -> bytes:
    """The 0/255 mask PNG of a (height, width) image that is 0 outside ``sub`` ((h, w), non-zero = inside)
    placed at column ``x``, row ``y``; the same pixels as :func:`encode_mask_png` of the full-size mask.

    The rows holding pixels are deflated from their runs (:func:`_deflate_mask_rows`), never as bytes."""
    sub = np.asarray(sub)
    H, W = int(height), int(width)
    if sub.ndim != 2 or H <= 0 or W <= 0 or (sub.size and (x < 0 or y < 0 or x + sub.shape[1] > W
                                                            or y + sub.shape[0] > H)):
        raise ValueError(f"encode_mask_crop_png: a {sub.shape} crop at ({x}, {y}) does not fit {W}x{H}")
    r0, r1 = row_band(sub) if sub.size else (0, 0)
    rows = sub[r0:r1] if sub.dtype == np.bool_ else sub[r0:r1] != 0
    r0 += y
    r1 += y
    if r1 == r0:
        r0 = r1 = 0
    row_bytes = 1 + W
    segments = _zero_rows(r0, row_bytes)
    adler = _adler_zeros(1, r0 * row_bytes)
    if r1 > r0:
        seg, adler = _deflate_mask_rows(rows, int(x), W, adler)
        segments.append(seg)
    segments += _zero_rows(H - r1, row_bytes)
    adler = _adler_zeros(adler, (H - r1) * row_bytes)
    return _png(W, H, 8, segments, adler)


# -- masks deflated from their runs ------------------------------------------------------------------------
# A mask row is a few runs of 0 and 255. Each run is written as one literal byte followed by copies of the
# previous byte (deflate matches at distance 1, up to 258 bytes each), in one deflate block with a Huffman
# code made once for such data (RFC 1951 3.2.7, a "dynamic" block whose header is the same for every mask):
# a full 258-byte copy costs 2 bits, a literal 0 or 255 three; the block is closed by an empty stored block
# so that the next segment starts on a byte (as zlib's sync flush). Deflate writes its bit stream from the
# least significant bit of each byte: Huffman codes go most significant bit first, extra bits least
# significant first.

_MAX_MATCH = 258
_MOD_ADLER = 65521


def _canonical_codes(lengths: dict[int, int]) -> dict[int, tuple[int, int]]:
    """symbol -> (code bit-reversed for the LSB-first stream, length): the canonical Huffman code of the
    given code lengths (RFC 1951 3.2.2)."""
    max_len = max(lengths.values())
    bl_count = [0] * (max_len + 1)
    for n in lengths.values():
        bl_count[n] += 1
    code, next_code = 0, [0] * (max_len + 1)
    for bits in range(1, max_len + 1):  # bl_count[0] is 0: no symbol has length 0 here
        code = (code + bl_count[bits - 1]) << 1
        next_code[bits] = code
    out = {}
    for sym in sorted(lengths):
        n = lengths[sym]
        c = next_code[n]
        next_code[n] += 1
        out[sym] = (int(f"{c:0{n}b}"[::-1], 2), n)
    return out


def _length_symbol(length: int) -> tuple[int, int, int]:
    """(symbol, number of extra bits, extra value) of a match length 3..258 (RFC 1951 3.2.5)."""
    if length == _MAX_MATCH:
        return 285, 0, 0
    base, sym = 3, 257
    for n_extra, count in ((0, 8), (1, 4), (2, 4), (3, 4), (4, 4), (5, 4)):
        if length < base + count * (1 << n_extra):
            k = (length - base) >> n_extra
            return sym + k, n_extra, (length - base) - (k << n_extra)
        base += count * (1 << n_extra)
        sym += count
    raise ValueError(length)  # pragma: no cover


def _mask_code() -> tuple:
    """The block header (value and bit count arrays) and the symbol tables of the mask code."""
    # literal/length code lengths (a complete code: the Kraft sum is 1/2 + 2/8 + 3/64 + 26/128 = 1)
    lit_len = {285: 1, 0: 3, 255: 3}
    lit_len.update({s: 6 for s in (282, 283, 284)})
    lit_len.update({s: 7 for s in range(256, 282)})
    lit = _canonical_codes(lit_len)
    dist_code = (0, 1)  # the one distance code, 0 (distance 1), written with 1 bit
    # the header: BFINAL 0, BTYPE 10; HLIT = 286 - 257, HDIST = 1 - 1, HCLEN; then the code lengths of
    # the 286 literal/length and 1 distance symbols, themselves coded (0-runs with symbol 18)
    seq = [lit_len.get(sym, 0) for sym in range(286)] + [dist_code[1]]
    items = []  # (code-length symbol, extra bits, extra value)
    i = 0
    while i < len(seq):
        if seq[i] == 0:
            j = i
            while j < len(seq) and seq[j] == 0 and j - i < 138:
                j += 1
            assert j - i >= 11  # the only zeros are the 254 unused literals
            items.append((18, 7, j - i - 11))
            i = j
        else:
            items.append((seq[i], 0, 0))
            i += 1
    cl_len = {18: 2, 7: 2, 6: 2, 3: 3, 1: 3}
    cl = _canonical_codes(cl_len)
    order = [16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15]
    n_cl = max(k for k, sym in enumerate(order) if sym in cl_len) + 1
    header = [(4, 3), (286 - 257, 5), (0, 5), (n_cl - 4, 4)] + [(cl_len.get(sym, 0), 3) for sym in order[:n_cl]]
    for sym, n_extra, extra in items:
        header.append(cl[sym])
        if n_extra:
            header.append((extra, n_extra))
    lit_val = np.zeros(256, np.uint64)
    lit_bits = np.zeros(256, np.int64)
    for v in (0, 255):
        lit_val[v], lit_bits[v] = lit[v]
    match_val, match_bits = np.zeros(_MAX_MATCH + 1, np.uint64), np.zeros(_MAX_MATCH + 1, np.int64)
    for n in range(3, _MAX_MATCH + 1):
        sym, n_extra, extra = _length_symbol(n)
        code, bits = lit[sym]
        match_val[n] = code | (extra << bits) | (dist_code[0] << (bits + n_extra))
        match_bits[n] = bits + n_extra + dist_code[1]
    eob = lit[256]
    return (np.array([v for v, _ in header], np.uint64), np.array([b for _, b in header], np.int64), eob,
            lit_val, lit_bits, match_val, match_bits)


_HEAD_VAL, _HEAD_BITS, _EOB, _LIT_VAL, _LIT_BITS, _MATCH_VAL, _MATCH_BITS = _mask_code()


def _deflate_mask_rows(rows: np.ndarray, x: int, width: int, adler: int) -> tuple[bytes, int]:
    """Deflate segment of PNG scanlines (filter byte 0, then ``width`` bytes) whose pixels are 255 where the
    bool ``rows`` (n, w) placed at column ``x`` are true, else 0; and ``adler`` (zlib's adler32) continued
    over those bytes. Both come from the runs, in a few vectorised steps."""
    n, w = rows.shape
    row_bytes = 1 + width
    padded = np.zeros((n, w + 2), np.int8)
    padded[:, 1:-1] = rows
    # a run of 255 starts at pixel k where step[., k] = 1 and ends before pixel k where it is -1: in each row
    # starts and ends alternate, so the non-zero steps in row-major order are start, end, start, end, ...
    flat = np.flatnonzero(np.diff(padded, axis=1))
    edges = flat // (w + 1) * row_bytes + 1 + x + flat % (w + 1)
    total = n * row_bytes
    # runs alternate 0 and 255, starting with 0 (every row starts with its filter byte)
    bounds = np.concatenate(([0], edges, [total]))
    lengths = np.diff(bounds)
    values = np.zeros(len(lengths), np.int64)
    values[1::2] = 255
    if lengths[-1] == 0:  # the last row ends inside a run of 255
        lengths, values = lengths[:-1], values[:-1]
    # adler32: a = 1 + sum of bytes, b = sum of a after each byte (mod 65521), run by run
    a0, b0 = adler & 0xFFFF, (adler >> 16) & 0xFFFF
    sums = values * lengths
    a_before = a0 + np.concatenate(([0], np.cumsum(sums)[:-1]))
    b = (b0 + int((lengths % _MOD_ADLER * (a_before % _MOD_ADLER) % _MOD_ADLER).sum())
         + int((values * (lengths * (lengths + 1) // 2 % _MOD_ADLER) % _MOD_ADLER).sum())) % _MOD_ADLER
    a = (a0 + int(sums.sum())) % _MOD_ADLER
    # symbols: per run one literal, then full 258-byte matches, then the rest (a match, or 1-2 literals)
    rest = lengths - 1
    n_full, tail = rest // _MAX_MATCH, rest % _MAX_MATCH
    n_sym = 1 + n_full + np.where(tail >= 3, 1, tail)
    first = np.concatenate(([0], np.cumsum(n_sym)[:-1]))
    run = np.repeat(np.arange(len(lengths)), n_sym)
    t = np.arange(int(n_sym.sum())) - first[run]
    v = values[run]
    is_full = (t >= 1) & (t <= n_full[run])
    is_tail = (t == n_full[run] + 1) & (tail[run] >= 3)
    match_len = np.where(is_full, _MAX_MATCH, np.where(is_tail, tail[run], 0))
    is_match = match_len > 0
    val = np.where(is_match, _MATCH_VAL[match_len], _LIT_VAL[v])
    bits = np.where(is_match, _MATCH_BITS[match_len], _LIT_BITS[v])
    # the block header, the symbols, end of block, then an empty stored block's header (3 zero bits);
    # padded to the byte, then its LEN 0 and NLEN 0xFFFF
    val = np.concatenate((_HEAD_VAL, val, [_EOB[0], 0])).astype(np.uint64)
    bits = np.concatenate((_HEAD_BITS, bits, [_EOB[1], 3]))
    pos = np.concatenate(([0], np.cumsum(bits)[:-1]))
    n_bits = int(pos[-1] + bits[-1])
    word, shift = pos >> 5, (pos & 31).astype(np.uint64)
    wide = val << shift  # < 2**50: the low 32 bits go to ``word``, the rest to ``word + 1``
    n_words = (n_bits + 31) // 32 + 1
    acc = np.bincount(word, weights=(wide & np.uint64(0xFFFFFFFF)).astype(np.float64), minlength=n_words)
    acc += np.bincount(word + 1, weights=(wide >> np.uint64(32)).astype(np.float64), minlength=n_words)
    data = acc.astype(np.uint32).astype("<u4").tobytes()[:(n_bits + 7) // 8]
    return data + b"\x00\x00\xff\xff", (b << 16) | a


def _png(width: int, height: int, depth_bits: int, segments: list, adler: int) -> bytes:
    idat = b"\x78\x01" + b"".join(segments) + _FINAL_EMPTY_BLOCK + struct.pack(">I", adler & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", width, height, depth_bits, 0, 0, 0, 0)
    return PNG_SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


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
        adler = zlib.adler32(raw.data, adler)
    segments += _zero_rows(H - r1, row_bytes)
    adler = _adler_zeros(adler, (H - r1) * row_bytes)
    return _png(W, H, 8 * bpp, segments, adler)
