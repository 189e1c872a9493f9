"""A small OpenEXR reader/writer in numpy, for the renderer's Object Index and Depth passes.

No bpy here (it sits in ``blender/`` only because the renderer is its one user). It reads what our renderer
asks Blender to write: a single-part scanline file (``use_exr_interleave = True`` makes Blender's
multilayer EXR single-part) with FLOAT, HALF or UINT channels, compressed with NONE, ZIPS or ZIP. Other
files (tiled, multi-part, deep, PIZ/DWA/...) raise :class:`FormatError` naming the file; they are not what
the renderer produces.

Channel names are kept as written (Blender's multilayer names are ``<ViewLayer>.<Pass>.<Channel>``, e.g.
``ViewLayer.Object Index.X``, ``ViewLayer.Depth.Z``). The returned arrays span the data window, shape
``(H, W)``, row 0 = top (EXR's ``yMin``).

Format reference: "The OpenEXR File Layout" (openexr.com/en/latest/OpenEXRFileLayout.html).
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..fileio import atomic_path

MAGIC = 20000630
_PIXEL_DTYPES = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}
_COMPRESSION_NAMES = {0: "NONE", 1: "RLE", 2: "ZIPS", 3: "ZIP", 4: "PIZ", 5: "PXR24", 6: "B44", 7: "B44A",
                      8: "DWAA", 9: "DWAB"}
_LINES_PER_CHUNK = {0: 1, 2: 1, 3: 16}


def _read_header(data: bytes, path) -> tuple[dict, int]:
    """Parse the (single-part) header; returns (attributes, offset just past the header)."""
    if len(data) < 8 or struct.unpack_from("<i", data, 0)[0] != MAGIC:
        raise FormatError("not an OpenEXR file (bad magic number)", path)
    version = struct.unpack_from("<I", data, 4)[0]
    if version & 0x200:
        raise FormatError("tiled EXR files are not supported (expected scanlines)", path)
    if version & 0x800:
        raise FormatError("deep EXR files are not supported", path)
    if version & 0x1000:
        raise FormatError("multi-part EXR files are not supported (set use_exr_interleave)", path)
    pos = 8
    attrs: dict = {}
    try:
        while data[pos] != 0:
            end = data.index(b"\0", pos)
            name = data[pos:end].decode("latin-1")
            tend = data.index(b"\0", end + 1)
            typ = data[end + 1:tend].decode("latin-1")
            size = struct.unpack_from("<i", data, tend + 1)[0]
            start = tend + 5
            raw = data[start:start + size]
            if len(raw) != size:
                raise FormatError(f"header attribute {name!r} is truncated", path)
            attrs[name] = _decode_attr(typ, raw)
            pos = start + size
    except (IndexError, ValueError, struct.error):
        raise FormatError("truncated or malformed EXR header", path) from None
    return attrs, pos + 1


def _decode_attr(typ: str, raw: bytes):
    if typ == "chlist":
        chans = []
        p = 0
        while p < len(raw) and raw[p] != 0:
            end = raw.index(b"\0", p)
            name = raw[p:end].decode("latin-1")
            pixel_type, _linear, xs, ys = struct.unpack_from("<iB3xii", raw, end + 1)
            chans.append((name, pixel_type, xs, ys))
            p = end + 1 + 16
        return chans
    if typ == "box2i":
        return struct.unpack("<4i", raw)
    if typ == "compression" or typ == "lineOrder":
        return raw[0]
    if typ == "int":
        return struct.unpack("<i", raw)[0]
    if typ == "float":
        return struct.unpack("<f", raw)[0]
    if typ == "string":
        return raw.decode("latin-1")
    return raw


def _unzip(block: bytes, expected: int, path) -> bytes:
    """ZIP/ZIPS decoding: inflate, undo the byte predictor, de-interleave the two halves."""
    try:
        t = np.frombuffer(zlib.decompress(block), dtype=np.uint8)
    except zlib.error as exc:
        raise FormatError(f"corrupt ZIP block ({exc})", path) from None
    if t.size != expected:
        raise FormatError(f"ZIP block inflates to {t.size} bytes, expected {expected}", path)
    # predictor: out[0] = in[0], out[i] = out[i-1] + in[i] - 128 (mod 256) = cumsum(in)[i] - 128 i
    t = ((np.cumsum(t.astype(np.int64)) - 128 * np.arange(t.size)) % 256).astype(np.uint8)
    out = np.empty_like(t)
    half = (t.size + 1) // 2
    out[0::2] = t[:half]
    out[1::2] = t[half:]
    return out.tobytes()


def read_exr(path: str | Path, channels=None) -> dict[str, np.ndarray]:
    """Read channels of a single-part scanline EXR file.

    Args:
        path: the file.
        channels: names to return (all when None); a missing name raises FormatError.
    Returns:
        name -> (H, W) array over the data window: float32 for FLOAT, float16 for HALF, uint32 for UINT.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read EXR file: {exc}", path) from None
    attrs, pos = _read_header(data, path)
    for key in ("channels", "compression", "dataWindow"):
        if key not in attrs:
            raise FormatError(f"EXR header lacks {key!r}", path)
    comp = attrs["compression"]
    if comp not in _LINES_PER_CHUNK:
        raise FormatError(f"EXR compression {_COMPRESSION_NAMES.get(comp, comp)} is not supported "
                          "(NONE, ZIPS, ZIP are)", path)
    chans = sorted(attrs["channels"], key=lambda c: c[0])
    for name, ptype, xs, ys in chans:
        if ptype not in _PIXEL_DTYPES:
            raise FormatError(f"channel {name!r} has unknown pixel type {ptype}", path)
        if xs != 1 or ys != 1:
            raise FormatError(f"channel {name!r} is subsampled ({xs}x{ys}), not supported", path)
    x0, y0, x1, y1 = attrs["dataWindow"]
    W, H = x1 - x0 + 1, y1 - y0 + 1
    if W <= 0 or H <= 0:
        raise FormatError(f"empty data window {attrs['dataWindow']}", path)
    lines = _LINES_PER_CHUNK[comp]
    n_chunks = (H + lines - 1) // lines
    dtypes = [_PIXEL_DTYPES[c[1]] for c in chans]
    row_bytes = sum(dt.itemsize for dt in dtypes) * W
    offsets = np.frombuffer(data, dtype="<u8", count=n_chunks, offset=pos) if n_chunks else np.zeros(0)
    if offsets.size != n_chunks or (n_chunks and int(offsets.max()) >= len(data)):
        raise FormatError("EXR offset table is truncated or points past the end", path)
    # Gather the uncompressed scanlines, (H, row_bytes) uint8, in data-window order.
    try:
        raw = _gather(data, offsets, comp, lines, row_bytes, y0, H, path)
    except (ValueError, struct.error):
        raise FormatError("EXR scanline data is truncated or malformed", path) from None
    out: dict[str, np.ndarray] = {}
    col = 0
    wanted = None if channels is None else set(channels)
    for (name, _, _, _), dt in zip(chans, dtypes, strict=True):
        nbytes = dt.itemsize * W
        if wanted is None or name in wanted:
            out[name] = np.ascontiguousarray(raw[:, col:col + nbytes]).view(dt).reshape(H, W)
        col += nbytes
    if wanted is not None:
        missing = sorted(wanted - set(out))
        if missing:
            raise FormatError(f"EXR file lacks channel(s) {', '.join(missing)} (it has: "
                              f"{', '.join(c[0] for c in chans)})", path)
    return out


def _gather(data: bytes, offsets, comp: int, lines: int, row_bytes: int, y0: int, H: int,
            path) -> np.ndarray:
    """The uncompressed scanlines of every chunk, ``(H, row_bytes) uint8`` in data-window order (a view
    into ``data`` for an uncompressed file written in increasing y, as Blender writes them)."""
    n_chunks = len(offsets)
    if comp == 0 and n_chunks and np.all(np.diff(offsets.astype(np.int64)) == 8 + row_bytes):
        rec = np.dtype([("y", "<i4"), ("n", "<i4"), ("d", np.uint8, (row_bytes,))])
        arr = np.frombuffer(data, dtype=rec, count=H, offset=int(offsets[0]))
        order = arr["y"] - y0
        if np.any(arr["n"] != row_bytes) or not np.array_equal(np.sort(order), np.arange(H)):
            raise FormatError("EXR scanline chunks are inconsistent", path)
        if np.array_equal(order, np.arange(H)):
            return arr["d"]  # no copy: the channels are cut out of it below
        raw = np.empty((H, row_bytes), dtype=np.uint8)
        raw[order] = arr["d"]
        return raw
    raw = np.empty((H, row_bytes), dtype=np.uint8)
    for off in offsets:
        off = int(off)
        y, size = struct.unpack_from("<ii", data, off)
        block = data[off + 8:off + 8 + size]
        r0 = y - y0
        nrows = min(lines, H - r0)
        if r0 < 0 or nrows <= 0 or len(block) != size:
            raise FormatError(f"EXR chunk at byte {off} is out of range or truncated", path)
        expected = nrows * row_bytes
        if size == expected:  # stored uncompressed (also allowed for ZIP when it would not shrink)
            dec = block
        elif comp in (2, 3):
            dec = _unzip(block, expected, path)
        else:
            raise FormatError(f"EXR chunk at byte {off} has {size} bytes, expected {expected}", path)
        raw[r0:r0 + nrows] = np.frombuffer(dec, dtype=np.uint8).reshape(nrows, row_bytes)
    return raw


def _zip(raw: bytes) -> bytes:
    t = np.frombuffer(raw, dtype=np.uint8)
    half = (t.size + 1) // 2
    inter = np.empty_like(t)
    inter[:half] = t[0::2]
    inter[half:] = t[1::2]
    d = inter.astype(np.int64)
    d[1:] = (np.diff(d) + 128) % 256
    return zlib.compress(d.astype(np.uint8).tobytes())


def write_exr(path: str | Path, channels: dict[str, np.ndarray], *, compression: str = "NONE") -> None:
    """Write ``channels`` (name -> (H, W) float32 / float16 / uint32 arrays) as a single-part scanline EXR.

    ``compression`` is 'NONE', 'ZIPS' or 'ZIP'. Used by the tests (round trips) and for debugging output.
    """
    codes = {"NONE": 0, "ZIPS": 2, "ZIP": 3}
    if compression not in codes:
        raise ValueError(f"compression must be one of {sorted(codes)}")
    comp = codes[compression]
    names = sorted(channels)
    arrays = []
    for n in names:
        a = np.asarray(channels[n])
        if a.dtype == np.float64:
            a = a.astype(np.float32)
        arrays.append(a)
    H, W = arrays[0].shape
    ptype = {np.dtype(np.float32): 2, np.dtype(np.float16): 1, np.dtype(np.uint32): 0}
    chlist = b"".join(n.encode("latin-1") + b"\0" + struct.pack("<iB3xii", ptype[a.dtype], 0, 1, 1)
                      for n, a in zip(names, arrays, strict=True)) + b"\0"

    def attr(name, typ, raw):
        return name.encode() + b"\0" + typ.encode() + b"\0" + struct.pack("<i", len(raw)) + raw

    header = struct.pack("<iI", MAGIC, 2)
    header += attr("channels", "chlist", chlist)
    header += attr("compression", "compression", bytes([comp]))
    header += attr("dataWindow", "box2i", struct.pack("<4i", 0, 0, W - 1, H - 1))
    header += attr("displayWindow", "box2i", struct.pack("<4i", 0, 0, W - 1, H - 1))
    header += attr("lineOrder", "lineOrder", b"\0")
    header += attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
    header += attr("screenWindowCenter", "v2f", struct.pack("<2f", 0, 0))
    header += attr("screenWindowWidth", "float", struct.pack("<f", 1.0))
    header += b"\0"
    rows = np.concatenate([a.astype(a.dtype.newbyteorder("<")).view(np.uint8).reshape(H, -1)
                           for a in arrays], axis=1)
    lines = _LINES_PER_CHUNK[comp]
    chunks = []
    for y in range(0, H, lines):
        raw = rows[y:y + lines].tobytes()
        if comp:
            z = _zip(raw)
            raw = z if len(z) < len(raw) else raw
        chunks.append(struct.pack("<ii", y, len(raw)) + raw)
    table_start = len(header)
    offsets, pos = [], table_start + 8 * len(chunks)
    for c in chunks:
        offsets.append(pos)
        pos += len(c)
    payload = header + struct.pack(f"<{len(offsets)}Q", *offsets) + b"".join(chunks)
    with atomic_path(path) as tmp:
        tmp.write_bytes(payload)
