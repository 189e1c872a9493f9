"""Clock offset and drift as unknowns of the joint solve (calib/joint.py ``ClockUnknown``): simulated rigs whose
board moves at every view (known velocity), the mocap poses taken at instants off by a known offset and drift
per camera; one camera exact (hardware-triggered, no clock unknown)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from multilog_bpy.calib.joint import ClockUnknown, solve_joint
from multilog_bpy.calib.localize import BoardView
from multilog_bpy.calib.session import board_twists
from multilog_bpy.calib.simulate import simulate_rig
from multilog_bpy.transforms import T_from_euler, pose_error

SPAN_S = 600.0
TRUE = {"cam1": (0.008, 0.0), "cam2": (-0.006, 30.0)}  # offset error (s) at t = 0, drift error (ppm)


def _rig(seed=3):
    """The rig with each view's time and twist; the views of cam1, cam2 carry the mocap pose at the instant their
    clock error puts them at (``T(t - dt)``, first order), cam0's the exact one."""
    rig = simulate_rig(n_cameras=3, n_views=14, noise_px=0.15, pose_noise_mm=0.2, pose_noise_deg=0.02,
                       scramble_order=False, seed=seed)
    rng = np.random.default_rng(seed)
    views = {}
    for n, vs in rig.views.items():
        t = np.sort(rng.uniform(0.0, SPAN_S, len(vs)))
        t[0] = 0.0
        off, ppm = TRUE.get(n, (0.0, 0.0))
        out = []
        for v, ti in zip(vs, t, strict=True):
            tw = np.concatenate([rng.normal(size=3) * 250.0, rng.normal(size=3) * 0.4])  # mm/s, rad/s
            true_v = BoardView(v.name, v.T_mocap_marker, v.corners_px, t_cam_s=float(ti), twist=tw)
            out.append(true_v.shifted(-(off + ppm * 1e-6 * ti)))  # the mocap sampled at the wrong instant
        views[n] = out
    return rig, views


def _solve(rig, views, clocks):
    init = {n: rig.T_mocap_cam[n] @ T_from_euler("xyz", [0.2, -0.1, 0.15], [4.0, -3.0, 5.0]) for n in rig.cameras}
    return solve_joint(rig.cameras, views, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm, clocks=clocks)


def test_offset_and_drift_are_found_by_the_joint_solve_and_the_poses_with_them():
    rig, views = _rig()
    clocks = {"cam1": ClockUnknown(ref_s=0.0, span_s=SPAN_S, drift=False),
              "cam2": ClockUnknown(ref_s=0.0, span_s=SPAN_S, drift=True)}
    j = _solve(rig, views, clocks)
    c0, c1, c2 = (j.cameras[n] for n in ("cam0", "cam1", "cam2"))
    assert c0.clock_offset_change_s == 0.0 and np.isnan(c0.sigma_clock_offset_s)  # exact: not an unknown
    # cam1: offset only (the truth has no drift); cam2: offset and drift
    assert abs(c1.clock_offset_change_s - 0.008) < max(3 * c1.sigma_clock_offset_s, 2e-4)
    assert np.isnan(c1.sigma_clock_drift_ppm) and c1.clock_drift_change_ppm == 0.0
    assert abs(c2.clock_offset_change_s + 0.006) < max(3 * c2.sigma_clock_offset_s, 2e-4)
    assert abs(c2.clock_drift_change_ppm - 30.0) < max(3 * c2.sigma_clock_drift_ppm, 1.0)
    assert 1e-5 < c1.sigma_clock_offset_s < 1e-3 and 0.05 < c2.sigma_clock_drift_ppm < 5.0
    # the views at the solved clock are the true ones again (the held-out errors are taken there)
    back = c2.at_solved_clock(views["cam2"])
    dt = -0.006 + 30e-6 * np.array([v.t_cam_s for v in views["cam2"]])
    want = [v.shifted(d).T_mocap_marker for v, d in zip(views["cam2"], dt, strict=True)]
    assert max(pose_error(a.T_mocap_marker, b)[0] for a, b in zip(back, want, strict=True)) < 0.2
    # the cameras are found as well as with the clocks known; with the clocks left wrong they are not
    j_known = _solve(rig, {n: [v.shifted(TRUE.get(n, (0, 0))[0] + TRUE.get(n, (0, 0))[1] * 1e-6 * v.t_cam_s)
                               for v in vs] for n, vs in views.items()}, None)
    j_wrong = _solve(rig, views, None)
    err = {k: {n: pose_error(r.cameras[n].T_mocap_cam, rig.T_mocap_cam[n]) for n in rig.cameras}
           for k, r in (("joint", j), ("known", j_known), ("wrong", j_wrong))}
    for n in ("cam1", "cam2"):
        assert err["joint"][n][0] < err["known"][n][0] + 0.5
        assert err["wrong"][n][0] > err["joint"][n][0] + 1.0


def test_a_clock_unknown_needs_every_views_time_and_twist():
    rig, views = _rig()
    views["cam1"][3] = BoardView("x", views["cam1"][3].T_mocap_marker, views["cam1"][3].corners_px)
    from multilog_bpy.errors import CalibrationError

    with pytest.raises(CalibrationError, match="camera 'cam1': a clock unknown of the joint solve needs every view's"):
        _solve(rig, views, {"cam1": ClockUnknown(0.0, SPAN_S)})


def test_shifted_moves_the_pose_along_the_twist_by_hand():
    T = np.eye(4)
    v = BoardView("a", T, np.zeros((1, 2)), t_cam_s=0.0, twist=np.array([100.0, 0, 0, 0, 0, np.pi]))
    s = v.shifted(0.5)  # 50 mm along x, a half turn (pi/2 rad) about z, applied in the mocap frame
    np.testing.assert_allclose(s.T_mocap_marker[:3, 3], [50.0, 0, 0])
    np.testing.assert_allclose(s.T_mocap_marker[:3, :3], Rotation.from_euler("z", 90, degrees=True).as_matrix(),
                               atol=1e-12)
    assert v.shifted(0.0) is v and BoardView("b", T, np.zeros((1, 2))).shifted(1.0).T_mocap_marker is T


def test_calibrate_solves_the_clocks_jointly_and_reports_what_it_changed(tiny_session):
    """The tiny studio (epoch clocks, offsets of seconds, drift up to 50 ppm, board waved over ~60 s): the clocks
    are estimated from the board rotations, then unknowns of the joint solve (drift too: the views span > 30 s,
    prior 0 +- 50 ppm); the report keeps the rotations' estimate and the instants stay within 3 bounds of the
    truth."""
    from multilog_bpy.calib.clock import instant_uncertainty_s
    from multilog_bpy.calib.session import DRIFT_PRIOR_PPM, _clock_estimate, calibrate_session
    from multilog_bpy.calibration import read_calibration
    from multilog_bpy.mocap.sync import image_t_mocap_s
    from multilog_bpy.session import load_session

    session = load_session(tiny_session)
    truth = read_calibration(tiny_session / "truth" / "calibration.json")
    calib, report = calibrate_session(session, "joint", heldout_folds=0, progress=False)
    for spec in session.cameras:
        ck = report["cameras"][spec.name]["clock"]
        assert ck["mode"] == "estimated" and "then unknowns of the joint solve" in ck["evidence"]
        assert f"(prior 0 +- {DRIFT_PRIOR_PPM:.0f} ppm)" in ck["evidence"] and ck["drift_solved"]
        rot = ck["board_rotations"]
        assert set(rot) == {"offset_s", "drift_ppm", "sigma_offset_s", "sigma_drift_ppm", "drift_solved"}
        assert ck["offset_s"] != rot["offset_s"] and -1.0 < ck["offset_drift_corr"] < 1.0
        cc = calib[spec.name]
        assert (cc.clock_offset_s, cc.clock_drift_ppm) == (ck["offset_s"], ck["drift_ppm"])
        t = np.array([r.t_cam_s for r in session.images(spec.name) if r.kind != "intrinsics"])
        tc = truth[spec.name]
        err = np.abs(cc.t_mocap_s(t) - image_t_mocap_s(t, tc.clock_offset_s, tc.clock_drift_ppm, tc.clock_ref_s))
        bound = instant_uncertainty_s(_clock_estimate(ck), t)
        assert bound.max() == pytest.approx(ck["instant_uncertainty_max_s"])
        assert (err <= 3 * bound).all() and err.max() < 5e-3, (spec.name, err.max(), bound.max())


def _waved_rig(seed=5, start=None, noise=False):
    """A rig whose board is waved hard around each view (1.4 rad/s, 25 rad/s^2; 300 mm/s, 4 m/s^2), its
    mocap a 240 Hz trajectory of that motion; cam1, cam2 start from clocks 25 / -20 ms off (cam2 also 20 ppm),
    so the first-order move along a view's twist misses the curve by ~0.5 deg and ~1 mm; cam0 exact."""
    from types import SimpleNamespace

    from multilog_bpy.mocap.trajectory import Trajectory

    rig = simulate_rig(n_cameras=3, n_views=14, noise_px=0.15, scramble_order=False, seed=seed)
    rng = np.random.default_rng(seed)
    # the start clock's error: offset (s), drift (ppm)
    start = {"cam1": (0.025, 0.0), "cam2": (-0.020, 20.0)} if start is None else start
    ts, Ts, at = [], [], {}
    t0 = 0.0
    for vs in rig.views.values():
        for k, v in enumerate(vs):
            t_true = t0 + 45.0 * k  # the view's true mocap instant
            w, al = rng.normal(size=3), rng.normal(size=3)
            w, al = 1.4 * w / np.linalg.norm(w), 25.0 * al / np.linalg.norm(al)
            vel, acc = rng.normal(size=3), rng.normal(size=3)
            vel, acc = 300.0 * vel / np.linalg.norm(vel), 4000.0 * acc / np.linalg.norm(acc)
            s = np.arange(-0.5, 0.5 + 1e-9, 1 / 240.0)
            for si in s:
                T = np.eye(4)
                T[:3, :3] = Rotation.from_rotvec(w * si + 0.5 * al * si ** 2).as_matrix() @ v.T_mocap_marker[:3, :3]
                T[:3, 3] = v.T_mocap_marker[:3, 3] + vel * si + 0.5 * acc * si ** 2
                ts.append(t_true + si)
                Ts.append(T)
            at[v.name] = t_true
        t0 += 1.0 + 45.0 * len(vs)
    Ts = np.stack(Ts)
    if noise:  # the demo studio's white mocap noise, 0.3 mm / 0.05 deg per axis and sample
        dR = Rotation.from_rotvec(np.radians(0.05) * rng.normal(size=(len(Ts), 3))).as_matrix()
        Ts[:, :3, :3] = dR @ Ts[:, :3, :3]
        Ts[:, :3, 3] += rng.normal(scale=0.3, size=(len(Ts), 3))
    traj = Trajectory("board", np.array(ts), Ts, np.ones(len(ts), bool))
    session = SimpleNamespace(mocap=SimpleNamespace(max_gap_s=0.05), board=SimpleNamespace(body="board"))
    report, views, known = {"cameras": {}}, {}, {}
    for n, vs in rig.views.items():
        t_true = np.array([at[v.name] for v in vs])
        ref = float(t_true[0])
        off, ppm = start.get(n, (0.0, 0.0))
        t_start = t_true + off + ppm * 1e-6 * (t_true - ref)  # the instants of the start clock
        t_cam = t_true - 1000.0  # the camera clock: the true offset +1000 s, drift 0
        report["cameras"][n] = {"clock": {"mode": "estimated" if n in start else "hardware",
                                          "offset_s": 1000.0 + off, "drift_ppm": ppm, "ref_s": ref - 1000.0}}
        for key, tt in (("start", t_start), ("known", t_true)):
            smp = traj.sample(tt, max_gap_s=0.05)
            assert smp.valid.all()
            tw = board_twists(traj, tt, 0.05)
            (views if key == "start" else known)[n] = [
                BoardView(v.name, smp.T_mocap_marker[i], v.corners_px, t_cam_s=float(t_cam[i]), twist=tw[i])
                for i, v in enumerate(vs)]
    return rig, session, traj, report, views, known


def test_the_second_pass_relinearises_the_clocks_at_the_first_ones_and_reaches_the_known_clock_poses():
    """One joint solve moves each view's mocap pose along its twist, to first order: with the start 20-25 ms off
    and the board turning fast that misses the curve, and the clocks and poses come out biased. The second
    pass re-samples the mocap at the first pass's clocks and solves again: its clocks are within 3 sigma of the
    truth and its poses within 0.05 mm / 0.002 deg of the solve with the true instants."""
    from multilog_bpy.calib.session import _clock_second_pass, _clock_unknowns

    rig, session, traj, report, views, known = _waved_rig()
    init = {n: rig.T_mocap_cam[n] @ T_from_euler("xyz", [0.2, -0.1, 0.15], [4.0, -3.0, 5.0]) for n in rig.cameras}
    kw = {"clocks": _clock_unknowns(report, views)}
    assert kw["clocks"]["cam2"].drift and set(kw["clocks"]) == {"cam1", "cam2"}
    args = (rig.cameras, views, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    j1 = solve_joint(*args, refine_intrinsics=set(), **kw)
    j2 = _clock_second_pass(session, traj, report, *args, set(), kw, None, j1, 0.2)
    jk = solve_joint(rig.cameras, known, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    sp = report["clock_second_pass"]
    assert sp["ran"] and sp["max_miss_deg"] > 0.1 and j2 is not j1, sp
    truth = {"cam1": (-0.025, 0.0), "cam2": (0.020, -20.0)}  # the change that takes the start to the truth
    for n, (da, dd) in truth.items():
        c1, c2 = j1.cameras[n], j2.cameras[n]
        e1, e2 = abs(c1.clock_offset_change_s - da), abs(c2.clock_offset_change_s - da)
        assert e2 < 3 * c2.sigma_clock_offset_s and e2 < 2e-4, (n, e2, c2.sigma_clock_offset_s)
        if n == "cam1":  # the first pass alone: its clock 1.3 ms off (2 of its sigmas, inflated by the misfit)
            assert e1 > 5 * e2 and e1 > 1e-3, (n, e1, e2)
        if n == "cam2":
            assert abs(c2.clock_drift_change_ppm - dd) < 3 * c2.sigma_clock_drift_ppm
    for n in rig.cameras:
        d1 = pose_error(j1.cameras[n].T_mocap_cam, jk.cameras[n].T_mocap_cam)
        d2 = pose_error(j2.cameras[n].T_mocap_cam, jk.cameras[n].T_mocap_cam)
        assert d2[0] < 0.05 and d2[1] < 0.002, (n, d1, d2)
        if n != "cam0":  # the first pass alone: 0.5-1.1 mm off the known-clock poses
            assert d1[0] > 10 * d2[0] and d1[0] > 0.3, (n, d1, d2)


def test_the_second_pass_is_skipped_where_the_first_order_move_is_close_enough():
    """Clocks started 0.3 ms off: the first-order move misses the re-sampled poses by far less than
    SECOND_PASS_MIN_MISS, and the first solve stands (no second solve: its cost)."""
    from multilog_bpy.calib.session import SECOND_PASS_MIN_MISS, _clock_second_pass, _clock_unknowns

    rig, session, traj, report, views, _ = _waved_rig(start={"cam1": (0.0003, 0.0), "cam2": (-0.0003, 0.5)})
    init = {n: rig.T_mocap_cam[n] @ T_from_euler("xyz", [0.2, -0.1, 0.15], [4.0, -3.0, 5.0]) for n in rig.cameras}
    kw = {"clocks": _clock_unknowns(report, views)}
    args = (rig.cameras, views, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    j1 = solve_joint(*args, refine_intrinsics=set(), **kw)
    assert _clock_second_pass(session, traj, report, *args, set(), kw, None, j1, 0.2) is j1
    sp = report["clock_second_pass"]
    assert not sp["ran"] and 0 < sp["max_miss_mm"] < SECOND_PASS_MIN_MISS[0] / 3, sp
    assert sp["max_miss_deg"] < SECOND_PASS_MIN_MISS[1] / 3, sp


def _noisy_waved_trajectory(noise: bool, seed=1):
    """A board waved for 20 s (8 deg at 0.3-0.45 Hz, ~0.4 m/s), its 120 Hz mocap with the demo studio's white
    noise (0.3 mm, 0.05 deg per axis) or none; returns (Trajectory, true pose function)."""
    from multilog_bpy.mocap.trajectory import Trajectory
    from multilog_bpy.transforms import make_T

    R0 = Rotation.from_euler("xyz", [20.0, -30.0, 10.0], degrees=True).as_matrix()

    def true_T(t):
        t = np.atleast_1d(t)
        rv = np.radians(8.0) * np.sin(2 * np.pi * np.array([0.3, 0.45, 0.4]) * t[:, None] + [0.1, 1.0, 2.0])
        p = np.c_[300.0 * np.sin(0.7 * t), 200.0 * np.cos(0.5 * t), 100.0 * t] + [1000.0, 2000.0, 1500.0]
        return np.stack([make_T(Rotation.from_rotvec(r).as_matrix() @ R0, q) for r, q in zip(rv, p, strict=True)])

    t = np.arange(0.0, 20.0, 1 / 120)
    T = true_T(t)
    if noise:
        rng = np.random.default_rng(seed)
        T[:, :3, :3] = Rotation.from_rotvec(np.radians(0.05) * rng.normal(size=(t.size, 3))).as_matrix() @ T[:, :3, :3]
        T[:, :3, 3] += rng.normal(scale=0.3, size=(t.size, 3))
    return Trajectory("board", t, T, np.ones(t.size, bool)), true_T


def test_a_moving_boards_pose_is_a_local_fit_of_the_mocap_the_same_at_any_nearby_instant():
    """Issue 13: the pose and twist of a moving board at an image instant are a local quadratic fit of the mocap
    samples (session.moving_pose_at), not the interpolation between the two neighbours and a central difference.
    The interpolation carries their white noise with weights that change with the instant: sampled 2 ms later
    and moved back along the twist, the poses differ by 0.16 mm / 0.027 deg RMS (on the demo studio that moved
    cameras by up to 1 mm at the same clock: the difference of calibrate's clocks estimated and known that the
    clock's uncertainty did not explain). The fit is nearer the truth (0.22 mm / 0.037 deg against 0.43 / 0.070),
    differs by 0.04 mm / 0.008 deg between the two instants, its twist is 2.7x nearer the true one, and noise-free
    it is exact to 1e-3 mm / deg."""
    from types import SimpleNamespace

    from multilog_bpy.calib.session import _marker_poses_at

    session = SimpleNamespace(mocap=SimpleNamespace(max_gap_s=0.05), board=SimpleNamespace(body="board"))
    t = np.random.default_rng(7).uniform(1.0, 19.0, 150)
    dt = 0.002

    def poses(traj, tt, fit: bool):
        if fit:
            return [(T, tw) for T, tw, _, _ in _marker_poses_at(session, traj, tt, average_s=0.0)]
        smp, tws = traj.sample(tt, max_gap_s=0.05), board_twists(traj, tt, 0.05)
        return list(zip(smp.T_mocap_marker, tws, strict=True))

    def rms(pairs):
        e = np.array([pose_error(a, b) for a, b in pairs])
        return np.sqrt(np.mean(e ** 2, axis=0))

    traj, true_T = _noisy_waved_trajectory(noise=True)
    truth = true_T(t)
    h = 1e-4  # the true twist by a central difference of the true motion
    Ta, Tb = true_T(t - h), true_T(t + h)
    true_tw = np.c_[(Tb[:, :3, 3] - Ta[:, :3, 3]) / (2 * h), Rotation.from_matrix(
        Tb[:, :3, :3] @ np.swapaxes(Ta[:, :3, :3], -1, -2)).as_rotvec() / (2 * h)]
    err, moved, tw_err = {}, {}, {}
    for fit in (True, False):
        at = poses(traj, t, fit)
        later = [BoardView("v", T, None, twist=tw).shifted(-dt).T_mocap_marker for T, tw in poses(traj, t + dt, fit)]
        err[fit] = rms(zip((T for T, _ in at), truth, strict=True))
        moved[fit] = rms(zip((T for T, _ in at), later, strict=True))
        d = np.array([tw for _, tw in at]) - true_tw
        tw_err[fit] = np.sqrt(np.mean(np.sum(d[:, :3] ** 2, 1))), np.sqrt(np.mean(np.sum(d[:, 3:] ** 2, 1)))
    assert tw_err[True][0] < 0.5 * tw_err[False][0] and tw_err[True][1] < 0.5 * tw_err[False][1], tw_err
    assert err[False][0] > 0.3 and err[False][1] > 0.05, err  # the interpolation: one sample's noise, roughly
    assert np.all(err[True] < 0.6 * err[False]), err
    assert moved[False][0] > 0.06 and moved[False][1] > 0.01, moved  # re-sampled 2 ms off: different noise
    assert np.all(moved[True] < 0.35 * moved[False]) and moved[True][0] < 0.06, moved
    clean, true_T = _noisy_waved_trajectory(noise=False)
    e0 = rms(zip((T for T, _ in poses(clean, t, True)), true_T(t), strict=True))
    assert e0[0] < 1e-3 and e0[1] < 1e-3, e0  # the fit follows the hand's motion: no bias


def test_the_joint_solve_hardly_depends_on_where_near_its_instant_the_mocap_is_sampled():
    """Issue 13: the cameras of the joint solve from views whose mocap poses are taken at the true instants, and
    from the same views taken 2 ms later and moved back along their twists (what a clock estimate a few ms off
    gives before the clock unknowns move it): with the local fit (session.moving_pose_at) they agree to
    0.035-0.045 mm / 0.001 deg; with the interpolation between neighbours (its noise drawn anew at the other
    instant) they differ by 0.31-0.46 mm / 0.009-0.017 deg: the share of the clocks-estimated minus
    known-clocks difference that no clock error causes."""
    from multilog_bpy.calib.session import _marker_poses_at

    rig, session, traj, _, _, known = _waved_rig(noise=True)
    init = {n: rig.T_mocap_cam[n] @ T_from_euler("xyz", [0.2, -0.1, 0.15], [4.0, -3.0, 5.0]) for n in rig.cameras}
    dt = 0.002

    def views(shift):
        out = {}
        for n, vs in known.items():
            t = np.array([v.t_cam_s for v in vs]) + 1000.0 + shift  # the camera clock is the true one - 1000 s
            out[n] = [BoardView(v.name, T, v.corners_px, t_cam_s=v.t_cam_s, twist=tw).shifted(-shift)
                      for v, (T, tw, _, why) in zip(vs, _marker_poses_at(session, traj, t, 0.0), strict=True)]
        return out

    sols = [solve_joint(rig.cameras, views(d), init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
            for d in (0.0, dt)]
    d = [pose_error(sols[0].cameras[n].T_mocap_cam, sols[1].cameras[n].T_mocap_cam) for n in rig.cameras]
    assert max(x[0] for x in d) < 0.1 and max(x[1] for x in d) < 0.003, d


def test_the_board_pose_fits_window_is_chosen_from_the_trajectory_itself_on_real_and_noisy_mocap(shared_data):
    """session.pose_fit_half_s: on a real hand-held Vicon stream (100 Hz, ../shared/data/vicon-ros-poses,
    nobody here made it) the +-50 ms fit predicts a left-out sample worse than +-30 ms (the quadratic bends the
    real motion; this Vicon's noise is small), so +-30 ms is chosen; on the same motion with the studio's
    white noise added (0.3 mm / 0.05 deg per sample) the longer window averages more and wins."""
    from types import SimpleNamespace

    from multilog_bpy.calib.session import pose_fit_half_s

    a = np.loadtxt(shared_data / "vicon-ros-poses/prime_sense_1/2017-04-09-18-13-10_vicon_prime_sense.csv",
                   delimiter=",")[:3000]
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(a[:, 4:8]).as_matrix()
    T[:, :3, 3] = a[:, 1:4] * 1000.0
    real = SimpleNamespace(t_mocap_s=a[:, 0] - a[0, 0], valid=np.ones(len(a), bool), T_mocap_marker=T)
    assert pose_fit_half_s(real) == pytest.approx(0.03)
    rng = np.random.default_rng(1)
    Tn = T.copy()
    Tn[:, :3, 3] += rng.normal(0, 0.3, (len(a), 3))
    Tn[:, :3, :3] = (Rotation.from_rotvec(rng.normal(0, np.radians(0.05), (len(a), 3)))
                     * Rotation.from_matrix(T[:, :3, :3])).as_matrix()
    noisy = SimpleNamespace(t_mocap_s=real.t_mocap_s, valid=real.valid, T_mocap_marker=Tn)
    assert pose_fit_half_s(noisy) == pytest.approx(0.05)


def test_the_held_out_folds_solve_with_the_clocks_fixed_at_the_full_solves_and_predict_as_with_known_clocks(
        monkeypatch):
    """heldout.held_out of a solve whose clocks were unknowns: the fold solves carry no clock unknowns (each
    view moved to the full solve's clock instead: issue 13, they were most of a fold's cost), and the held-out
    errors are those of the same folds with the true clocks given (per view within 0.02 px; the full solve's
    clocks are within their sigmas of the truth)."""
    from multilog_bpy.calib import heldout

    rig, views = _rig()
    clocks = {"cam1": ClockUnknown(ref_s=0.0, span_s=SPAN_S, drift=False),
              "cam2": ClockUnknown(ref_s=0.0, span_s=SPAN_S, drift=True)}
    j = _solve(rig, views, clocks)
    known = {n: [v.shifted(TRUE.get(n, (0, 0))[0] + TRUE.get(n, (0, 0))[1] * 1e-6 * v.t_cam_s) for v in vs]
             for n, vs in views.items()}
    j_known = _solve(rig, known, None)
    seen = []
    real = heldout.solve_joint

    def spy(*a, **kw):
        seen.append(kw.get("clocks"))
        return real(*a, **kw)

    monkeypatch.setattr(heldout, "solve_joint", spy)
    h = heldout.held_out(j, rig.cameras, rig.grid_corner0_mm, folds=5, clocks=clocks)
    assert len(seen) == 5 and all(c is None for c in seen), seen
    h_known = heldout.held_out(j_known, rig.cameras, rig.grid_corner0_mm, folds=5)
    for n in rig.cameras:
        assert set(h[n].per_view_rms_px) == set(h_known[n].per_view_rms_px) and len(h[n].per_view_rms_px) == 14
        d = [h[n].per_view_rms_px[v] - h_known[n].per_view_rms_px[v] for v in h[n].per_view_rms_px]
        assert max(np.abs(d)) < 0.02, (n, d)
        assert abs(h[n].rms_px - h_known[n].rms_px) < 0.01 and 0.1 < h[n].rms_px < 0.4, (n, h[n].rms_px)
    # with the clocks left at the start (wrong by 8 ms, 6 ms + 30 ppm) the same folds predict far worse
    h_wrong = heldout.held_out(_solve(rig, views, None), rig.cameras, rig.grid_corner0_mm, folds=5)
    assert h_wrong["cam1"].rms_px > 2 * h["cam1"].rms_px and h_wrong["cam2"].rms_px > 2 * h["cam2"].rms_px


def test_only_the_kept_model_choice_solve_carries_the_clock_unknowns_and_its_clocks_meet_the_truth(monkeypatch):
    """heldout.choose_pose_model with clock unknowns (issue 13's cost): the first full solve (the pose noise
    estimated, marker side, K fixed) carries them; the candidates it is compared with (the other side, the poses
    exact) are scored at its clocks, without them; the K-refined candidate, which may be kept, carries them. The
    K-fixed estimated solve is kept here (exact K: refining does not pay), so the final clocks are that solve's,
    within 3 sigma of the truth. A K-fixed solve scored without them and kept is solved again with them."""
    from multilog_bpy.calib import heldout

    rig, views = _rig()
    clocks = {"cam1": ClockUnknown(ref_s=0.0, span_s=SPAN_S, drift=False),
              "cam2": ClockUnknown(ref_s=0.0, span_s=SPAN_S, drift=True)}
    init = {n: rig.T_mocap_cam[n] @ T_from_euler("xyz", [0.2, -0.1, 0.15], [4.0, -3.0, 5.0]) for n in rig.cameras}
    seen, depth = [], [0]
    real_solve, real_held = heldout.solve_joint, heldout.held_out

    def spy(*a, **kw):
        if not depth[0]:
            seen.append((kw.get("pose_noise"), kw.get("pose_side"), bool(kw.get("refine_intrinsics")),
                         bool(kw.get("clocks"))))
        return real_solve(*a, **kw)

    def held(*a, **kw):
        depth[0] += 1
        try:
            return real_held(*a, **kw)
        finally:
            depth[0] -= 1

    monkeypatch.setattr(heldout, "solve_joint", spy)
    monkeypatch.setattr(heldout, "held_out", held)
    j, h, dec, pose = heldout.choose_pose_model(rig.cameras, views, init, rig.T_marker_corner0_nominal,
                                                rig.grid_corner0_mm, {"cam1", "cam2"}, folds=4, clocks=clocks)
    assert pose.chosen == "estimated" and pose.side == "marker" and not any(d.refined for d in dec.values()), dec
    assert seen == [("estimate", "marker", False, True), ("estimate", "mocap", False, False),
                    (None, "marker", False, False), ("estimate", "marker", True, True)], seen
    c1, c2 = j.cameras["cam1"], j.cameras["cam2"]
    assert abs(c1.clock_offset_change_s - 0.008) < 3 * c1.sigma_clock_offset_s
    assert abs(c2.clock_offset_change_s + 0.006) < 3 * c2.sigma_clock_offset_s
    assert abs(c2.clock_drift_change_ppm - 30.0) < 3 * c2.sigma_clock_drift_ppm
    # the candidates scored at the first solve's clocks saw the views there: their clocks are not unknowns
    j_exact = real_solve(rig.cameras, heldout._at_solved_clocks(j, views), init, rig.T_marker_corner0_nominal,
                         rig.grid_corner0_mm, pose_noise=None, jackknife=False)
    assert not heldout._has_clock_unknowns(j_exact, clocks)
    # kept as it is, such a solve is solved again with the clock unknowns (from the views as measured)
    seen.clear()
    j2, _, _ = heldout.choose_intrinsics(rig.cameras, views, init, rig.T_marker_corner0_nominal, rig.grid_corner0_mm,
                                         set(), folds=3, fixed=(j_exact, {}), pose_noise=None, clocks=clocks)
    assert seen == [(None, None, False, True)], seen
    c2 = j2.cameras["cam2"]
    assert abs(c2.clock_drift_change_ppm - 30.0) < 3 * c2.sigma_clock_drift_ppm
    assert abs(c2.clock_offset_change_s + 0.006) < 3 * c2.sigma_clock_offset_s


def test_the_jacobian_evaluates_only_the_blocks_each_column_group_reaches_and_equals_the_full_evaluation():
    """_Problem.jacobian evaluates, per group of columns, only the residual blocks its columns reach (a clock
    column its camera's corners; a free view's pose its own corners): the same Jacobian, to the bit, as
    evaluating every residual per group (the finite differences written out here), on a problem with every kind
    of unknown (board, cameras, K with a prior and free views, offset and drift with its prior, capture poses)."""
    from scipy.sparse import csr_matrix

    from multilog_bpy.calib.joint import _free_view_starts, _Problem, group_captures

    rig, views = _rig()
    names = sorted(rig.cameras)
    clocks = {"cam1": ClockUnknown(ref_s=0.0, span_s=SPAN_S, drift=False),
              "cam2": ClockUnknown(ref_s=0.0, span_s=SPAN_S, drift=True, drift_prior_ppm=50.0)}
    free, free_T0 = _free_view_starts(rig.cameras, names, {n: [v.corners_px for v in views[n][:3]] for n in names},
                                      rig.grid_corner0_mm)
    T0 = {n: np.linalg.inv(rig.T_mocap_cam[n]) for n in names}
    prob = _Problem(rig.cameras, views, T0, rig.T_marker_corner0_nominal, rig.grid_corner0_mm, True, {"cam0", "cam2"},
                    free, free_T0, (5.0, 1.0), group_captures(views), (0.5, 0.01), 0.2,
                    {n: [2.0, 2.0, 1.0, 1.0, 0.01, 0.01, 0.001, 0.001, 0.01] for n in names}, clocks)
    assert prob.free and prob.clock_prior and prob.n_captures and prob.intr_prior
    x = np.random.default_rng(0).normal(size=prob.n_params) * 1e-3
    f0 = prob(x)
    ri, ci, vals = [], [], []
    for g in prob.column_groups():
        x1 = x.copy()
        for c, _ in g:
            x1[c] += 1e-6
        f1 = prob(x1)
        for c, rows in g:
            ri.append(rows)
            ci.append(np.full(rows.size, c))
            vals.append((f1[rows] - f0[rows]) / 1e-6)
    want = csr_matrix((np.concatenate(vals), (np.concatenate(ri), np.concatenate(ci))),
                      shape=(prob.n_res, prob.n_params)).toarray()
    got = prob.jacobian(x, f0).toarray()
    assert np.count_nonzero(want) > 1000 and np.array_equal(got, want)
    assert np.array_equal(prob.jacobian(x, f0).toarray(), want)  # the cached groups again
    # a clock column's group evaluates the corners of the clock cameras only
    blocks = [b for g, b in prob._groups if any(c == prob.clock_slice["cam2"].start + 1 for c, _ in g)]
    assert blocks == [[("cam", "cam2"), ("tail", None)]], blocks
