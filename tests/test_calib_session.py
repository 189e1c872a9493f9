"""Session glue and the calibrate / evaluate CLIs on a session folder written here: rendered board images
of 3 cameras (+ one with too few views), a Motive CSV (Y-up, metres) of the board, a nominal board offset
10 mm / 1 deg off, and truth/calibration.json. Bad input inside: an image without the board, an image at
an instant without tracking, a camera with 2 views."""

from __future__ import annotations

import contextlib
import io
import json

import cv2
import numpy as np
import pytest

from multilog_bpy.calib.evaluate import evaluate_calibration
from multilog_bpy.calib.session import calibrate_session
from multilog_bpy.calib.simulate import render_board_image, simulate_rig
from multilog_bpy.calibration import Calibration, CameraCalibration, read_calibration, write_calibration
from multilog_bpy.cli import main
from multilog_bpy.errors import CalibrationError
from multilog_bpy.fileio import write_json
from multilog_bpy.mocap import trajectory_from_arrays, write_motive_csv
from multilog_bpy.session import load_session
from multilog_bpy.transforms import invert_T, quat_xyzw_from_T

RATE_HZ = 100.0
CLOCK = {"cam0": 0.0, "cam1": 0.12, "cam2": -0.07, "cam3": 0.0}


def _write_session(root, rig):
    events = []  # (t_mocap_s, camera, view) in time order
    t = 1.0
    for n in sorted(rig.views):
        for v in rig.views[n]:
            events.append((t, n, v))
            t += 0.5
    t_end = t + 0.5
    times = np.arange(0.0, t_end, 1.0 / RATE_HZ)
    T = np.empty((len(times), 4, 4))
    k = 0
    for i, tt in enumerate(times):
        while k + 1 < len(events) and tt >= (events[k][0] + events[k + 1][0]) / 2:
            k += 1
        T[i] = events[k][2].T_mocap_marker
    valid = np.ones(len(times), bool)
    lost_view = rig.views["cam1"][5]
    lost_t = [e[0] for e in events if e[2] is lost_view][0]
    valid[np.abs(times - lost_t) < 0.1] = False
    traj = trajectory_from_arrays("Board", times, quat_xyzw_from_T(T), T[:, :3, 3], valid)
    (root / "mocap").mkdir(parents=True)
    write_motive_csv(root / "mocap" / "take.csv", {"Board": traj}, up_axis="y", units="m")
    for n, cam in rig.cameras.items():
        d = root / "cameras" / n / "board"
        d.mkdir(parents=True)
        lines = ["image,t_cam_s"]
        for i, (tt, _cn, v) in enumerate(e for e in events if e[1] == n):
            T_cam_c0 = invert_T(rig.T_mocap_cam[n]) @ v.T_mocap_marker @ rig.T_marker_corner0_true
            img = render_board_image(cam, T_cam_c0, rig.cols, rig.rows, rig.square_mm)
            cv2.imwrite(str(d / f"{i:04d}.png"), img)
            lines.append(f"board/{i:04d}.png,{tt - CLOCK[n]:.6f}")
        if n == "cam2":  # an image where the board is not in view, after the others
            cv2.imwrite(str(d / "empty.png"), np.full((cam.height, cam.width), 90, np.uint8))
            lines.append(f"board/empty.png,{tt + 0.25 - CLOCK[n]:.6f}")
        (root / "cameras" / n / "timestamps.csv").write_text("\n".join(lines) + "\n")
    for n in ("cam0", "cam3"):
        write_json(root / "intrinsics" / f"{n}.json", rig.cameras[n].to_dict())
    cams = "\n".join(
        f'[[cameras]]\nname = "{n}"\nclock_offset_s = {CLOCK[n]}\n'
        + (f'intrinsics = "intrinsics/{n}.json"\n' if n in ("cam0", "cam3") else "")
        for n in sorted(rig.cameras))
    T = np.asarray(rig.T_marker_corner0_nominal)
    (root / "session.toml").write_text(f"""\
format = "multilog-session/1"
name = "calibtest"

[mocap]
files = ["mocap/take.csv"]
format = "motive"
up_axis = "y"
units = "auto"

[board]
body = "Board"
cols = {rig.cols}
rows = {rig.rows}
square_mm = {rig.square_mm}
T_marker_corner0 = {json.dumps(T.tolist())}

{cams}
""")
    truth = Calibration(cameras={n: CameraCalibration(camera=rig.cameras[n], T_mocap_cam=rig.T_mocap_cam[n],
                                                      clock_offset_s=CLOCK[n]) for n in rig.cameras},
                        T_marker_corner0=rig.T_marker_corner0_true)
    write_calibration(root / "truth" / "calibration.json", truth)
    return lost_view


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    rig = simulate_rig(n_cameras=3, n_views=12, width=640, height=480, f_px=600, radius_mm=4000,
                       dist=(-0.08, 0.01, 0.0, 0.0, 0.0), seed=21, scramble_order=False)
    few = simulate_rig(n_cameras=4, n_views=2, width=640, height=480, f_px=600, radius_mm=4000, seed=22,
                       scramble_order=False)
    views = dict(rig.views)
    views["cam3"] = [type(v)(name=v.name, T_mocap_marker=v.T_mocap_marker @ rig.T_marker_corner0_true @
                             invert_T(few.T_marker_corner0_true), corners_px=v.corners_px) for v in few.views["cam3"]]
    cams = dict(rig.cameras, cam3=few.cameras["cam3"].with_(name="cam3"))
    poses = dict(rig.T_mocap_cam, cam3=few.T_mocap_cam["cam3"])
    rig = type(rig)(cameras=cams, T_mocap_cam=poses, T_marker_corner0_true=rig.T_marker_corner0_true,
                    T_marker_corner0_nominal=rig.T_marker_corner0_nominal, grid_corner0_mm=rig.grid_corner0_mm,
                    cols=rig.cols, rows=rig.rows, square_mm=rig.square_mm, views=views)
    root = tmp_path_factory.mktemp("calibsession")
    lost = _write_session(root, rig)
    return root, lost


@pytest.fixture(scope="module")
def cli_calibrated(session_dir, tmp_path_factory):
    """``multilog -q calibrate SESSION --clock fixed --report ...``, run once for the module: (exit status, its
    stdout, the folder of its ``calibration.json`` and ``report.json``; read-only). The CLI's defaults are
    ``calibrate_session``'s, so this is the solve ``calibrate_session(session, "joint", clock="fixed")``: the
    ``joint`` tests read its files, ``test_cli_calibrate_and_evaluate`` its text (one solve, not two)."""
    root, _ = session_dir
    out = tmp_path_factory.mktemp("cli_calibrate")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["-q", "calibrate", str(root), "--out", str(out / "calibration.json"), "--report",
                   str(out / "report.json"), "--clock", "fixed"])
    return rc, buf.getvalue(), out


@pytest.fixture(scope="module")
def joint(cli_calibrated):
    """(Calibration, report) of the default joint solve with the session's clocks, as the CLI wrote them."""
    out = cli_calibrated[2]
    return read_calibration(out / "calibration.json"), json.loads((out / "report.json").read_text())


def test_joint_session_calibration_meets_the_numbers(session_dir, joint):
    root, _ = session_dir
    from multilog_bpy.session_check import check_session

    assert check_session(root)[1] == []  # the session itself is valid
    calib, report = joint
    ev = evaluate_calibration(calib, read_calibration(root / "truth" / "calibration.json"))
    assert ev["missing"] == ["cam3"]
    for n, e in ev["cameras"].items():
        assert e["center_mm"] < 3.0, (n, e)
        assert e["clock_s"] == 0.0
    # cam0 has exact intrinsics: the pose is as good as the corners allow
    assert ev["cameras"]["cam0"]["center_mm"] < 1.0 and ev["cameras"]["cam0"]["rotation_deg"] < 0.02
    # cam1/cam2 have no intrinsics file: Zhang here, then refined in the joint solve ('auto')
    for n in ("cam1", "cam2"):
        assert ev["cameras"][n]["rotation_deg"] < 0.08 and report["cameras"][n]["intrinsics_refined"], n
    assert not report["cameras"]["cam0"]["intrinsics_refined"]
    assert ev["cameras"]["cam0"]["f_px"] == 0.0  # cam0 takes its intrinsics file verbatim
    assert ev["cameras"]["cam1"]["f_px"] < 1.0 and ev["cameras"]["cam1"]["c_px"] < 1.5
    assert ev["board"]["translation_mm"] < 1.0 and ev["board"]["rotation_deg"] < 0.05
    assert report["board"]["refined"] and 9.0 < report["board"]["change_from_nominal_mm"] < 11.0
    assert calib.cameras["cam1"].clock_offset_s == CLOCK["cam1"]
    assert calib.cameras["cam1"].extra["sigma_center_mm"] > 0
    # the refinement of the Zhang cameras was kept because it lowers their held-out error significantly
    for n in ("cam1", "cam2"):
        d = report["cameras"][n]["intrinsics_decision"]
        assert d["refined"] and d["held_out_refined_px"] < d["held_out_fixed_px"] and d["gain_px"] > 2 * d["gain_se_px"]
    for n in ("cam0", "cam1", "cam2"):
        c = report["cameras"][n]
        # held-out (views left out) above the fit at the measured poses, but not far above: not flagged
        assert c["fit_rms_measured_poses_px"] < c["held_out_rms_px"] < 1.5 * c["fit_rms_measured_poses_px"] + 0.3
        assert not c["held_out_flagged"] and c["held_out_views"] == c["views_used"]
        assert calib.cameras[n].extra["held_out_rms_px"] == c["held_out_rms_px"]
    # this rig's tracked poses are exact: the held-out test finds the exact model no better than the estimated
    # noise (next to none), which stays (heldout.choose_pose_model); the test is in the report and the file
    pn = report["pose_noise"]
    assert pn["mode"] == "estimated" and pn["choice"]["chosen"] == "estimated" and pn["choice"]["views"] > 0
    assert pn["choice"]["estimated_sigma_mm"] < 0.3 and "the pose-noise model is kept" in pn["choice"]["reason"]
    # the side of that noise: poses exact, neither side scores significantly better; the marker frame stays
    assert pn["side"] == "marker" and pn["choice"]["side"] == "marker"
    assert set(pn["choice"]["held_out_side_score"]) == {"marker", "mocap"}
    assert calib.extra["pose_noise"] == pn


def test_fixed_zhang_intrinsics_limit_the_rotation(session_dir, joint):
    root, _ = session_dir
    truth = read_calibration(root / "truth" / "calibration.json")
    fixed, report = calibrate_session(load_session(root), "joint", intrinsics="fixed", clock="fixed",
                                       progress=False)
    ev0, ev1 = evaluate_calibration(fixed, truth), evaluate_calibration(joint[0], truth)
    assert not report["cameras"]["cam1"]["intrinsics_refined"]
    # Zhang on 12 small views leaves the principal point 1-2 px off: a rotation of ~c / f that no extrinsic
    # solve can remove; refining in the joint solve ('auto', the default) removes most of it
    for n in ("cam1", "cam2"):
        e = ev0["cameras"][n]
        assert 0.5 < e["c_px"] < 4.0 and e["rotation_deg"] < np.degrees(1.5 * e["c_px"] / 600.0) + 0.02, (n, e)
    assert ev1["cameras"]["cam1"]["c_px"] < ev0["cameras"]["cam1"]["c_px"]
    assert ev1["cameras"]["cam1"]["rotation_deg"] < 0.5 * ev0["cameras"]["cam1"]["rotation_deg"]
    assert ev0["board"]["translation_mm"] < 1.0


def test_bad_input_is_dropped_with_reasons(session_dir, joint):
    _, lost = session_dir
    _, report = joint
    c1 = {v: r for v, r in report["cameras"]["cam1"]["dropped"]}
    assert list(c1) == ["cameras/cam1/board/0005.png"]  # the 6th view of cam1 is ``lost``
    assert lost.name == "cam1/board/0005.png"
    assert "no valid mocap pose of 'Board'" in c1["cameras/cam1/board/0005.png"]
    assert "lost tracking" in c1["cameras/cam1/board/0005.png"]
    c2 = {v: r for v, r in report["cameras"]["cam2"]["dropped"]}
    assert c2 == {"cameras/cam2/board/empty.png": "board 8x5 not found"}
    assert report["cameras"]["cam1"]["views_used"] == 11 and report["cameras"]["cam2"]["views_used"] == 12
    c3 = report["cameras"]["cam3"]
    assert c3["status"] == "failed" and "camera 'cam3'" in c3["error"] and "2 usable" in c3["error"]
    json.dumps(report, allow_nan=False)


def test_paper_method_is_worse_than_joint(session_dir, joint):
    root, _ = session_dir
    truth = read_calibration(root / "truth" / "calibration.json")
    paper, report = calibrate_session(load_session(root), "paper", clock="fixed", progress=False)
    ev_p = evaluate_calibration(paper, truth)
    ev_j = evaluate_calibration(joint[0], truth)
    assert not report["board"]["refined"]
    np.testing.assert_allclose(paper.T_marker_corner0, load_session(root).board.T_marker_corner0)
    assert ev_p["summary"]["median_center_mm"] > 2 * ev_j["summary"]["median_center_mm"]
    assert ev_p["board"]["translation_mm"] > 9.0


def test_cli_calibrate_and_evaluate(session_dir, cli_calibrated, tmp_path, capsys):
    root, _ = session_dir
    rc, text, folder = cli_calibrated  # `multilog -q calibrate ... --report ... --clock fixed`
    out = folder / "calibration.json"
    assert rc == 1  # cam3 could not be calibrated; the others are written
    assert "cam3" in text and "failed" in text and "board offset" in text
    assert "held px" in text and "tracked-pose model by held-out error" in text and "model is kept" in text
    # the pose-noise model kept: the table says its meas px is not its objective (issue 20, kuka_1)
    assert "meas px is not what the pose-noise model minimises" in text and "compare the two by held px" in text
    assert "session.toml (--clock fixed)" in text
    rep = json.loads((folder / "report.json").read_text())
    for c in (rep["cameras"]["cam1"], rep["board"]):  # reported sigma: the model's, or the capture jackknife
        t = "center" if "views_used" in c else "translation"  # where significantly larger
        for m, jk, key in ((f"sigma_{t}_model_mm", f"sigma_{t}_jackknife_mm", f"sigma_{t}_mm"),
                           ("sigma_rotation_model_deg", "sigma_rotation_jackknife_deg", "sigma_rotation_deg")):
            assert c[m] > 0 and c[jk] > 0 and c["jackknife_threshold"] > 1
            s2 = c[m.replace("_model_", "_intrinsics_")] ** 2    # the fixed K's share: tested without it
            k2 = c["jackknife_threshold"] ** 2
            assert c[key] == (c[jk] if c[jk] ** 2 - s2 > k2 * max(c[m] ** 2 - s2, 0.0) else c[m])
    assert rep["board"]["jackknife_captures"] >= 12
    assert main(["-q", "calibrate", str(root), "--out", str(tmp_path / "c.json"), "--pose-noise", "0.3"]) == 2
    assert "--pose-noise must be" in capsys.readouterr().err
    calib = read_calibration(out)
    assert set(calib.cameras) == {"cam0", "cam1", "cam2"} and calib.extra["method"] == "joint"
    assert main(["evaluate", str(root), str(out), "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert set(ev["cameras"]["cam1"]) == {"center_mm", "rotation_deg", "f_px", "c_px", "clock_s", "clock_bound_s"}
    assert ev["cameras"]["cam1"]["clock_bound_s"] is None  # --clock fixed: nothing estimated, no bound
    assert set(ev["board"]) == {"translation_mm", "rotation_deg"}
    assert ev["board"]["translation_mm"] < 1.0
    assert main(["evaluate", str(root), str(out)]) == 0
    assert "board offset error" in capsys.readouterr().out
    # no truth -> one line, exit 2
    assert main(["evaluate", str(tmp_path), str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "truth/calibration.json" in err[0]


def test_nothing_solvable_is_one_clear_error(session_dir, tmp_path):
    root, _ = session_dir
    s = load_session(root)
    from dataclasses import replace

    only_few = replace(s, cameras=tuple(c for c in s.cameras if c.name == "cam3"))
    with pytest.raises(CalibrationError, match="no camera could be calibrated.*cam3"):
        calibrate_session(only_few, "joint", clock="fixed", progress=False)
    bad_body = replace(s, board=replace(s.board, body="Wand"))
    with pytest.raises(CalibrationError, match="no rigid body 'Wand'.*Board"):
        calibrate_session(bad_body, "paper", progress=False)


def test_clock_of_a_still_board_keeps_a_given_clock_and_refuses_without_one(session_dir, tmp_path):
    """By default the clocks are estimated; this session's board is held still over every capture, so no
    camera's offset can be established. session.toml gives every camera's clock_offset_s: it is kept, each
    camera with one line saying it was not verified. Without a clock given, each camera fails with its reason
    and the fix; none gets a silent offset."""
    import shutil

    root, _ = session_dir
    calib, report = calibrate_session(load_session(root), "paper", progress=False)
    for n in ("cam0", "cam1", "cam2"):
        k = report["cameras"][n]["clock"]
        assert k["mode"] == "given" and k["offset_s"] == CLOCK[n]
        assert calib.cameras[n].clock_offset_s == CLOCK[n] and calib.cameras[n].clock_drift_ppm == 0.0
        line = [m for m in report["messages"] if m.startswith(f"{n}: ")]
        assert len(line) == 1 and "board still over every capture: offset known only within" in line[0] \
            and "NOT verified" in line[0] and f"clock_offset_s = {CLOCK[n]:+.6f} s" in line[0]

    bare = tmp_path / "noclock"
    shutil.copytree(root, bare)
    toml = bare / "session.toml"
    toml.write_text("\n".join(x for x in toml.read_text().splitlines() if not x.startswith("clock_offset_s")))
    with pytest.raises(CalibrationError) as exc:
        calibrate_session(load_session(bare), "paper", progress=False)
    msg = str(exc.value)
    for n in ("cam0", "cam1", "cam2"):
        assert f"{n}: board still over every capture: offset known only within" in msg
    assert "cam3: board seen in 2 capture(s) only" in msg and "give clock_offset_s" in msg
    assert "NOT verified" not in msg


def test_still_board_pose_is_averaged_moving_one_is_not():
    from scipy.spatial.transform import Rotation

    from multilog_bpy.calib.session import board_pose_at
    from multilog_bpy.transforms import T_from_euler, pose_error

    rng = np.random.default_rng(5)
    t = np.arange(0.0, 2.0, 1 / 120)
    T_true = T_from_euler("xyz", [10.0, -20.0, 30.0], [1000.0, 2000.0, 1500.0])
    noise_rot = Rotation.from_rotvec(np.radians(0.05) * rng.normal(size=(t.size, 3)))
    q = (noise_rot * Rotation.from_matrix(T_true[:3, :3])).as_quat()
    p = T_true[:3, 3] + rng.normal(scale=0.3, size=(t.size, 3))
    still = trajectory_from_arrays("Board", t, q, p)
    T_at = still.sample([1.0]).T_mocap_marker[0]
    T_avg, averaged = board_pose_at(still, 1.0, T_at, 0.05)
    assert averaged
    e_at, e_avg = pose_error(T_at, T_true), pose_error(T_avg, T_true)
    assert e_avg[0] < 0.25 and e_avg[1] < 0.025 and e_avg[0] < e_at[0]
    moving = trajectory_from_arrays("Board", t, q, p + np.outer(t, [50.0, 0, 0]))  # 50 mm/s: 10 mm in 0.2 s
    T_at = moving.sample([1.0]).T_mocap_marker[0]
    T_m, averaged = board_pose_at(moving, 1.0, T_at, 0.05)
    assert not averaged and T_m is T_at
    assert board_pose_at(still, 1.0, T_at, 0.05, average_s=0.0) == (T_at, False)


def test_a_second_calibration_reads_every_detection_from_the_cache(session_dir, tmp_path, board_detector_calls):
    """Issue 14 (the demo's time): the board detection cache (calib/detection_cache.py) across processes: the
    second run of calibrate calls no detector and gives the same calibration."""
    from multilog_bpy.calib.detection_cache import DetectionCache

    n = board_detector_calls
    session = load_session(session_dir[0])
    first, _ = calibrate_session(session, "paper", clock="fixed", progress=False,
                                 cache=DetectionCache(tmp_path / "cache"))
    detected = n["calls"]
    assert detected >= 30
    again = DetectionCache(tmp_path / "cache")          # as a new process finds it: nothing in memory
    second, _ = calibrate_session(session, "paper", clock="fixed", progress=False, cache=again)
    assert n["calls"] == detected and again.stats["hits"] == detected and again.stats["detected"] == 0
    for name, c in first.cameras.items():
        assert np.array_equal(c.T_mocap_cam, second.cameras[name].T_mocap_cam)
        assert np.array_equal(c.camera.K, second.cameras[name].camera.K)


def test_the_clock_line_says_when_the_drift_was_not_estimated():
    """A camera whose drift the board could not pin has no drift sigma (None in the report): the table says so
    instead of printing '+--'; an estimated drift prints its sigma."""
    from multilog_bpy.commands.calibrate import format_report

    def clock(sigma_drift):
        return {"mode": "estimated", "offset_s": 12.5, "drift_ppm": 0.0 if sigma_drift is None else 20.0,
                "sigma_offset_s": 0.002, "sigma_drift_ppm": sigma_drift, "evidence": "e",
                "instant_uncertainty_max_s": 0.0438}

    text = format_report({"method": "paper", "cameras": {
        "cam01": {"status": "failed", "error": "x", "clock": clock(4.1)},
        "cam03": {"status": "failed", "error": "x", "clock": clock(None)}}})
    lines = {ln.split()[0]: ln for ln in text.splitlines() if " estimated " in ln}
    assert "(+-0.0020 s, +-4.1 ppm): e; its images' instants within +-43.8 ms" in lines["cam01"]
    assert "+0.0 ppm (+-0.0020 s, drift not estimated): e" in lines["cam03"] and "+--" not in text
