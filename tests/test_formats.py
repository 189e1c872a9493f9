"""Calibration file and PLY meshes: round trips through files, errors that name the file."""

import json

import numpy as np
import pytest
from sessionkit import box_mesh

from multilog_bpy.calibration import Calibration, CameraCalibration, read_calibration, write_calibration
from multilog_bpy.camera import Camera
from multilog_bpy.errors import FormatError, InputError
from multilog_bpy.mesh import Mesh, read_ply, write_ply
from multilog_bpy.transforms import T_from_euler


def _calib():
    cam = Camera("cam0", 1296, 1024, [[700, 0, 650.5], [0, 690, 509.2], [0, 0, 1]], [-0.25, 0.08, 1e-3, -5e-4, 0])
    cc = CameraCalibration(cam, T_from_euler("xyz", [120, 5, 30], [5000, -3000, 4000]), clock_offset_s=-0.012,
                           rms_px=0.31, n_views=14, extra={"uncertainty": {"center_mm": 0.8}})
    return Calibration({"cam0": cc}, T_from_euler("xyz", [0, 0, 1], [10, 5, 0]), extra={"method": "joint"})


def test_calibration_round_trip_is_exact_and_deterministic(tmp_path):
    p = tmp_path / "calibration.json"
    write_calibration(p, _calib())
    d = json.loads(p.read_text())
    assert d["format"] == "multilog-calibration/2" and d["method"] == "joint"
    c = d["cameras"]["cam0"]
    assert set(c) >= {"width", "height", "K", "dist", "T_mocap_cam", "clock_offset_s", "rms_px", "n_views"}
    back = read_calibration(p)
    np.testing.assert_array_equal(back["cam0"].T_mocap_cam, _calib()["cam0"].T_mocap_cam)
    np.testing.assert_array_equal(back["cam0"].camera.dist, _calib()["cam0"].camera.dist)
    assert back["cam0"].extra == {"uncertainty": {"center_mm": 0.8}} and back["cam0"].clock_offset_s == -0.012
    first = p.read_bytes()
    write_calibration(p, back)
    assert p.read_bytes() == first
    assert not list(tmp_path.glob(".*tmp*")), "temporary file left behind"


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(format="x/1"), "not a calibration file"),
    (lambda d: d["cameras"]["cam0"].pop("K"), "missing key 'K'"),
    (lambda d: d["cameras"]["cam0"].update(T_mocap_cam=np.diag([1, 1, -1, 1]).tolist()), "det"),
    (lambda d: d["cameras"]["cam0"].update(dist=[1, 2, 3]), "dist must have"),
])
def test_bad_calibration_names_file(tmp_path, edit, message):
    p = tmp_path / "calibration.json"
    d = _calib().to_dict()
    edit(d)
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match=message) as info:
        read_calibration(p)
    assert str(p) in str(info.value)
    p.write_text("{ not json")
    with pytest.raises(InputError, match="invalid JSON at line 1"):
        read_calibration(p)


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, binary):
    m = box_mesh()
    colored = Mesh(m.vertices_mm, m.faces, np.tile([[10, 200, 30]], (8, 1)))
    write_ply(tmp_path / "b.ply", colored, binary=binary)
    back = read_ply(tmp_path / "b.ply")
    np.testing.assert_allclose(back.vertices_mm, m.vertices_mm, atol=1e-4)
    np.testing.assert_array_equal(back.faces, m.faces)
    np.testing.assert_array_equal(back.colors, colored.colors)
    info = back.models_info()
    assert info["size_x"] == pytest.approx(600) and info["min_z"] == pytest.approx(-140)
    assert info["diameter"] == pytest.approx(np.sqrt(600 ** 2 + 400 ** 2 + 280 ** 2), rel=1e-6)


def test_ply_quads_are_triangulated(tmp_path):
    p = tmp_path / "q.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
                 "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
                 "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    assert read_ply(p).faces.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_bad_ply(tmp_path):
    p = tmp_path / "bad.ply"
    p.write_text("solid stl\n")
    with pytest.raises(FormatError, match="not a PLY"):
        read_ply(p)
    write_ply(p, box_mesh())
    p.write_bytes(p.read_bytes()[:-20])
    with pytest.raises(FormatError, match="truncated"):
        read_ply(p)
    with pytest.raises(InputError, match="not found"):
        read_ply(tmp_path / "missing.ply")


def test_atomic_writes_get_normal_permissions(tmp_path):
    import os
    import stat

    from multilog_bpy.fileio import FILE_MODE, write_json

    write_json(tmp_path / "a.json", {"b": 1})
    mode = stat.S_IMODE(os.stat(tmp_path / "a.json").st_mode)
    assert mode == FILE_MODE and mode & stat.S_IRGRP, oct(mode)  # not mkstemp's 0600
