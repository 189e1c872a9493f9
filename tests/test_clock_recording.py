"""Issue 13: a camera's clock correction from moving bodies' outline shifts in its recording frames
(``calib/clock_recording.py``): hand-built instances with a known clock error and drift."""

from __future__ import annotations

import numpy as np
import pytest

from multilog_bpy.calib.clock_recording import (
    BIAS_PRIOR_PX,
    MIN_SPEED_PX_S,
    ShiftSample,
    board_covariance,
    combine_with_board,
    fit_recording_clock,
)

REF = 1765890000.0   # an epoch-second clock: t_cam - ref is formed first


def _samples(rng, offset_s, drift_ppm, n=120, speed=300.0, noise=0.2, bodies=("box_1", "pallet_2", "robot_1"),
             span_s=600.0):
    """Instances of ``bodies`` moving at ``speed`` px/s in random directions, each body displaced by its own
    static shift, the photo showing them ``offset + drift * (t - ref)`` later than annotated."""
    bias = {b: rng.normal(0, 1.5, 2) for b in bodies}
    out, truth = [], []
    for i in range(n):
        b = bodies[i % len(bodies)]
        t = REF + rng.uniform(0, span_s)
        a = rng.uniform(0, 2 * np.pi)
        v = speed * rng.uniform(0.5, 1.5) * np.array([np.cos(a), np.sin(a)])
        e = offset_s + drift_ppm * 1e-6 * (t - REF)
        s = bias[b] + v * e + rng.normal(0, noise, 2)
        out.append(ShiftSample(b, t, (float(s[0]), float(s[1])), (float(v[0]), float(v[1])), 0.3))
        truth.append(e)
    return out


def test_a_known_clock_error_and_drift_come_back_within_the_stated_sigma():
    # hand-built: 3 ms late at the reference, 20 ppm more (12 ms more after 600 s), 300 px/s, 0.2 px noise
    z = []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        rec = fit_recording_clock(_samples(rng, 0.003, 20.0), REF)
        assert rec.informative and rec.drift_informative and rec.n_used == 120 and rec.n_rejected == 0
        x, C = rec.alone()
        z.append((x - [0.003, 20.0]) / np.sqrt(np.diag(C)))
        # the noise the residuals give: the one drawn (0.2 px), not the a-priori 0.3
        assert rec.sigma_px == pytest.approx(0.2, rel=0.25)
    z = np.array(z)
    assert np.all(np.abs(z) < 4.0)
    # the stated sigma is honest: the errors over 40 seeds have RMS ~1 in its units
    rms = np.sqrt((z ** 2).mean(0))
    assert np.all((rms > 0.7) & (rms < 1.35)), rms
    # and small: 300 px/s, 0.2 px noise, 120 instances -> ~0.1 ms offset
    assert np.sqrt(C[0, 0]) < 3e-4 and np.sqrt(C[1, 1]) < 1.5


def test_a_still_body_gives_no_information_and_says_so():
    rng = np.random.default_rng(1)
    still = [ShiftSample("pallet_1", REF + t, (0.4, -0.2), (0.0, 0.0)) for t in np.linspace(0, 600, 50)]
    slow = [ShiftSample("klt_3", REF + t, (0.1, 0.0), (0.5 * MIN_SPEED_PX_S, 0.0)) for t in np.linspace(0, 600, 50)]
    rec = fit_recording_clock(still + slow, REF)
    assert not rec.informative and not rec.drift_informative
    assert rec.n_used == 0 and rec.n_still == 100
    assert "no clock information" in rec.reason
    assert np.all(rec.H == 0)
    C = board_covariance(0.004, 30.0, -0.5)
    c = combine_with_board(C, rec)
    assert c.evidence == "board" and c.d_offset_s == 0.0 and c.d_drift_ppm == 0.0
    np.testing.assert_allclose(c.cov, C)
    # one body moving at one velocity all the time: its static shift (prior 0 +- BIAS_PRIOR_PX) and the clock
    # cannot be told apart; the offset's information is v^2 / (BIAS_PRIOR_PX^2 + sigma^2 / N) by hand (the
    # shift's mean against the prior), not N v^2 / sigma^2: ~1 / 300 s, not 0.1 ms
    rng = np.random.default_rng(5)
    const = [ShiftSample("box_1", REF + 300.0, tuple(np.array([0.9, 0.0]) + rng.normal(0, 0.2, 2)), (300.0, 0.0))
             for _ in range(50)]
    rec = fit_recording_clock(const, REF)
    off, sig = rec.offset_alone()
    s2 = rec.sigma_px ** 2
    assert sig == pytest.approx(1.0 / np.sqrt(300.0 ** 2 / (BIAS_PRIOR_PX ** 2 + s2 / 50)), rel=1e-3)  # (Huber weights)
    assert sig > 3e-3
    # moving instances all at one instant: the offset, not the drift
    rng = np.random.default_rng(2)
    burst = _samples(rng, 0.003, 0.0, n=30, span_s=1.0)
    rec = fit_recording_clock(burst, REF)
    assert rec.informative and not rec.drift_informative and rec.alone() is None
    off, sig = rec.offset_alone()
    assert abs(off - 0.003) < 4 * sig


def test_an_outlier_instance_is_rejected():
    rng = np.random.default_rng(3)
    good = _samples(rng, -0.004, 10.0, n=90)
    # an occluded outline: the fit locked onto the occluder's edge 8 px ahead along its motion (as a clock
    # 55 ms late would put it)
    v = np.array([150.0, 40.0])
    s8 = 8.0 * v / np.linalg.norm(v)
    bad = [ShiftSample("box_1", REF + t, (float(s8[0]), float(s8[1])), (150.0, 40.0))
           for t in (50.0, 200.0, 420.0, 580.0)]
    rec = fit_recording_clock(good + bad, REF)
    assert rec.n_rejected == 4 and rec.n_used == 90
    assert sorted(r[1] for r in rec.rejected) == [REF + t for t in (50.0, 200.0, 420.0, 580.0)]
    x, C = rec.alone()
    s = np.sqrt(np.diag(C))
    assert abs(x[0] + 0.004) < 4 * s[0] and abs(x[1] - 10.0) < 4 * s[1]
    # without the robust fit (plain least squares over all) the outliers would pull it far off
    from multilog_bpy.calib import clock_recording as cr

    plain = cr._solve(*cr._design(good + bad, REF)[:3], 3, np.ones(2 * len(good + bad)))[2]
    assert abs(plain[0] + 0.004) > 3 * s[0] and abs(plain[0] + 0.004) > 3 * abs(x[0] + 0.004)


def test_combined_with_the_board_by_covariances():
    # the board pins the offset at its views (t near ref) but not the drift (50 ppm 1-sigma, the prior's): at
    # 600 s that is 30 ms. The recording pins the drift; the combination is the information sum, by hand.
    rng = np.random.default_rng(4)
    rec = fit_recording_clock(_samples(rng, 0.0005, 25.0), REF)
    Cb = board_covariance(0.0005, 50.0, 0.0)
    c = combine_with_board(Cb, rec)
    assert c.evidence == "board+recording"
    info = np.linalg.inv(Cb) + rec.H
    np.testing.assert_allclose(c.cov, np.linalg.inv(info))
    np.testing.assert_allclose([c.d_offset_s, c.d_drift_ppm], np.linalg.solve(info, rec.g))
    assert c.sigma_drift_ppm < 0.1 * 50.0
    assert abs(c.d_drift_ppm - 25.0) < 4 * c.sigma_drift_ppm


def _kit_moving(monkeypatch, tmp_path):
    """The dataset kit's scenario (tests/test_dataset_kit.py: three cameras, flat-coloured photos rendered
    from the truth at the true clocks) with klt_1 driven round a circle and klt_2 back and forth (their image
    velocities change, so that a static shift is told from a clock error), the pallet turning in place."""
    import test_dataset_kit as kit

    from multilog_bpy.transforms import T_from_euler

    plain = kit.T_mocap_model

    def moving(name, t):
        p0, yaw0, rate = np.asarray(kit.OBJECTS[name][4], float), kit.OBJECTS[name][6], kit.OBJECTS[name][7]
        if name == "klt_1":
            p = p0 + 400.0 * np.array([np.cos(1.5 * t) - 1.0, np.sin(1.5 * t), 0.0])
        elif name == "klt_2":
            p = p0 + 400.0 * np.sin(2.0 * t) * np.array([0.6, 0.8, 0.0])
        else:
            return plain(name, t)
        return T_from_euler("xyz", [0.0, 0.0, yaw0 + rate * t], p)

    monkeypatch.setattr(kit, "T_mocap_model", moving)
    return kit, kit.make_scenario(tmp_path / "kit", n_frames=12, scale=2)


def _estimated(calibration, errors_s, sigma_offset_s=0.05):
    """The calibration with each camera's clock ``errors_s`` off and marked estimated by the board with the
    given 1-sigma (the drift solved at 0 +- 50 ppm)."""
    import dataclasses

    cams = {}
    for n, c in calibration.cameras.items():
        ck = {"mode": "estimated", "offset_s": c.clock_offset_s + errors_s[n], "drift_ppm": 0.0, "ref_s": 0.0,
              "sigma_offset_s": sigma_offset_s, "sigma_drift_ppm": 50.0, "drift_solved": True,
              "offset_drift_corr": 0.0, "evidence": "board (hand-made)"}
        cams[n] = dataclasses.replace(c, clock_offset_s=ck["offset_s"], extra={"clock": ck})
    return dataclasses.replace(calibration, cameras=cams)


def test_recording_frames_give_each_camera_its_clock_back(monkeypatch, tmp_path):
    from multilog_bpy.calib.session import recording_clock_update

    kit, scen = _kit_moving(monkeypatch, tmp_path)
    errors = {"cam_a": 0.0, "cam_b": 0.030, "cam_c": -0.020}
    cal, entries = recording_clock_update(scen.session, _estimated(scen.calibration, errors), scen.trajectories)
    assert sorted(entries) == ["cam_a", "cam_b", "cam_c"]
    for n, ck in entries.items():
        err = ck["offset_s"] - kit.OFFSETS[n]
        assert ck["evidence_used"] == "board+recording"
        assert cal[n].clock_offset_s == ck["offset_s"]
        # back within 3 sigma of the truth, and that sigma far below the board's 50 ms: < 1 ms
        assert abs(err) < 3 * ck["sigma_offset_s"] and ck["sigma_offset_s"] < 1e-3, (n, err, ck["sigma_offset_s"])
        assert ck["recording"]["instances_used"] >= 15 and ck["board_joint"]["sigma_offset_s"] == 0.05
        assert "combined with the recording" in ck["evidence"]
        # the pallet turns in place (its outline's mean velocity ~0): never moving, not even scored
        assert ck["recording"]["instances_left_out"]["bodies never moving here, not scored"] >= 10


def test_still_bodies_leave_the_board_clock_as_it_is(monkeypatch, tmp_path):
    # the kit's own motion made still: every body stands; the recording says nothing, the board's clock stays
    import test_dataset_kit as kit

    from multilog_bpy.calib.session import recording_clock_update

    monkeypatch.setattr(kit, "OBJECTS", {n: (*v[:5], (0.0, 0.0, 0.0), v[6], 0.0) for n, v in kit.OBJECTS.items()})
    scen = kit.make_scenario(tmp_path / "kit", n_frames=6, scale=2)
    before = _estimated(scen.calibration, {"cam_a": 0.0, "cam_b": 0.030, "cam_c": -0.020}, 0.004)
    cal, entries = recording_clock_update(scen.session, before, scen.trajectories)
    for n, ck in entries.items():
        assert ck["evidence_used"] == "board" and "no clock information" in ck["recording"]["evidence"]
        assert ck["recording"]["instances_used"] == 0
        assert ck["recording"]["instances_left_out"]["bodies never moving here, not scored"] > 0
        assert cal[n].clock_offset_s == before[n].clock_offset_s and ck["sigma_offset_s"] == 0.004
        assert "board_joint" not in ck
