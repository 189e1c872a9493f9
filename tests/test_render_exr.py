"""The numpy OpenEXR reader/writer (no bpy needed)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from multilog_bpy.blender.exr import read_exr, write_exr
from multilog_bpy.errors import FormatError


def _channels():
    rng = np.random.default_rng(7)
    return {
        "ViewLayer.Depth.Z": rng.normal(size=(23, 41)).astype(np.float32) * 1e3,
        "ViewLayer.Object Index.X": rng.integers(0, 9, (23, 41)).astype(np.float32),
        "half": rng.normal(size=(23, 41)).astype(np.float16),
        "uint": rng.integers(0, 2 ** 32 - 1, (23, 41), dtype=np.uint64).astype(np.uint32),
    }


@pytest.mark.parametrize("compression", ["NONE", "ZIPS", "ZIP"])
def test_round_trip_bit_exact(tmp_path, compression):
    ch = _channels()
    # a smooth channel so that ZIP really compresses (and the predictor is exercised)
    ch["smooth"] = np.tile(np.linspace(0, 1, 41, dtype=np.float32), (23, 1))
    path = tmp_path / f"t_{compression}.exr"
    write_exr(path, ch, compression=compression)
    out = read_exr(path)
    assert sorted(out) == sorted(ch)
    for k, v in ch.items():
        assert out[k].dtype == v.dtype and out[k].shape == (23, 41)
        assert np.array_equal(out[k].view(np.uint8), v.view(np.uint8)), k
    if compression != "NONE":  # the smooth channel alone must really be compressed
        write_exr(tmp_path / "s.exr", {"smooth": ch["smooth"]}, compression=compression)
        write_exr(tmp_path / "s0.exr", {"smooth": ch["smooth"]})
        assert (tmp_path / "s.exr").stat().st_size < (tmp_path / "s0.exr").stat().st_size
        assert np.array_equal(read_exr(tmp_path / "s.exr")["smooth"], ch["smooth"])


def test_subset_and_missing_channel(tmp_path):
    ch = _channels()
    write_exr(tmp_path / "a.exr", ch)
    out = read_exr(tmp_path / "a.exr", channels=["half"])
    assert list(out) == ["half"]
    with pytest.raises(FormatError, match="lacks channel"):
        read_exr(tmp_path / "a.exr", channels=["nope"])


def test_bad_files_name_the_file(tmp_path):
    p = tmp_path / "bad.exr"
    p.write_bytes(b"not an exr at all")
    with pytest.raises(FormatError, match="bad.exr.*magic"):
        read_exr(p)
    # multi-part flag set
    p.write_bytes(struct.pack("<iI", 20000630, 2 | 0x1000) + b"\0")
    with pytest.raises(FormatError, match="multi-part"):
        read_exr(p)
    # truncated chunk data
    write_exr(p, {"Z": np.ones((5, 4), np.float32)})
    data = p.read_bytes()
    p.write_bytes(data[:-10])
    with pytest.raises(FormatError):
        read_exr(p)
