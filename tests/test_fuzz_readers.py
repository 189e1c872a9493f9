"""Seeded fuzzing of every reader of user files (issue 21): Motive, Vicon and TUM exports, PLY (ASCII and
binary), ``timestamps.csv``, ``session.toml`` and the calibration JSON.

Each file is read once as made, then with random truncations and random byte replacements (a fixed seed and a
bounded number of cases, so that the test runs in seconds and fails the same way every time). The oracle:

* a reader raises only MultilogError subclasses (a traceback of anything else fails the test);
* when it returns, the result is the original one, or the mutation explains the change and cannot be told
  from real data: a replaced byte inside a number that still reads as a number (a value edit), a byte inside
  a binary PLY's vertex data, or a truncation that leaves a prefix of the records (the last one possibly cut
  inside a value) of a format that states no count;
* anything else (a changed result no rule explains) must at least be reported: a WARNING logged by the reader.
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import numpy as np
import pytest
from sessionkit import box_mesh, write_minimal_session

from multilog_bpy.calibration import Calibration, CameraCalibration, read_calibration, write_calibration
from multilog_bpy.camera import Camera
from multilog_bpy.errors import MultilogError
from multilog_bpy.mesh import read_ply, write_ply
from multilog_bpy.mocap import read_mocap
from multilog_bpy.session import read_timestamps
from multilog_bpy.session_rules import require_valid_session

MOCAP_DATA = Path(__file__).resolve().parent / "data" / "mocap"
SEED = 21
CASES_PER_FILE = 14
HOSTILE = b"\x00\xff,;\n\r\t \"'#[]{}=.-+eExX9"
NUMBER = re.compile(rb"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _mocap_digest(path: Path):
    """body -> one record (t, T, valid) per sample."""
    out = read_mocap(path)
    return {b: [(float(ti), tuple(np.nan_to_num(Ti, nan=-1.0).round(9).ravel()), bool(vi))
                for ti, Ti, vi in zip(t.t_mocap_s, t.T_mocap_marker, t.valid, strict=True)]
            for b, t in sorted(out.items())}


def _ply_digest(path: Path):
    m = read_ply(path)
    return [m.vertices_mm.round(9).tolist(), m.faces.tolist()]


def _timestamps_digest(path: Path):
    """The records, once the session rules every command applies (``session check``'s) accept the file."""
    require_valid_session(path.parents[2], "calibrate")
    return [(r.path, r.kind, r.t_cam_s) for r in read_timestamps(path, "cam0", path.parents[2], sort=False)]


def _session_digest(path: Path):
    """The loaded session, once the session rules accept it; tables of records as lists, the rest exact."""
    s = require_valid_session(path.parent, "calibrate")
    return {"name": s.name, "mocap": (tuple(str(f) for f in s.mocap.files), s.mocap.format, s.mocap.up_axis,
                                      s.mocap.units, s.mocap.max_gap_s, tuple(s.mocap.tum_bodies)),
            "board": (s.board.body, s.board.cols, s.board.rows, s.board.square_mm,
                      tuple(s.board.T_marker_corner0.ravel())),
            "cameras": [(c.name, str(c.intrinsics), c.clock_offset_s) for c in s.cameras],
            "objects": [(o.name, o.obj_id, o.object_class, str(o.mesh), o.body, tuple(o.T_marker_model.ravel()))
                        for o in s.objects]}


def _calibration_digest(path: Path):
    return json.loads(json.dumps(read_calibration(path).to_dict()))


def _write_inputs(root: Path) -> dict[str, tuple[Path, object, bool]]:
    """name -> (file, digest function, whether the format states its record count)."""
    session = write_minimal_session(root / "s", n_board=2, n_frames=3)
    write_ply(root / "box_bin.ply", box_mesh())
    ascii_ply = root / "box_ascii.ply"
    v = box_mesh().vertices_mm
    f = box_mesh().faces
    ascii_ply.write_text("ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\n"
                         "property float z\nelement face 12\nproperty list uchar int vertex_indices\nend_header\n"
                         + "".join(f"{a:g} {b:g} {c:g}\n" for a, b, c in v)
                         + "".join(f"3 {a} {b} {c}\n" for a, b, c in f))
    cam = Camera("cam0", 64, 48, np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]]),
                 dist=np.array([-0.1, 0.01, 0.0, 0.0, 0.0]))
    T = np.eye(4)
    T[:3, 3] = [100.0, -2000.0, 1500.0]
    write_calibration(root / "calibration.json", Calibration(cameras={"cam0": CameraCalibration(cam, T, 0.01)}))
    return {
        "motive": (MOCAP_DATA / "motive_quat_m_yup.csv", _mocap_digest, False),
        "vicon_tracker": (MOCAP_DATA / "vicon_tracker.csv", _mocap_digest, False),
        "vicon_nexus": (MOCAP_DATA / "vicon_nexus.csv", _mocap_digest, False),
        "tum": (MOCAP_DATA / "tum_Board.txt", _mocap_digest, False),
        "ply_binary": (root / "box_bin.ply", _ply_digest, True),
        "ply_ascii": (ascii_ply, _ply_digest, True),
        "timestamps": (session / "cameras/cam0/timestamps.csv", _timestamps_digest, False),
        "session_toml": (session / "session.toml", _session_digest, False),
        "calibration": (root / "calibration.json", _calibration_digest, True),
    }


def _mutations(data: bytes, rng: np.random.Generator) -> list[tuple[str, bytes, int]]:
    """(description, mutated bytes, position) for CASES_PER_FILE mutations: half truncations, half byte
    replacements."""
    out = []
    for k in range(CASES_PER_FILE):
        pos = int(rng.integers(1, len(data)))
        if k % 2 == 0:
            out.append((f"truncated at byte {pos}", data[:pos], pos))
        else:
            new = HOSTILE[int(rng.integers(len(HOSTILE)))]
            if new == data[pos]:
                new = ord("x") if data[pos] != ord("x") else ord("#")
            out.append((f"byte {pos} {bytes([data[pos]])!r} -> {bytes([new])!r}",
                        data[:pos] + bytes([new]) + data[pos + 1:], pos))
    return out


def _token_at(data: bytes, pos: int) -> bytes:
    lo = pos
    while lo > 0 and data[lo - 1:lo] not in b", \t\r\n[]=":
        lo -= 1
    hi = pos
    while hi < len(data) and data[hi:hi + 1] not in b", \t\r\n[]=":
        hi += 1
    return data[lo:hi]


def _explained(name: str, original: bytes, mutated: bytes, pos: int, before, after, states_count: bool) -> bool:
    """Whether a changed result is one the mutation may produce silently (see the module docstring)."""
    if len(mutated) == len(original):                  # a replaced byte
        if name == "ply_binary":
            return pos > original.find(b"end_header")
        if NUMBER.match(_token_at(mutated, pos)) and NUMBER.match(_token_at(original, pos)):
            return True
        return name in ("session_toml", "timestamps") and _in_name(original, pos, name)
    if states_count:
        return False
    return _is_prefix(before, after)


def _in_name(data: bytes, pos: int, name: str) -> bool:
    """Whether ``pos`` lies inside a name: a quoted TOML string, or the image path (first cell) of a
    timestamps row. Names the session rules cannot check against anything (an object's class, the session's
    name) are data like any other."""
    line_start = data.rfind(b"\n", 0, pos) + 1
    before = data[line_start:pos]
    if name == "session_toml":
        return before.count(b'"') % 2 == 1
    return b"," not in before and line_start > 0


def _is_prefix(before, after) -> bool:
    """``after`` holds the leading records of ``before`` (the last one may differ: cut inside a value)."""
    if isinstance(before, dict):
        if set(after) - set(before):
            return False
        # mocap bodies (or session tables): every list shortened or equal; a body may vanish entirely
        return all(_is_prefix(before[k], after[k]) for k in after)
    if isinstance(before, list) and isinstance(after, list):
        if len(after) > len(before):
            return False
        return after[:-1] == before[:len(after) - 1] if after else True
    return before == after


@pytest.mark.parametrize("name", ["motive", "vicon_tracker", "vicon_nexus", "tum", "ply_binary", "ply_ascii",
                                  "timestamps", "session_toml", "calibration"])
def test_reader_survives_truncation_and_byte_flips(name, tmp_path, caplog):
    inputs = _write_inputs(tmp_path / "in")
    src, digest, states_count = inputs[name]
    original = src.read_bytes()
    work = src                           # our own copies are mutated in place (timestamps: paths are session-relative)
    if not src.is_relative_to(tmp_path):
        work = tmp_path / src.name       # the shared test data are copied first
        work.write_bytes(original)
    before = digest(work)
    rng = np.random.default_rng([SEED, sum(name.encode())])
    unexplained = []
    for what, data, pos in _mutations(original, rng):
        work.write_bytes(data)
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            try:
                after = digest(work)
            except MultilogError:
                continue
            except Exception as exc:  # noqa: BLE001 - the point of the test
                pytest.fail(f"{name}, {what}: {type(exc).__name__}: {exc} (a traceback, not a MultilogError)")
        if after == before or caplog.records:
            continue
        if not _explained(name, original, data, pos, before, after, states_count):
            unexplained.append(what)
    work.write_bytes(original)
    assert not unexplained, f"{name}: changed result, not reported, not explained: {unexplained}"
