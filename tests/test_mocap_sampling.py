"""Trajectory.sample (lerp + SLERP, gaps, ends) against analytic motion, and the Motive writer round trip."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from multilog_bpy.mocap import Trajectory, read_mocap, trajectory_from_arrays, write_motive_csv
from multilog_bpy.transforms import pose_error


def analytic(t):
    """Constant angular velocity (2 rad/s about a fixed body axis) and a 500 mm circle at 1 rad/s."""
    R0 = Rotation.from_rotvec([0.3, -1.0, 0.5])
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    R = R0 * Rotation.from_rotvec(np.outer(2.0 * t, axis))
    p = np.stack([500 * np.cos(t), 500 * np.sin(t), 100.0 + 20.0 * t], -1)
    T = np.zeros((t.size, 4, 4))
    T[:, :3, :3] = R.as_matrix()
    T[:, :3, 3] = p
    T[:, 3, 3] = 1
    return T


def _traj(t, T, valid=None, body="b"):
    return Trajectory(body=body, t_mocap_s=t, T_mocap_marker=T,
                      valid=np.ones(t.size, bool) if valid is None else valid)


def test_slerp_against_constant_angular_velocity_120hz():
    t = np.arange(0, 2.0 + 1e-9, 1 / 120)
    tr = _traj(t, analytic(t))
    q = np.random.default_rng(0).uniform(0, 2.0, 2000)
    ps = tr.sample(q)
    assert ps.valid.all() and all(r is None for r in ps.reasons)
    dt, dr = pose_error(ps.T_mocap_marker, analytic(q))
    assert dr.max() < 0.01 and dt.max() < 0.01
    # SLERP is exact for a constant angular velocity; the circle's chord error is r (w dt)^2 / 8 = 4.3 um
    assert dr.max() < 1e-9
    assert 0.002 < dt.max() < 500 * (1 / 120) ** 2 / 8 + 1e-6


def test_exact_sample_and_ends():
    t = np.arange(5) * 0.01
    T = analytic(t)
    tr = _traj(t, T)
    ps = tr.sample([0.0, 0.04, -1e-3, 0.0401, 0.02 + 1e-12])
    np.testing.assert_array_equal(ps.valid, [True, True, False, False, True])
    assert ps.reasons[2] == "before start" and ps.reasons[3] == "after end"
    np.testing.assert_array_equal(ps.T_mocap_marker[0], T[0])
    np.testing.assert_array_equal(ps.T_mocap_marker[1], T[4])
    assert np.isnan(ps.T_mocap_marker[2]).all()


def test_gap_limit_and_lost_tracking():
    t = np.arange(20) * 0.01
    T = analytic(t)
    valid = np.ones(20, bool)
    valid[5:15] = False  # 0.05 .. 0.14 lost: valid neighbours 0.04 and 0.15, gap 0.11 s
    valid[:2] = False  # tracking starts at 0.02
    tr = _traj(t, T, valid)
    ps = tr.sample([0.1, 0.005, 0.035, 0.045])
    assert not ps.valid[0] and ps.reasons[0] == "gap of 0.110 s > 0.050 s (lost tracking)"
    assert not ps.valid[1] and ps.reasons[1] == "lost tracking"
    assert ps.valid[2] and not ps.valid[3]
    ps = tr.sample([0.1], max_gap_s=0.2)
    assert ps.valid[0]
    # linear between the neighbours 0.04 and 0.15
    u = (0.1 - 0.04) / 0.11
    np.testing.assert_allclose(ps.T_mocap_marker[0, :3, 3], (1 - u) * T[4, :3, 3] + u * T[15, :3, 3])
    # a gap in the time stamps (no invalid sample) says so without "lost tracking"
    tr2 = _traj(np.array([0.0, 0.01, 0.2, 0.21]), analytic(np.array([0.0, 0.01, 0.2, 0.21])))
    assert tr2.sample([0.1]).reasons[0] == "gap of 0.190 s > 0.050 s"
    # never tracked
    tr3 = _traj(t, T, np.zeros(20, bool))
    assert tr3.sample([0.1]).reasons[0] == "no valid sample"


def test_slerp_takes_the_shorter_arc_across_180_degrees():
    t = np.array([0.0, 0.01])
    R = Rotation.from_euler("z", [[170], [-170]], degrees=True).as_matrix()
    T = np.zeros((2, 4, 4))
    T[:, :3, :3] = R
    T[:, 3, 3] = 1
    mid = _traj(t, T).sample([0.005]).T_mocap_marker[0]
    np.testing.assert_allclose(mid[:3, :3], Rotation.from_euler("z", 180, degrees=True).as_matrix(), atol=1e-12)


def test_trajectory_validation():
    with pytest.raises(Exception, match="not strictly increasing"):
        _traj(np.array([0.0, 0.0]), analytic(np.array([0.0, 0.0])))
    tr = _traj(np.arange(3) * 0.1, analytic(np.arange(3) * 0.1), np.array([True, False, True]))
    assert tr.n_valid == 2 and abs(tr.longest_gap_s - 0.2) < 1e-12 and abs(tr.rate_hz - 10) < 1e-9


@pytest.mark.parametrize("up,units,rotation", [("y", "m", "quaternion"), ("z", "mm", "ZYX"),
                                               ("y", "cm", "XYZ"), ("z", "m", "YZX")])
def test_write_motive_round_trip(tmp_path, up, units, rotation):
    t = np.arange(50) / 240.0
    T = analytic(t * 20)
    valid = np.ones(50, bool)
    valid[[3, 17, 18]] = False
    trajs = {"Board": _traj(t, T, valid, "Board"), "Box 2": _traj(t, analytic(t * 7 + 1), body="Box 2")}
    p = tmp_path / "take.csv"
    write_motive_csv(p, trajs, up_axis=up, units=units, rotation=rotation, capture_rate_hz=240)
    back = read_mocap(p, up_axis=up)
    assert list(back) == ["Board", "Box 2"]
    for name, tr in trajs.items():
        b = back[name]
        np.testing.assert_array_equal(b.valid, tr.valid)
        np.testing.assert_allclose(b.t_mocap_s, t, atol=1e-10)
        dt, dr = pose_error(b.T_mocap_marker[tr.valid], tr.T_mocap_marker[tr.valid])
        assert dt.max() < 1e-6 and np.radians(dr.max()) < 1e-6
    assert "Rotation Type," + ("Quaternion" if rotation == "quaternion" else rotation) in p.read_text()
    # deterministic output
    text = p.read_text()
    write_motive_csv(p, trajs, up_axis=up, units=units, rotation=rotation, capture_rate_hz=240)
    assert p.read_text() == text


def test_trajectory_from_arrays_world_fix():
    from multilog_bpy.mocap import C_ZUP_FROM_YUP
    tr = trajectory_from_arrays("b", [0.0], [[0, 0, 0, 2.0]], [[1.0, 2.0, 3.0]], T_world_fix=C_ZUP_FROM_YUP)
    np.testing.assert_allclose(tr.T_mocap_marker[0], C_ZUP_FROM_YUP @ np.array(
        [[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1.0]]))
