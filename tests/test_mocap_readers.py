"""Mocap readers: every layout of tests/data/mocap reads to the same poses; the real Motive 1.22 export."""

import csv
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from multilog_bpy.errors import FormatError, InputError
from multilog_bpy.mocap import C_ZUP_FROM_YUP, detect_format, load_session_trajectories, read_mocap
from multilog_bpy.mocap._table import read_text
from multilog_bpy.transforms import rotation_angle_deg

DATA = Path(__file__).parent / "data" / "mocap"
REAL = Path("/work/shared/data/motive-1.22-real/optitrack.csv")
TIMES = np.arange(8) / 100.0


def truth(body, t):
    """The motion written into every file (see tests/data/mocap/make_mocap_files.py), Z-up world, mm."""
    if body == "Board":
        axis, angle = np.array([0.3, -0.5, 0.8]), 0.4 + 1.5 * t
        p = np.array([400.0, -250.0, 900.0]) + np.array([120.0, 60.0, -30.0]) * t
    else:
        axis, angle = np.array([1.0, 0.2, -0.1]), -2.0 + 3.0 * t
        p = np.array([-300.0, 500.0, 150.0]) + np.array([-50.0, 10.0, 200.0]) * t
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    T[:3, 3] = p
    return T


LAYOUTS = {
    "motive_quat_m_yup.csv": ("motive", {}),
    "motive_euler_mm_nolabels.csv": ("motive", {}),
    "motive_euler_default_nounits.csv": ("motive", {"units": "cm"}),
    "vicon_tracker.csv": ("vicon", {}),
    "vicon_nexus.csv": ("vicon", {}),
}


def _read_all(name):
    fmt, kw = LAYOUTS[name]
    return read_mocap(DATA / name, **kw)


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_every_layout_reads_the_same_motion(name):
    trajs = _read_all(name)
    assert sorted(trajs) == ["Board", "Box"]
    for body, tr in trajs.items():
        np.testing.assert_allclose(tr.t_mocap_s, TIMES, atol=1e-12)
        expect_valid = np.array([not (body == "Box" and k == 3) for k in range(8)])
        np.testing.assert_array_equal(tr.valid, expect_valid)
        assert np.all(np.isnan(tr.T_mocap_marker[~tr.valid]))  # lost tracking: NaN, never zeros
        for k in np.flatnonzero(tr.valid):
            T = truth(body, TIMES[k])
            assert np.abs(tr.T_mocap_marker[k, :3, 3] - T[:3, 3]).max() < 1e-6  # mm
            ang = rotation_angle_deg(tr.T_mocap_marker[k, :3, :3].T @ T[:3, :3])
            assert np.radians(ang) < 1e-6
        assert tr.source.endswith(name)


def test_tum_files_read_the_same_motion_with_a_missing_line():
    for body in ("Board", "Box"):
        tr = read_mocap(DATA / f"tum_{body}.txt", body=body)[body]
        keep = [k for k in range(8) if not (body == "Box" and k == 3)]
        np.testing.assert_allclose(tr.t_mocap_s, TIMES[keep], atol=1e-12)
        for j, k in enumerate(keep):
            T = truth(body, TIMES[k])
            assert np.abs(tr.T_mocap_marker[j] - T).max() < 1e-6
    # default body name is the stem
    assert list(read_mocap(DATA / "tum_Box.txt")) == ["tum_Box"]


def test_layouts_agree_with_each_other():
    ref = _read_all("vicon_tracker.csv")
    for name in LAYOUTS:
        other = _read_all(name)
        for body in ref:
            v = ref[body].valid
            d = np.abs(other[body].T_mocap_marker[v] - ref[body].T_mocap_marker[v]).max()
            assert d < 1e-6, (name, body, d)


@pytest.mark.parametrize("name,fmt", [(n, f) for n, (f, _) in LAYOUTS.items()] + [("tum_Box.txt", "tum")])
def test_format_detected_from_content(name, fmt):
    assert detect_format(read_text(DATA / name), DATA / name) == fmt


def test_unknown_format_is_one_clear_error(tmp_path):
    p = tmp_path / "notes.csv"
    p.write_text("hello,world\n1,2\n")
    with pytest.raises(FormatError, match="unknown mocap format") as e:
        read_mocap(p)
    assert str(p) in str(e.value)


def test_y_up_conversion_by_hand(tmp_path):
    """Y-up position (1, 2, 3) m with identity rotation -> (1000, -3000, 2000) mm, rotation C (world only)."""
    p = tmp_path / "yup.csv"
    p.write_text("Format Version,1.23,Rotation Type,Quaternion,Length Units,Meters\n\n"
                 ",Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body\n"
                 ",Name,B,B,B,B,B,B,B\n,ID,1,1,1,1,1,1,1\n"
                 ",,Rotation,Rotation,Rotation,Rotation,Position,Position,Position\n"
                 "Frame,Time (Seconds),X,Y,Z,W,X,Y,Z\n0,0.0,0,0,0,1,1,2,3\n")
    T = read_mocap(p)["B"].T_mocap_marker[0]
    np.testing.assert_allclose(T[:3, 3], [1000.0, -3000.0, 2000.0])
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    np.testing.assert_allclose(C_ZUP_FROM_YUP[:3, :3] @ [1, 2, 3], [1, -3, 2])
    # up_axis='z' keeps the file's world
    T = read_mocap(p, up_axis="z")["B"].T_mocap_marker[0]
    np.testing.assert_allclose(T, [[1, 0, 0, 1000], [0, 1, 0, 2000], [0, 0, 1, 3000], [0, 0, 0, 1]])


def test_units_never_guessed():
    with pytest.raises(InputError, match="does not state its length units") as e:
        read_mocap(DATA / "motive_euler_default_nounits.csv")
    assert "motive_euler_default_nounits.csv" in str(e.value)
    with pytest.raises(InputError, match="states length units 'm' but 'mm' was given"):
        read_mocap(DATA / "motive_quat_m_yup.csv", units="mm")
    # stated and given alike is fine; mm vs cm scales by 10
    a = read_mocap(DATA / "motive_euler_default_nounits.csv", units="cm")["Board"].T_mocap_marker[0, :3, 3]
    b = read_mocap(DATA / "motive_euler_default_nounits.csv", units="mm")["Board"].T_mocap_marker[0, :3, 3]
    np.testing.assert_allclose(a, 10 * b)


def test_body_filter():
    assert list(read_mocap(DATA / "vicon_tracker.csv", body="Box")) == ["Box"]
    with pytest.raises(InputError, match="no rigid body 'Nope'"):
        read_mocap(DATA / "vicon_tracker.csv", body="Nope")


def test_real_motive_122_export():
    with pytest.raises(InputError, match="does not state its length units"):
        read_mocap(REAL)
    trajs = read_mocap(REAL, units="mm")
    assert sorted(trajs) == ["RigidBody 01", "RigidBody 02"]
    for tr in trajs.values():
        assert len(tr) == 227 and tr.n_valid == 227
        assert abs(tr.rate_hz - 60.0) < 1e-3  # export rate 60 Hz (times rounded to 1 us), capture 240 Hz
        assert abs(tr.duration_s - 3.766667) < 1e-9
    # Frame 0 of RigidBody 01, by hand: Euler XYZ (deg) -5.911591, 29.923708, 2.317891, position
    # (-10.650912, 155.687256, -27.749178), Y-up -> Z-up.
    T = trajs["RigidBody 01"].T_mocap_marker[0]
    R_yup = Rotation.from_euler("XYZ", [-5.911591, 29.923708, 2.317891], degrees=True).as_matrix()
    np.testing.assert_allclose(T[:3, :3], C_ZUP_FROM_YUP[:3, :3] @ R_yup, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [-10.650912, 27.749178, 155.687256], atol=1e-9)


def test_real_export_euler_convention_makes_markers_rigid():
    """The body's own markers, mapped into the marker frame with our reading of Motive's Euler XYZ
    (R = Rx Ry Rz), stay put over the take (<= 0.005 units); the other readings wobble more."""
    rows = list(csv.reader(REAL.read_text().splitlines()))
    names, axes = rows[3], rows[6]
    data = np.array([[float(c) if c else np.nan for c in r] for r in rows[7:]])
    tr = read_mocap(REAL, units="mm")["RigidBody 01"]
    cols = [c for c in range(len(names)) if names[c].startswith("RigidBody 01:") and axes[c] == "X"]
    assert len(cols) == 4
    R_inv = np.linalg.inv(tr.T_mocap_marker)
    spread = []
    for c in cols:
        p = data[:, c:c + 3] @ C_ZUP_FROM_YUP[:3, :3].T  # markers into our world (mm)
        p_body = np.einsum("nij,nj->ni", R_inv[:, :3, :3], p) + R_inv[:, :3, 3]
        spread.append(np.nanstd(p_body, axis=0).max())
    assert max(spread) < 0.005
    eul = data[:, 2:5]
    R_ext = Rotation.from_euler("xyz", eul, degrees=True).as_matrix()
    p = data[:, cols[0]:cols[0] + 3] - data[:, 5:8]
    assert np.nanstd(np.einsum("nji,nj->ni", R_ext, p), axis=0).max() > 2 * max(spread)


def _session(tmp_path, mocap_toml):
    (tmp_path / "session.toml").write_text(
        'format = "multilog-session/1"\nname = "t"\ncameras = []\n'
        '[board]\nbody = "Board"\ncols = 4\nrows = 3\nsquare_mm = 30.0\n' + mocap_toml)
    from multilog_bpy.session import load_session
    return load_session(tmp_path)


def test_load_session_trajectories_tum_and_units(tmp_path):
    for name in ("tum_Board.txt", "tum_Box.txt", "motive_euler_default_nounits.csv"):
        (tmp_path / name).write_bytes((DATA / name).read_bytes())
    s = _session(tmp_path, '[mocap]\nfiles = ["tum_Board.txt", "tum_Box.txt"]\nbodies = ["Board", "Box"]\n')
    trajs = load_session_trajectories(s)
    assert sorted(trajs) == ["Board", "Box"] and len(trajs["Box"]) == 7
    s = _session(tmp_path, '[mocap]\nfiles = ["motive_euler_default_nounits.csv"]\n')
    with pytest.raises(InputError, match="does not state its length units"):
        load_session_trajectories(s)
    s = _session(tmp_path, '[mocap]\nfiles = ["motive_euler_default_nounits.csv"]\nunits = "cm"\n')
    trajs = load_session_trajectories(s)
    np.testing.assert_allclose(trajs["Board"].T_mocap_marker[1], truth("Board", 0.01), atol=1e-6)
    s = _session(tmp_path, '[mocap]\nfiles = ["tum_Board.txt", "motive_euler_default_nounits.csv"]\n'
                           'units = "cm"\nbodies = ["Board"]\n')
    with pytest.raises(InputError, match="mocap body 'Board' also in"):
        load_session_trajectories(s)


def test_mocap_core_never_imports_bpy():
    import subprocess
    code = ("import sys, multilog_bpy.mocap, multilog_bpy.mocap.sync, multilog_bpy.commands.mocap; "
            "assert 'bpy' not in sys.modules and 'mathutils' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
