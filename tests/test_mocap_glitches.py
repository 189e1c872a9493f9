"""Mocap glitches (issue 14): jumps and flips beyond the limits, found with hand-derived intervals, no false
alarm on noisy or hard-stopping bodies, limits from session.toml and the CLI, and the fault injections at
tiny size through ``session check`` and ``annotate`` (the glitch instants dropped with their reason)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_dataset_kit import make_scenario

from multilog_bpy.cli import main as cli_main
from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate
from multilog_bpy.errors import InputError
from multilog_bpy.mocap import Trajectory, load_session_trajectories
from multilog_bpy.mocap.glitches import GlitchLimits, find_glitches, glitch_reasons
from multilog_bpy.session import load_session
from multilog_bpy.session_check import check_session
from multilog_bpy.session_rules import require_valid_session
from multilog_bpy.synth.faults import Fault, apply_pose_faults, read_faults, write_faulty_session
from multilog_bpy.transforms import T_from_euler

RATE = 100.0


def _traj(n=300, v_mm_s=(300.0, 0.0, 0.0), yaw_deg_s=20.0, noise_mm=0.0, noise_deg=0.0, seed=0, rate=RATE):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    T = np.stack([T_from_euler("xyz", [0.0, 0.0, yaw_deg_s * x], np.asarray(v_mm_s) * x + [100.0, 50.0, 200.0])
                  for x in t])
    if noise_mm or noise_deg:
        T[:, :3, 3] += rng.normal(0.0, noise_mm, (n, 3))
        T[:, :3, :3] = Rotation.from_rotvec(np.radians(rng.normal(0.0, noise_deg, (n, 3)))).as_matrix() @ T[:, :3, :3]
    return Trajectory("B", t, T, np.ones(n, bool))


def _with(tr, T):
    return Trajectory(tr.body, tr.t_mocap_s, T, tr.valid)


def test_a_flip_for_half_a_second_is_one_glitch_from_the_sample_before_to_the_one_after():
    tr = _traj()
    T = tr.T_mocap_marker.copy()
    T[100:150] = T[100:150] @ T_from_euler("xyz", [0.0, 0.0, 180.0], [0.0, 0.0, 0.0])  # samples 1.00..1.49 s
    (g,) = find_glitches(_with(tr, T), GlitchLimits())
    assert (g.t_start_s, g.t_end_s) == (pytest.approx(0.99), pytest.approx(1.50))
    assert "flip for 0.500 s" in g.reason and "'B'" in g.reason and "deg/s > 720" in g.reason
    q = np.array([0.985, 0.99, 1.2, 1.5, 1.505])
    assert [r is not None for r in glitch_reasons([g], q)] == [False, True, True, True, False]


def test_a_step_is_a_glitch_of_its_own_step_by_acceleration_there_and_back():
    tr = _traj()
    T = tr.T_mocap_marker.copy()
    T[150:, :3, 3] += [40.0, 0.0, 0.0]   # 40 mm in 10 ms: 4300 mm/s (< 5000), 400 000 mm/s^2 both sides
    (g,) = find_glitches(_with(tr, T), GlitchLimits())
    assert (g.t_start_s, g.t_end_s) == (pytest.approx(1.49), pytest.approx(1.50))
    assert "jump" in g.reason and "moves 43.0 mm" in g.reason and "there and back" in g.reason
    assert "mm/s >" not in g.reason
    # a speed limit below 4300 mm/s names the speed too; an infinite accel limit alone finds nothing
    assert "4300 mm/s > 4000" in find_glitches(_with(tr, T), GlitchLimits(max_speed_mm_s=4000.0))[0].reason
    assert find_glitches(_with(tr, T), GlitchLimits(max_accel_mm_s2=np.inf)) == []


def test_a_jump_away_and_back_is_one_excursion_but_a_long_one_is_two_steps():
    tr = _traj()
    T = tr.T_mocap_marker.copy()
    T[100:103, :3, 3] += [0.0, 80.0, 0.0]
    (g,) = find_glitches(_with(tr, T), GlitchLimits())
    assert "jump for 0.030 s" in g.reason and (g.t_start_s, g.t_end_s) == (pytest.approx(0.99), pytest.approx(1.03))
    T = tr.T_mocap_marker.copy()
    T[100:130, :3, 3] += [0.0, 80.0, 0.0]
    gs = find_glitches(_with(tr, T), GlitchLimits(max_glitch_s=0.2))   # 0.3 s > 0.2 s: two steps
    assert [(round(g.t_start_s, 2), round(g.t_end_s, 2)) for g in gs] == [(0.99, 1.0), (1.29, 1.3)]


def test_no_glitch_in_noise_nor_at_a_hard_stop():
    for seed in range(3):   # the demo studio's noise at 120 Hz, moving and turning
        assert find_glitches(_traj(n=2000, noise_mm=0.3, noise_deg=0.1, seed=seed, rate=120.0), GlitchLimits()) == []
    tr = _traj(v_mm_s=(0.0, 0.0, 0.0), yaw_deg_s=0.0)
    T = tr.T_mocap_marker.copy()
    T[:100, :3, 3] += np.outer(np.arange(100) - 100.0, [25.0, 0.0, 0.0])  # 2500 mm/s, stops dead at sample 100
    assert find_glitches(_with(tr, T), GlitchLimits()) == []            # 250 000 mm/s^2 once, not back


def _limits_toml(root, extra: str):
    text = (root / "session.toml").read_text().replace("max_gap_s = 0.05\n", f"max_gap_s = 0.05\n{extra}\n")
    (root / "session.toml").write_text(text)


def test_limits_from_session_toml_and_overrides(tmp_path):
    scen = make_scenario(tmp_path / "s", n_frames=1)
    _limits_toml(scen.root, "max_speed_mm_s = 1500\nmax_angular_rate_deg_s = inf")
    lim = GlitchLimits.of_session(load_session(scen.root), max_glitch_s=0.5, max_accel_mm_s2=None)
    assert lim == GlitchLimits(max_speed_mm_s=1500.0, max_angular_rate_deg_s=np.inf, max_glitch_s=0.5)
    _limits_toml(scen.root, "max_sped_mm_s = 3")
    with pytest.raises(InputError, match="unknown key 'max_sped_mm_s'.*did you mean 'max_speed_mm_s'"):
        load_session(scen.root)
    shutil.rmtree(scen.root)
    scen = make_scenario(tmp_path / "s", n_frames=1)
    _limits_toml(scen.root, "max_glitch_s = 0")
    with pytest.raises(InputError, match="mocap.max_glitch_s: must be > 0"):
        load_session(scen.root)
    with pytest.raises(InputError, match="max_speed_mm_s=-1.0 must be > 0"):
        AnnotateOptions(max_speed_mm_s=-1.0)


FLIP = Fault("flip", "KLT1", 0.45, 0.75)                 # frames at t_mocap 0.5 and 0.7 s
OFFSET = Fault("offset", "PAL1", 0.25, 0.95, offset_mm=15.0, offset_deg=1.0)
SHIFT = Fault("marker_frame", "KLT2", offset_mm=30.0)
CLOCK = Fault("clock", "cam_b", clock_s=0.08)


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    base = tmp_path_factory.mktemp("faults")
    scen = make_scenario(base / "clean", n_frames=6)
    return scen, write_faulty_session(scen.root, base / "faulty", [FLIP, OFFSET, SHIFT, CLOCK])


def test_the_faulty_copy_holds_exactly_the_injected_faults(faulty):
    scen, root = faulty
    assert read_faults(root / "faults.json") == [FLIP, OFFSET, SHIFT, CLOCK]
    got = load_session_trajectories(load_session(root))
    want = apply_pose_faults(scen.trajectories, [FLIP, OFFSET, SHIFT, CLOCK])
    for body, tr in want.items():
        ok = tr.valid
        assert np.array_equal(got[body].valid, ok)
        np.testing.assert_allclose(got[body].T_mocap_marker[ok], tr.T_mocap_marker[ok], atol=1e-6)
    klt1 = scen.trajectories["KLT1"]
    k = int(np.argmin(np.abs(klt1.t_mocap_s - 0.6)))     # flipped: the same origin, x and y reversed
    np.testing.assert_allclose(got["KLT1"].T_mocap_marker[k, :3, :2], -klt1.T_mocap_marker[k, :3, :2], atol=1e-9)
    k = 10                                              # the marker frame 30 mm along its x all the take
    shift = got["KLT2"].T_mocap_marker[k, :3, 3] - scen.trajectories["KLT2"].T_mocap_marker[k, :3, 3]
    np.testing.assert_allclose(shift, 30.0 * scen.trajectories["KLT2"].T_mocap_marker[k, :3, 0], atol=1e-6)
    clean = load_session(scen.root).images("cam_b", "frames")
    late = load_session(root).images("cam_b", "frames")
    np.testing.assert_allclose([r.t_cam_s - c.t_cam_s for r, c in zip(late, clean, strict=True)], 0.08, atol=1e-9)
    assert load_session(root).images("cam_a") == [r.__class__(r.camera, r.path, r.kind, r.t_cam_s)
                                                   for r in load_session(scen.root).images("cam_a")]


def test_session_check_reports_the_flip_and_annotate_runs_on(faulty, capsys):
    _, root = faulty
    session, problems = check_session(root)
    glitch = [p for p in problems if p.kind == "glitch"]
    assert len(glitch) == 1 and {p.kind for p in problems} == {"glitch", "board"}   # the kit has no board images
    assert "body 'KLT1': flip" in glitch[0] and "t_mocap 0.440..0.760 s" in glitch[0]
    assert require_valid_session(root, "annotate").name == session.name
    assert cli_main(["session", "check", str(root)]) == 2
    assert "flip" in capsys.readouterr().out
    assert cli_main(["session", "check", str(root), "--max-angular-rate-deg-s", "inf",
                     "--max-speed-mm-s", "inf", "--max-accel-mm-s2", "inf"]) == 2
    assert "glitch" not in capsys.readouterr().out                                   # tests off: no glitch


def test_annotate_drops_every_glitch_instant_with_its_reason_and_nothing_else(faulty, tmp_path):
    scen, root = faulty
    out = tmp_path / "ds"
    inp = SessionInput(load_session(root), scen.calibration)
    annotate([inp], out, scen.backend(), AnnotateOptions(progress=False))
    drops = json.loads((out / "report.json").read_text())["drops"]
    glitch = [d for d in drops if "mocap glitch" in (d["reason"] or "")]
    assert {(d["object"], d["camera"], round(d["t_mocap_s"], 3)) for d in glitch} == \
        {("klt_1", c, t) for c in ("cam_a", "cam_c") for t in (0.5, 0.7)} | {("klt_1", "cam_b", 0.58)}  # 80 ms late
    assert all("flip" in d["reason"] for d in glitch)
    summary = json.loads((out / "report.json").read_text())["summary"]
    assert summary["instance_drops_by_reason"]["mocap glitch: flip"] == 5
    gt = [json.loads(p.read_text()) for p in sorted((out / "train").glob("*/scene_gt.json"))]
    n_inst = sum(len(v) for g in gt for v in g.values())
    out2 = tmp_path / "ds2"                         # limits off: the flipped instances are written instead
    annotate([inp], out2, scen.backend(), AnnotateOptions(progress=False, max_angular_rate_deg_s=np.inf,
                                                          max_speed_mm_s=np.inf, max_accel_mm_s2=np.inf))
    gt2 = [json.loads(p.read_text()) for p in sorted((out2 / "train").glob("*/scene_gt.json"))]
    assert sum(len(v) for g in gt2 for v in g.values()) == n_inst + 5


def test_tune_leaves_out_the_glitch_instants_annotate_drops(faulty, tmp_path):
    """tune poses objects from without_glitches trajectories: the flip's instants have no pose (the glitch
    its reason), elsewhere every pose is the mocap's; a hand mask there is dropped, a photo frame left out
    of the evidence, and tune_session runs on the faulty session."""
    import cv2

    from multilog_bpy.evidence.session import build_camera_evidence
    from multilog_bpy.mocap.glitches import GlitchFreeTrajectory, without_glitches
    from multilog_bpy.session import mask_path
    from multilog_bpy.tuning.tune import build_camera_objective, tune_session

    scen, faulty_root = faulty
    root = tmp_path / "s"
    shutil.copytree(faulty_root, root, symlinks=True)
    session = load_session(root)
    trajs = load_session_trajectories(session)
    clean, found = without_glitches(session, trajs, GlitchLimits.of_session(session))
    assert sorted(found) == ["KLT1"] and isinstance(clean["KLT1"], GlitchFreeTrajectory)
    assert all(clean[b] is trajs[b] for b in trajs if b != "KLT1")
    g = found["KLT1"][0]
    t = np.array([0.3, g.t_start_s, 0.5, 0.7, g.t_end_s, 0.9])
    s, s0 = clean["KLT1"].sample(t), trajs["KLT1"].sample(t)
    assert s.valid.tolist() == [True, False, False, False, False, True]
    assert all("mocap glitch of body 'KLT1': flip" in r for r in s.reasons[1:5])
    np.testing.assert_array_equal(s.T_mocap_marker[[0, 5]], s0.T_mocap_marker[[0, 5]])
    assert s0.valid.all()                                            # the raw mocap has a pose there
    # a hand mask of klt_1 on every cam_a frame: the two at the flip are dropped with the glitch as reason
    cal = scen.calibration
    cam = cal["cam_a"].camera
    recs = session.images("cam_a", "frames")
    for r in recs:
        p = mask_path(session, "cam_a", r.path.rsplit("/", 1)[-1].rsplit(".", 1)[0], "klt_1")
        p.parent.mkdir(parents=True, exist_ok=True)
        m = np.zeros((cam.height, cam.width), np.uint8)
        m[10:30, 10:30] = 255
        cv2.imwrite(str(p), m)
    dropped: list = []
    obj = build_camera_objective(session, cal, "cam_a", clean, dropped=dropped)
    assert len(obj) == len(recs) - 2
    assert sum("mocap glitch of body 'KLT1': flip" in d for d in dropped) == 2
    assert len(build_camera_objective(session, cal, "cam_a", trajs)) == len(recs)
    ev = build_camera_evidence(session, cal, "cam_a", clean)
    left_out = [d for d in ev.dropped if "frame left out of the evidence" in d]
    assert len(ev) == len(recs) - 2 and len(left_out) == 2 and all("flip" in d for d in left_out)
    assert sorted(round(float(f.t_cam_s + cal["cam_a"].clock_offset_s), 3) for f in ev.frames) == \
        sorted(round(float(x), 3) for x in np.array([r.t_cam_s for r in recs]) + cal["cam_a"].clock_offset_s
               if not 0.45 < x < 0.75)
    assert len(build_camera_evidence(session, cal, "cam_a", trajs)) == len(recs)
    _, report = tune_session(session, cal, "contour", cameras=["cam_a"], evidence="photos", progress=False)
    assert report.cameras[0].camera == "cam_a"
    assert sum("frame left out of the evidence" in d for d in report.dropped) == 2
