"""Camera clocks: the clock model, the calibration schema 2 round trip, mocap_frame (hardware-triggered)
images, and the estimator (offset and drift from board rotation angles) on simulated views."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from multilog_bpy.calib.clock import ClockError, estimate_clock
from multilog_bpy.calib.clock_sim import board_motion, clock_views, true_t_cam
from multilog_bpy.calib.evaluate import clock_error_s
from multilog_bpy.calibration import (
    CALIBRATION_FORMAT,
    Calibration,
    CameraCalibration,
    calibration_from_dict,
    read_calibration,
    write_calibration,
)
from multilog_bpy.camera import Camera
from multilog_bpy.errors import InputError
from multilog_bpy.mocap.sync import export_frame_times_s, image_t_mocap_s, records_t_mocap_s
from multilog_bpy.mocap.trajectory import trajectory_from_arrays
from multilog_bpy.session import CameraSpec, read_timestamps

EPOCH = 1.7e9


def test_clock_model_by_hand():
    # offset 5 s at the reference 100 s; 50 ppm: 100 s later the camera is 5 ms further behind the mocap
    np.testing.assert_allclose(image_t_mocap_s([100.0, 200.0], 5.0, 50.0, 100.0), [105.0, 205.005], atol=1e-12)
    # epoch-second clocks keep sub-microsecond precision (the difference to the reference is formed first)
    t = image_t_mocap_s([EPOCH + 600.0], -EPOCH + 3.0, -20.0, EPOCH)
    assert abs(t[0] - (603.0 - 20e-6 * 600.0)) < 1e-6
    # the inverse used by the simulator
    np.testing.assert_allclose(image_t_mocap_s(true_t_cam([10.0, 700.0], -EPOCH, 37.0, EPOCH), -EPOCH, 37.0, EPOCH),
                               [10.0, 700.0], atol=1e-6)


def _cam():
    return Camera("c", 640, 480, np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), np.zeros(5))


def test_calibration_schema_2_round_trip_and_version_1_reads_with_drift_0(tmp_path):
    cc = CameraCalibration(camera=_cam(), T_mocap_cam=np.eye(4), clock_offset_s=-EPOCH + 1.25, clock_drift_ppm=-42.5,
                           clock_ref_s=EPOCH + 0.5, extra={"clock": {"mode": "estimated"}})
    p = tmp_path / "c.json"
    write_calibration(p, Calibration(cameras={"c": cc}))
    d = json.loads(p.read_text())
    assert d["format"] == CALIBRATION_FORMAT == "multilog-calibration/2"
    back = read_calibration(p)["c"]
    assert (back.clock_offset_s, back.clock_drift_ppm, back.clock_ref_s) == (-EPOCH + 1.25, -42.5, EPOCH + 0.5)
    assert back.extra == {"clock": {"mode": "estimated"}}
    np.testing.assert_allclose(back.t_mocap_s([EPOCH + 100.5]), [1.25 + 100.5 - 42.5e-6 * 100.0], atol=1e-6)
    # a version-1 file (no drift fields) reads with drift 0 and reference 0
    d["format"] = "multilog-calibration/1"
    for k in ("clock_drift_ppm", "clock_ref_s"):
        del d["cameras"]["c"][k]
    old = calibration_from_dict(d)["c"]
    assert (old.clock_offset_s, old.clock_drift_ppm, old.clock_ref_s) == (-EPOCH + 1.25, 0.0, 0.0)
    # a version-2 file lacking one of them is damaged (a misspelt key would otherwise read as drift 0)
    d["format"] = "multilog-calibration/2"
    with pytest.raises(InputError, match=r"x.json.*cameras.c: clock_drift_ppm, clock_ref_s missing"):
        calibration_from_dict(d, "x.json")
    d["format"] = "multilog-calibration/3"
    with pytest.raises(InputError, match="multilog-calibration/1, multilog-calibration/2"):
        calibration_from_dict(d, "x.json")


def test_mocap_frame_images_take_the_export_frame_time_exactly(tmp_path):
    root = tmp_path
    cdir = root / "cameras" / "hw"
    cdir.mkdir(parents=True)
    (cdir / "timestamps.csv").write_text("image,t_cam_s,mocap_frame\nframes/a.jpg,,7\nframes/b.jpg,12.5,\n"
                                         "board/c.png,,3\n")
    recs = read_timestamps(cdir / "timestamps.csv", "hw", root)
    assert [(r.path.split("/")[-1], r.mocap_frame) for r in recs] == [("c.png", 3), ("b.jpg", None), ("a.jpg", 7)]
    t = np.arange(20) / 120.0 + 0.004  # the export's time column (a frame of 120 Hz, not on a round instant)
    traj = trajectory_from_arrays("b", t, np.tile([0, 0, 0, 1.0], (20, 1)), np.zeros((20, 3)))
    frames = export_frame_times_s({"b": traj})
    out = records_t_mocap_s(recs, CameraSpec("hw", clock_offset_s=1.0, clock_drift_ppm=100.0, clock_ref_s=12.0),
                            frames)
    assert out[0] == t[3] and out[2] == t[7]  # exact, no clock involved
    assert out[1] == pytest.approx(12.5 + 1.0 + 100e-6 * 0.5, abs=1e-12)
    (cdir / "timestamps.csv").write_text("image,t_cam_s,mocap_frame\nframes/a.jpg,,25\n")
    with pytest.raises(InputError, match=r"mocap_frame 25 outside the mocap export's frames 0..19"):
        records_t_mocap_s(read_timestamps(cdir / "timestamps.csv", "hw", root), CameraSpec("hw"), frames)
    for bad, what in (("-1", "negative"), ("2.5", "not an integer")):
        (cdir / "timestamps.csv").write_text(f"image,t_cam_s,mocap_frame\nframes/a.jpg,,{bad}\n")
        with pytest.raises(InputError, match=what):
            read_timestamps(cdir / "timestamps.csv", "hw", root)
    # hardware-triggered images are exact in the evaluation: only the clock-stamped ones count
    est = CameraCalibration(camera=_cam(), T_mocap_cam=np.eye(4), clock_offset_s=1.002)
    true = CameraCalibration(camera=_cam(), T_mocap_cam=np.eye(4), clock_offset_s=1.0)
    assert clock_error_s(est, true, [np.nan, np.nan]) == pytest.approx(0.002)  # fallback: at the reference
    assert clock_error_s(est, true, [np.nan, 5.0]) == pytest.approx(0.002)


@pytest.mark.parametrize("moving", ["mixed", "waved"])
def test_known_offset_and_drift_are_found_with_no_prior(moving):
    """Epoch-origin camera clock, offset of seconds, 42 ppm drift over an 11-minute take, views read from
    random start corners: the clock error over every view is within 2 ms, the truth within ~3 sigma."""
    traj = board_motion(660.0, moving=moving, seed=1)
    tm = np.sort(np.random.default_rng(0).uniform(5, 650, 30))
    v = clock_views(traj, tm, offset_s=-EPOCH + 3.7, drift_ppm=42.0, ref_s=EPOCH, seed=2)
    est = estimate_clock(v.t_cam_s, v.R_cam_board, traj, name="cam01")
    err = image_t_mocap_s(v.t_cam_s, est.offset_s, est.drift_ppm, est.ref_s) - tm
    assert np.abs(err).max() < 2e-3
    assert est.drift_solved and abs(est.drift_ppm - 42.0) < max(3 * est.sigma_drift_ppm, 1.0)
    assert est.ref_s == v.t_cam_s.min()
    true_off = -EPOCH + 3.7 + 42e-6 * (est.ref_s - EPOCH)
    assert abs(est.offset_s - true_off) < max(3 * est.sigma_offset_s, 5e-4)
    assert est.margin > 100 and "whole rotations of 30 of 30 board poses" in est.evidence


def test_drift_is_kept_at_0_when_the_captures_cannot_pin_it():
    traj = board_motion(120.0, moving="waved", seed=3)
    tm = np.linspace(40.0, 41.5, 12)  # 1.5 s of captures: the drift is not observable
    v = clock_views(traj, tm, offset_s=2.5, drift_ppm=0.0, ref_s=0.0, seed=4)
    est = estimate_clock(v.t_cam_s, v.R_cam_board, traj)
    assert not est.drift_solved and est.drift_ppm == 0.0 and "drift not observable" in est.evidence
    assert abs(est.offset_s - 2.5) < 2e-3


def test_ambiguous_capture_sets_are_refused():
    traj = board_motion(300.0, moving="mixed", seed=5)
    with pytest.raises(ClockError, match="cam03: board seen in 2 capture"):
        v = clock_views(traj, [20.0, 30.0], offset_s=12.4, drift_ppm=0.0, ref_s=0.0)
        estimate_clock(v.t_cam_s, v.R_cam_board, traj, name="cam03")
    # a board held still over every capture: the offset is known only within the holds
    still = board_motion(300.0, moving="still", seed=6)  # 4 s segments: a move over the first 1 s, then still
    tm = 4.0 * np.arange(5, 25) + 2.5  # mid-hold
    v = clock_views(still, tm, offset_s=12.4, drift_ppm=0.0, ref_s=0.0, seed=7)
    with pytest.raises(ClockError, match=r"board still over every capture: offset known only within"):
        estimate_clock(v.t_cam_s, v.R_cam_board, still, name="cam04")
    # a rotation about one axis by 30 deg sin(2 pi t / 10 s): the angle between two poses is unchanged by a
    # shift of a period, and by half a period (the sine changes sign): offsets 5 s apart fit equally well
    t = np.arange(0, 200, 0.01)
    ang = np.radians(30) * np.sin(2 * np.pi * t / 10.0)
    q = np.stack([np.sin(ang / 2), np.zeros_like(t), np.zeros_like(t), np.cos(ang / 2)], 1)
    periodic = trajectory_from_arrays("board", t, q, np.zeros((t.size, 3)))
    tm = np.sort(np.random.default_rng(8).uniform(80, 100, 10))
    v = clock_views(periodic, tm, offset_s=12.4, drift_ppm=0.0, ref_s=0.0, seed=9)
    with pytest.raises(ClockError, match=r"cam05: board seen in 10 captures: offset ambiguous between") as exc:
        estimate_clock(v.t_cam_s, v.R_cam_board, periodic, name="cam05", solve_drift=False)
    got = sorted(float(x.split(" s")[0]) for x in str(exc.value).split("between ")[1].split(" and "))
    k = (np.array(got) - 12.4) / 5.0  # both are the truth plus whole half-periods
    assert np.abs(k - np.round(k)).max() < 0.01 and got[0] != got[1]


def test_captures_longer_than_the_take_are_refused():
    traj = board_motion(30.0, moving="waved", seed=10)
    with pytest.raises(ClockError, match="longer than the mocap take"):
        estimate_clock(np.array([0.0, 20.0, 40.0]), np.tile(np.eye(3), (3, 1, 1)), traj)


def test_studio_clock_options_stamp_images_by_the_clock_model(tmp_path, caplog):
    """The studio's epoch-origin, seconds-offset, drifting clocks and a hardware-triggered camera: every
    image's stamp maps back to its true instant through the truth's clock model (or its mocap frame)."""
    import dataclasses
    import sys
    from pathlib import Path

    from multilog_bpy.synth.spec import load_studio
    from multilog_bpy.synth.studio import generate

    sys.path.insert(0, str(Path(__file__).parent))
    from test_synth import STUDIO, FlatRenderer

    spec = load_studio(STUDIO)
    sz = dataclasses.replace(spec.sizes["tiny"], clock_origin_s=EPOCH, clock_spread_s=10.0, clock_drift_ppm=50.0,
                             hardware_triggered=("cam03",), board_wobble_deg=2.0, snaps=3, take_s=90.0,
                             board_captures=10)
    spec = dataclasses.replace(spec, sizes={**spec.sizes, "tiny": sz})
    out = tmp_path / "s"
    generate(spec, out, size="tiny", seed=1, renderer_factory=FlatRenderer, progress=False)
    truth = read_calibration(out / "truth" / "calibration.json")
    lines = [json.loads(x) for x in (out / "truth" / "image_poses.jsonl").read_text().splitlines()]
    true_t = {(d["camera"], d["image"]): d["t_mocap_s"] for d in lines}
    c1, c3 = truth["cam01"], truth["cam03"]
    assert c1.clock_ref_s == EPOCH and abs(c1.clock_offset_s + EPOCH) <= 10.1 and abs(c1.clock_drift_ppm) <= 50
    assert (c3.clock_offset_s, c3.clock_drift_ppm) == (0.0, 0.0) and c3.extra["hardware_triggered"]
    assert "clock_offset_s" not in (out / "session.toml").read_text()  # no clock given
    recs = read_timestamps(out / "cameras/cam01/timestamps.csv", "cam01", out)
    assert all(r.mocap_frame is None and r.t_cam_s > EPOCH - 200 for r in recs)
    got = c1.t_mocap_s([r.t_cam_s for r in recs])
    np.testing.assert_allclose(got, [true_t[("cam01", r.path)] for r in recs], atol=2e-6)
    recs = [r for r in read_timestamps(out / "cameras/cam03/timestamps.csv", "cam03", out) if r.kind != "intrinsics"]
    assert recs and all(r.mocap_frame is not None for r in recs)
    from multilog_bpy.mocap import load_session_trajectories
    from multilog_bpy.session import load_session

    frames = export_frame_times_s(load_session_trajectories(load_session(out)))
    # take_s: the take lasts >= 90 s (mocap to its end), the captures spread evenly over it
    assert frames[-1] >= 90.0 - 1e-6
    cap_t = [b["t_mocap_s"] for b in json.loads((out / "truth" / "board_poses.json").read_text())]
    assert np.allclose(np.diff(cap_t), np.diff(cap_t)[0]) and np.diff(cap_t)[0] > 5.0 and cap_t[-1] > 75.0
    exact = records_t_mocap_s(recs, CameraSpec("cam03"), frames)
    np.testing.assert_allclose(exact, [true_t[("cam03", r.path)] for r in recs], atol=1e-9)
    # the raw export of a hardware-triggered camera lists each folder's frame numbers in its times.csv, which
    # session init's time reader gives back exactly (before, it wrote no times: session init refused it)
    from multilog_bpy.sessioninit.times import folder_times
    from multilog_bpy.synth.raw_export import raw_export

    raw_export(out, tmp_path / "raw")
    for kind in ("board", "frames"):
        want = [r.mocap_frame for r in recs if r.kind == kind]
        folder = tmp_path / "raw" / "cameras" / "cam03" / kind
        got = folder_times(folder, sorted(folder.glob("*.jpg")), None)
        assert want and list(got.mocap_frames) == want and "times.csv" in got.source
    # tune from the photos leaves the hardware-triggered camera's clock alone (its offset would move the objects
    # off their exact instants, and evaluate would report the tuned value as a clock error)
    import logging

    from multilog_bpy.tuning import tune_session

    start = truth.with_camera("cam03", clock_offset_s=0.004)
    with caplog.at_level(logging.INFO, logger="multilog_bpy"):
        tuned, rep = tune_session(load_session(out), start, cameras=["cam03"], evidence="photos", progress=False)
    assert "camera cam03: hardware-triggered (mocap_frame for every frame): clock not tuned" in caplog.text
    assert tuned["cam03"].clock_offset_s == 0.004 and rep.cameras[0].clock_ms == 0.0


def test_motion_clock_finds_offset_and_drift_through_unknown_rotations():
    """Stream a (30 Hz, its own epoch clock: offset -EPOCH + 0.0173 s, drift +80 ppm over 200 s) is the rig
    of stream b (100 Hz mocap) seen through a hand-eye rotation and another world, with 0.5 deg of pose noise
    and 3 % outlier poses. The fit recovers offset, drift and both rotations; started 40 ms off."""
    from scipy.spatial.transform import Rotation

    from multilog_bpy.calib.clock import estimate_clock_motion

    rng = np.random.default_rng(4)
    tb = np.arange(0.0, 210.0, 0.01)

    def rig(t):  # smooth, non-repeating 3-axis motion, ~40-90 deg/s
        rv = np.stack([0.9 * np.sin(0.7 * t) + 0.3 * np.sin(2.3 * t), 0.6 * np.cos(1.1 * t + 0.4),
                       0.8 * np.sin(0.5 * t + 1.0) + 0.2 * np.cos(3.1 * t)], 1)
        return Rotation.from_rotvec(rv)

    qb = rig(tb).as_quat()
    traj = trajectory_from_arrays("rig", tb, qb, np.zeros((tb.size, 3)))
    X = Rotation.from_euler("xyz", [30, -100, 45], degrees=True)   # R_b_a
    Y = Rotation.from_euler("xyz", [-10, 20, 170], degrees=True)   # R_wa_wb
    off, ppm, ref = -EPOCH + 0.0173, 80.0, EPOCH + 5.0
    t_mocap = np.sort(rng.uniform(5.0, 205.0, 6000))
    t_a = true_t_cam(t_mocap, off, ppm, ref)
    noise = Rotation.from_rotvec(np.radians(0.5) * rng.normal(size=(t_mocap.size, 3)))
    Ra = (Y * rig(t_mocap) * X * noise).as_matrix()
    bad = rng.random(t_mocap.size) < 0.03
    Ra[bad] = Rotation.random(int(bad.sum()), random_state=1).as_matrix()
    # the estimate's reference is its first sample: compare the instants it gives
    e = estimate_clock_motion(t_a, Ra, traj, (off + ppm * 1e-6 * (t_a[0] - ref)) + 0.040)
    got = image_t_mocap_s(t_a, e.offset_s, e.drift_ppm, e.ref_s)
    assert e.drift_solved and abs(e.drift_ppm - ppm) < 3.0 * e.sigma_drift_ppm + 1.0
    assert np.abs(got - t_mocap).max() < 0.5e-3 and e.sigma_offset_s < 0.4e-3
    assert np.degrees((Rotation.from_matrix(e.R_b_a) * X.inv()).magnitude()) < 0.1
    assert np.degrees((Rotation.from_matrix(e.R_wa_wb) * Y.inv()).magnitude()) < 0.1


def _estimate(offset_s, drift_ppm=0.0, sigma_offset_s=1e-3, sigma_drift_ppm=float("nan"), solved=False):
    from multilog_bpy.calib.clock import ClockEstimate

    return ClockEstimate(offset_s=offset_s, drift_ppm=drift_ppm, ref_s=0.0, sigma_offset_s=sigma_offset_s,
                         sigma_drift_ppm=sigma_drift_ppm, drift_solved=solved, n_views=10, n_pairs=45,
                         rms_deg=0.1, runner_up_s=None, margin=50.0, evidence="test")


def test_a_given_clock_that_disagrees_with_the_estimate_is_said_in_one_line():
    from multilog_bpy.calib.session import given_clock_disagreement

    t = np.array([0.0, 50.0, 100.0])
    # 10 ms apart, the estimate's 1-sigma 1 ms: 10 sigma; the estimate is used, and the line says so
    msg = given_clock_disagreement(CameraSpec("cam01", clock_offset_s=0.010), _estimate(0.0), t)
    assert msg is not None and "\n" not in msg
    assert msg.startswith("cam01: ") and "+10.0 ms" in msg and "the estimate is used" in msg and "10 sigma" in msg
    # 2 ms apart: within 3 sigma, nothing to say
    assert given_clock_disagreement(CameraSpec("cam01", clock_offset_s=0.002), _estimate(0.0), t) is None
    # the drift: the same offset, but the estimate drifts +10 ppm (1-sigma 1 ppm): at t = 100 s the given clock
    # (no drift) is 10e-6 * 100 = 1 ms early; the sigma there is hypot(0.1 ms, 1e-6 * 100 s) = 0.141 ms: 7 sigma
    est = _estimate(0.0, 10.0, sigma_offset_s=1e-4, sigma_drift_ppm=1.0, solved=True)
    msg = given_clock_disagreement(CameraSpec("cam01", clock_offset_s=0.0), est, t)
    assert msg is not None and "-1.0 ms" in msg and "1-sigma 0.1 ms" in msg and "7 sigma" in msg
    # no views: nothing to compare
    assert given_clock_disagreement(CameraSpec("cam01", clock_offset_s=1.0), _estimate(0.0), np.zeros(0)) is None
    # a given offset with its tolerance (session init's rough ones): 300 ms apart, tolerance 0.4 s: within
    # 3 sigma + 0.4 s, nothing to say; tolerance 0.25 s: 300 > 3 ms + 250 ms, said, with the tolerance
    rough = CameraSpec("cam01", clock_offset_s=0.300, clock_offset_tolerance_s=0.4)
    assert given_clock_disagreement(rough, _estimate(0.0), t) is None
    msg = given_clock_disagreement(dataclasses.replace(rough, clock_offset_tolerance_s=0.25), _estimate(0.0), t)
    assert msg is not None and "+0.300000 s +- 0.250 s" in msg and "+300.0 ms" in msg


def test_instant_uncertainty_by_hand():
    from multilog_bpy.calib.clock import instant_uncertainty_s

    # drift kept at 0, views around t = 100 s, offset 1-sigma 1 ms: at 100 s the offset's 1 ms; 100 s later
    # the drift bound (100 ppm) adds 10 ms: hypot(1, 10) = 10.05 ms
    est = dataclasses.replace(_estimate(0.0), t_mean_s=100.0)
    np.testing.assert_allclose(instant_uncertainty_s(est, [100.0, 200.0, 0.0]),
                               [1e-3, np.hypot(1e-3, 10e-3), np.hypot(1e-3, 10e-3)], rtol=1e-12)
    # drift solved, 1-sigma 2 ppm about ref 0, offset 0.5 ms: at 1000 s hypot(0.5, 2) ms
    est = _estimate(0.0, 10.0, sigma_offset_s=5e-4, sigma_drift_ppm=2.0, solved=True)
    np.testing.assert_allclose(instant_uncertainty_s(est, [0.0, 1000.0]), [5e-4, np.hypot(5e-4, 2e-3)], rtol=1e-12)


def test_an_unobservable_drift_is_reported_with_a_bound_that_holds():
    """Captures over 30 s at the start of a 600 s take, the camera drifting 50 ppm: the drift is kept at 0, the
    recording at the end is 27 ms off, and the bound says so (it covers the true error at every image) in one
    line naming the camera and the fix; with captures over the whole take the drift is solved and nothing is
    said."""
    from types import SimpleNamespace

    from multilog_bpy.calib.clock import instant_uncertainty_s
    from multilog_bpy.calib.session import clock_bound
    from multilog_bpy.session import ImageRecord

    traj = board_motion(620.0, moving="waved", seed=5)
    tm = np.linspace(40.0, 70.0, 16)
    v = clock_views(traj, tm, offset_s=-EPOCH + 1.3, drift_ppm=50.0, ref_s=EPOCH, seed=6)
    est = estimate_clock(v.t_cam_s, v.R_cam_board, traj, name="cam03")
    assert not est.drift_solved and est.t_mean_s == pytest.approx(v.t_cam_s.mean(), abs=1e-6)
    t_rec = true_t_cam(np.arange(600.0, 605.0, 0.2), -EPOCH + 1.3, 50.0, EPOCH)   # the recording, at the end
    t_all = np.r_[v.t_cam_s, t_rec]
    true_err = np.abs(image_t_mocap_s(t_all, est.offset_s, 0.0, est.ref_s) - image_t_mocap_s(t_all, -EPOCH + 1.3,
                                                                                             50.0, EPOCH))
    assert true_err.max() > 0.025                                   # 50 ppm x 545 s
    assert np.all(instant_uncertainty_s(est, t_all) >= true_err)    # the bound holds at every image
    recs = [ImageRecord("cam03", f"b{i}", "board", float(t)) for i, t in enumerate(v.t_cam_s)] + \
        [ImageRecord("cam03", f"f{i}", "frames", float(t)) for i, t in enumerate(t_rec)] + \
        [ImageRecord("cam03", "i0", "intrinsics", float(v.t_cam_s[0] - 3000.0))]      # before the take: not used
    session = SimpleNamespace(images=lambda name: recs)
    bound, line = clock_bound(session, CameraSpec("cam03"), est)
    assert bound == pytest.approx(float(instant_uncertainty_s(est, t_rec).max()))
    assert 0.05 < bound < 0.06   # 100 ppm x (604.8 - 55) s = 55 ms
    assert line.startswith("cam03: clock drift not observable") and "capture the board across the whole take" in line
    # captures over the whole take: the drift is solved, its 1-sigma small, no line
    tm = np.linspace(20.0, 590.0, 30)
    v = clock_views(traj, tm, offset_s=-EPOCH + 1.3, drift_ppm=50.0, ref_s=EPOCH, seed=7)
    est = estimate_clock(v.t_cam_s, v.R_cam_board, traj, name="cam03")
    recs = [ImageRecord("cam03", f"b{i}", "board", float(t)) for i, t in enumerate(v.t_cam_s)]
    bound, line = clock_bound(SimpleNamespace(images=lambda name: recs), CameraSpec("cam03"), est)
    assert est.drift_solved and line is None and bound < 2e-3


def test_coarse_offsets_scores_are_the_pair_angle_costs_computed_one_by_one():
    """The coarse score of every candidate offset, against a direct loop over candidates and pairs (nearest
    mocap sample, angle of R_i^T R_j by matrices, the closest symmetric reading, truncated squared sigma
    units); the quaternion and per-lag arithmetic of ``coarse_offsets`` must give the same numbers."""
    from scipy.spatial.transform import Rotation

    from multilog_bpy.calib.clock import COARSE_CAP, COARSE_SIGMA_DEG, coarse_offsets, symmetry_rotations

    rng = np.random.default_rng(4)
    tm = np.arange(0.0, 12.0, 1 / 50)
    Rm = Rotation.from_rotvec(np.cumsum(rng.normal(size=(tm.size, 3)) * 0.05, axis=0)).as_matrix()
    t = 1.7e9 + np.sort(rng.uniform(0.0, 6.0, 7))
    Rc = Rotation.random(7, random_state=3).as_matrix()
    sym = symmetry_rotations(2)
    off, sc = coarse_offsets(t, Rc, tm, Rm, sym, max_lag=3)
    assert off.size == sc.size > 100
    for k in range(0, off.size, 17):
        want = 0.0
        for i in range(t.size):
            for j in range(i + 1, min(i + 3, t.size - 1) + 1):
                Ri, Rj = (Rm[np.argmin(np.abs(tm - (t[v] + off[k])))] for v in (i, j))
                a_moc = np.degrees(Rotation.from_matrix(Ri.T @ Rj).magnitude())
                a_cam = [np.degrees(Rotation.from_matrix(Rc[i].T @ Rc[j] @ g).magnitude()) for g in sym]
                want += min(min(abs(a - a_moc) for a in a_cam) ** 2 / COARSE_SIGMA_DEG ** 2, COARSE_CAP)
        assert sc[k] == pytest.approx(want, abs=1e-6), k
