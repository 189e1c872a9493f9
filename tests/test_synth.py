"""The synthetic studio: images, truth and conventions agree.

One real ``multilog synth --size tiny`` run (Cycles) is shared by the test session (``tiny_session``); the
planning/writing checks that do not need pixels from Cycles run the same generator with a flat stand-in
renderer (fast, deterministic).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from multilog_bpy.calib.board import detect_corners
from multilog_bpy.calibration import read_calibration
from multilog_bpy.errors import InputError
from multilog_bpy.geometry.boxes import mask_iou as iou
from multilog_bpy.mesh import read_ply
from multilog_bpy.session import load_session
from multilog_bpy.session_check import check_session
from multilog_bpy.synth import generate, load_studio
from multilog_bpy.synth.masks import hand_drawn_mask, signed_distance
from multilog_bpy.synth.meshes import MODEL_BUILDERS, make_model
from multilog_bpy.synth.raster import rasterize_scene
from multilog_bpy.transforms import T_from_list, invert_T, pose_error

ROOT = Path(__file__).resolve().parents[1]
STUDIO = ROOT / "scenes" / "demo_warehouse.toml"


class FlatRenderer:
    """A stand-in for Cycles: every pixel mid grey (the generator's logic without the render cost)."""

    def __init__(self, scene, samples):
        self.items = {it.name for it in scene.items}

    def render(self, job, mode):
        x0, y0, x1, y1 = job.region or (0, 0, job.camera.width, job.camera.height)
        assert set(job.T_world_obj) <= self.items
        return np.full((y1 - y0, x1 - x0, 3), 0.18, np.float32)

    def close(self):
        pass


def _truth_lines(root: Path) -> list[dict]:
    return [json.loads(line) for line in (root / "truth/image_poses.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def tiny(tiny_session) -> Path:
    """``multilog synth scenes/demo_warehouse.toml --size tiny --seed 3`` (Cycles; conftest's session-wide
    fixture, read-only)."""
    return tiny_session


@pytest.fixture(scope="module")
def flat_exact(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "flat_exact"
    generate(load_studio(STUDIO), out, size="tiny", seed=5, no_noise=True, renderer_factory=FlatRenderer,
             progress=False)
    return out


# -- the real run -----------------------------------------------------------------------------------------------

@pytest.mark.bpy  # the tiny session is made by Cycles
@pytest.mark.slow
def test_tiny_session_passes_check_and_has_every_part(tiny):
    session, problems = check_session(tiny)
    assert problems == []
    assert [c.name for c in session.cameras] == ["cam01", "cam03"]
    assert len(session.objects) == 9 and {o.obj_id for o in session.objects} == {1, 2, 3, 4, 5}
    for cam in session.cameras:
        frames = session.images(cam.name, "frames")
        assert len(frames) == 5
        assert len(session.images(cam.name, "board")) >= 3
        assert len(session.images(cam.name, "intrinsics")) == 6
        img = cv2.imread(str(session.root / frames[0].path))
        assert img.shape == (512, 648, 3)
        assert 40 < img.mean() < 220 and img.std() > 15          # a lit, textured render, not a blank
    assert len(list((tiny / "masks").rglob("*.png"))) >= 4
    calib = read_calibration(tiny / "truth/calibration.json")
    assert sorted(calib.cameras) == ["cam01", "cam03"]
    lines = _truth_lines(tiny)
    n_images = sum(len(session.images(c.name)) for c in session.cameras)
    assert len(lines) == n_images
    assert all(set(d["T_mocap_obj"]) == {o.name for o in session.objects} for d in lines)


def detect_opencv(image: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """Plain OpenCV: findChessboardCorners, then cornerSubPix with a window of 0.4 x the corner spacing."""
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    ok, c = cv2.findChessboardCorners(gray, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH |
                                      cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    g = c.reshape(rows, cols, 2)
    spacing = min(np.linalg.norm(np.diff(g, axis=1), axis=-1).min(), np.linalg.norm(np.diff(g, axis=0), axis=-1).min())
    win = int(np.clip(0.4 * spacing, 2, 12))
    c = cv2.cornerSubPix(gray, c, (win, win), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4))
    return c.reshape(-1, 2).astype(np.float64)


@pytest.mark.bpy  # the tiny session is made by Cycles
@pytest.mark.slow
def test_detected_board_corners_match_true_projection(tiny):
    """OpenCV's corners in the photographs agree with the true corners through the true camera (< 0.5 px).

    Also checked with the project's detector (multilog_bpy.calib.board.detect_corners): it must find the
    fully visible boards as well."""
    session = load_session(tiny)
    calib = read_calibration(tiny / "truth/calibration.json")
    by_image = {d["image"]: d for d in _truth_lines(tiny)}
    b = session.board
    n_checked, n_full, n_project, worst = 0, 0, 0, 0.0
    for cam in session.cameras:
        cc = calib[cam.name]
        for rec in session.images(cam.name, "board") + session.images(cam.name, "intrinsics"):
            T_mocap_marker = T_from_list(by_image[rec.path]["T_mocap_marker"])
            corners_w = (b.corners_corner0_mm() @ calib.T_marker_corner0[:3, :3].T + calib.T_marker_corner0[:3, 3])
            corners_w = corners_w @ T_mocap_marker[:3, :3].T + T_mocap_marker[:3, 3]
            uv, _ = cc.camera.project_world(cc.T_cam_mocap, corners_w)
            g = uv.reshape(b.rows, b.cols, 2)
            square_px = min(np.linalg.norm(np.diff(g, axis=1), axis=-1).min(),
                            np.linalg.norm(np.diff(g, axis=0), axis=-1).min())
            # a board fully in view with squares of >= 10 px must be found (smaller ones may be missed)
            inside = np.all((uv > 15) & (uv < [cc.camera.width - 15, cc.camera.height - 15])) and square_px >= 10
            image = cv2.imread(str(tiny / rec.path))
            det = detect_opencv(image, b.cols, b.rows)
            n_full += bool(inside)
            n_project += bool(inside) and detect_corners(image, b.cols, b.rows) is not None
            if det is None:
                continue
            err = min(np.abs(det - uv).max(), np.abs(det[::-1] - uv).max())   # the grid may be read backwards
            if square_px >= 8:           # very oblique or tiny boards are detector-limited (~0.5-1 px)
                worst = max(worst, err)
                n_checked += 1
    assert n_checked >= 12 and n_checked >= 0.9 * n_full and n_project >= 0.9 * n_full
    assert worst < 0.5, worst


@pytest.mark.bpy  # the tiny session is made by Cycles
@pytest.mark.slow
def test_truth_poses_fall_on_cycles_object_index_render(tiny):
    """Meshes at their true poses through the true (distorted) cameras cover exactly what Cycles renders."""
    from multilog_bpy.blender.synth_render import StudioRenderer
    from multilog_bpy.synth.scene import RenderItem, RenderScene, SynthJob
    from multilog_bpy.synth.spec import LightSpec

    session = load_session(tiny)
    calib = read_calibration(tiny / "truth/calibration.json")
    meshes = {o.name: read_ply(o.mesh) for o in session.objects}
    items = tuple(RenderItem(o.name, meshes[o.name], "painted", i + 1) for i, o in enumerate(session.objects))
    lines = [d for d in _truth_lines(tiny) if "/frames/" in d["image"]]
    checked = 0
    with StudioRenderer(RenderScene(LightSpec(), items), samples=1) as r:
        for d in (lines[0], lines[-1]):
            cc = calib[d["camera"]]
            poses = {n: T_from_list(T) for n, T in d["T_mocap_obj"].items()}
            idx = r.render(SynthJob(d["image"], cc.camera, cc.T_mocap_cam, poses), "index")
            names = [o.name for o in session.objects]
            rr = rasterize_scene(cc.camera, [meshes[n] for n in names], [cc.T_cam_mocap @ poses[n] for n in names])
            for i, n in enumerate(names):
                truth = rr.ids == i
                if truth.sum() < 150:
                    continue
                assert iou(idx == i + 1, truth) >= 0.99, (d["image"], n, iou(idx == i + 1, truth))
                checked += 1
        # Blender's own perspective camera (lens, shift, pixel aspect from K) agrees with the pinhole model too
        r.lens, r.cameras = "pinhole", {}
        d = lines[0]
        cc = calib[d["camera"]]
        pin = cc.camera.with_(dist=np.zeros(0))
        poses = {n: T_from_list(T) for n, T in d["T_mocap_obj"].items()}
        idx = r.render(SynthJob("pinhole", pin, cc.T_mocap_cam, poses), "index")
        rr = rasterize_scene(pin, [meshes[n] for n in names], [cc.T_cam_mocap @ poses[n] for n in names])
        for i, n in enumerate(names):
            if (rr.ids == i).sum() >= 150:
                assert iou(idx == i + 1, rr.ids == i) >= 0.99, (n, "pinhole")
    assert checked >= 6


@pytest.mark.bpy  # the tiny session is made by Cycles
@pytest.mark.slow
def test_motive_export_reads_back_to_truth_within_noise(tiny):
    from multilog_bpy.mocap import load_session_trajectories

    session = load_session(tiny)
    trajs = load_session_trajectories(session)
    lines = _truth_lines(tiny)
    frames = [d for d in lines if "/frames/" in d["image"] or "/board/" in d["image"]]
    t = np.array([d["t_mocap_s"] for d in frames])
    dts, drs = [], []
    for o in session.objects:
        s = trajs[o.body].sample(t)
        for k, d in enumerate(frames):
            if not s.valid[k]:
                continue
            T_true_marker = T_from_list(d["T_mocap_obj"][o.name]) @ invert_T(o.T_marker_model)
            dt, dr = pose_error(s.T_mocap_marker[k], T_true_marker)
            dts.append(dt)
            drs.append(dr)
    dts, drs = np.array(dts), np.array(drs)
    assert len(dts) > 0.8 * len(frames) * len(session.objects)
    # noise 0.3 mm and 0.05 deg per axis: |3D error| ~ 0.5 mm and ~0.08 deg
    assert 0.2 < np.median(dts) < 1.0 and dts.max() < 3.0
    assert np.median(drs) < 0.15 and drs.max() < 0.5
    board = trajs[session.board.body].sample(np.array([d["t_mocap_s"] for d in json.loads(
        (tiny / "truth/board_poses.json").read_text())]))
    assert board.valid.sum() >= 4


# -- the generator without Cycles ---------------------------------------------------------------------------------

@pytest.mark.slow  # the flat_exact fixture generates a studio
def test_no_noise_chain_is_exact(flat_exact):
    """With --no-noise: clocks exact (t_cam = t_mocap), mocap = truth to the file's precision."""
    from multilog_bpy.mocap import load_session_trajectories

    session = load_session(flat_exact)
    calib = read_calibration(flat_exact / "truth/calibration.json")
    assert all(c.clock_offset_s == 0.0 for c in calib.cameras.values())
    lines = {d["image"]: d for d in _truth_lines(flat_exact)}
    trajs = load_session_trajectories(session)
    worst_t, worst_r = 0.0, 0.0
    for cam in session.cameras:
        for rec in session.images(cam.name, "frames"):
            d = lines[rec.path]
            assert abs(rec.t_cam_s - d["t_mocap_s"]) < 1e-6
            for o in session.objects:
                s = trajs[o.body].sample(np.array([rec.t_cam_s]))
                assert s.valid[0]
                T_obj = s.T_mocap_marker[0] @ o.T_marker_model
                dt, dr = pose_error(T_obj, T_from_list(d["T_mocap_obj"][o.name]))
                worst_t, worst_r = max(worst_t, float(dt[()])), max(worst_r, float(dr[()]))
    assert worst_t < 0.05 and worst_r < 1e-3, (worst_t, worst_r)


@pytest.mark.slow  # the flat_exact fixture generates a studio
def test_truth_contract_and_nominal_board_offset(flat_exact):
    session = load_session(flat_exact)
    calib = read_calibration(flat_exact / "truth/calibration.json")
    dt, dr = pose_error(session.board.T_marker_corner0, calib.T_marker_corner0)
    assert abs(float(dt) - 10.0) < 1e-6 and abs(float(dr) - 1.0) < 1e-6
    # true corner0: the 5 x 8 pattern of 120 mm squares centred on the 841 x 1189 mm sheet
    np.testing.assert_allclose(calib.T_marker_corner0[:3, 3], [(841 - 720) / 2 + 120, (1189 - 1080) / 2 + 120, 0])
    poses = json.loads((flat_exact / "truth/board_poses.json").read_text())
    n_captures = load_studio(STUDIO).size("tiny").board_captures
    assert len(poses) == n_captures and all(set(p) == {"t_mocap_s", "T_mocap_marker"} for p in poses)
    for line in _truth_lines(flat_exact):
        assert set(line) >= {"camera", "image", "t_mocap_s", "T_mocap_obj"}
        assert (flat_exact / line["image"]).is_file()
    for cc in calib.cameras.values():
        # cameras at 3.5-4.5 m, looking down, 6-9 m from the room centre region
        assert 3500 <= cc.T_mocap_cam[2, 3] <= 4500 and cc.T_mocap_cam[2, 2] < -0.3
        assert 5800 <= np.linalg.norm(cc.T_mocap_cam[:3, 3]) <= 9500
        k1, k2 = cc.camera.dist[:2]
        assert -0.27 <= k1 <= -0.23 and 0.07 <= k2 <= 0.09 and cc.camera.fx != cc.camera.fy
        assert 650 / 2 <= cc.camera.fx <= 800 / 2                     # tiny: half resolution


@pytest.mark.slow  # the flat_exact fixture generates a studio
def test_moving_objects_respect_speed_and_clearance(flat_exact):
    studio = json.loads((flat_exact / "truth/studio.json").read_text())
    session = load_session(flat_exact)
    moving = [n for n, o in studio["objects"].items() if o["moving"]]
    assert 2 <= len(moving) <= 3
    lines = [d for d in _truth_lines(flat_exact) if d["camera"] == "cam01" and "/frames/" in d["image"]]
    t = np.array([d["t_mocap_s"] for d in lines])
    for n in moving:
        p = np.array([T_from_list(d["T_mocap_obj"][n])[:3, 3] for d in lines])
        speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)
        assert speed.max() <= 1000.0 * 1.05 and speed.max() > 50.0
        assert np.ptp(p[:, 2]) < 1e-6                                   # on the floor
    # footprints never overlap at any frame
    radii = {o.name: 0.5 * np.hypot(*np.ptp(read_ply(o.mesh).vertices_mm[:, :2], axis=0)) for o in session.objects}
    for d in lines:
        xy = {n: np.array(T)[:2, 3] for n, T in d["T_mocap_obj"].items()}
        names = sorted(xy)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                assert np.linalg.norm(xy[a] - xy[b]) >= radii[a] + radii[b]


@pytest.mark.bpy  # the tiny session is made by Cycles
@pytest.mark.slow
def test_generation_is_deterministic(tmp_path, flat_exact, tiny):
    """The same seed and settings give byte-identical output (images, mocap, truth)."""
    again = tmp_path / "again"
    generate(load_studio(STUDIO), again, size="tiny", seed=5, no_noise=True, renderer_factory=FlatRenderer,
             progress=False)
    files = sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(flat_exact) for p in flat_exact.rglob("*") if p.is_file())
    for rel in files:
        assert (again / rel).read_bytes() == (flat_exact / rel).read_bytes(), rel
    assert (again / "mocap/take.csv").read_bytes() != (tiny / "mocap/take.csv").read_bytes()
    with pytest.raises(InputError, match="already exists"):
        generate(load_studio(STUDIO), again, size="tiny", seed=5, renderer_factory=FlatRenderer, progress=False)
    # overwriting its own output replaces it completely (no images of the earlier run left behind)
    stray = again / "cameras/cam01/frames/frame_999999.jpg"
    stray.write_bytes(b"x")
    generate(load_studio(STUDIO), again, size="tiny", seed=5, no_noise=True, renderer_factory=FlatRenderer,
             progress=False, overwrite=True)
    assert not stray.exists() and check_session(again)[1] == []
    (again / "truth/studio.json").unlink()
    with pytest.raises(InputError, match="did not write"):
        generate(load_studio(STUDIO), again, size="tiny", seed=5, renderer_factory=FlatRenderer, progress=False,
                 overwrite=True)


def test_hand_masks_are_ragged_within_three_pixels():
    rng = np.random.default_rng(0)
    truth = np.zeros((200, 260), bool)
    cv2.fillPoly(truth.view(np.uint8), [np.array([[40, 30], [210, 50], [190, 170], [60, 150]])], 1)
    m = hand_drawn_mask(truth, rng)
    assert 0.85 < iou(m, truth) < 0.99
    sd = signed_distance(truth)
    diff = m ^ truth
    assert np.abs(sd[diff]).max() <= 3.6                      # the edge wanders at most ~3 px
    assert np.percentile(np.abs(sd[diff]), 50) >= 0.5         # ... and does wander


def test_hand_masks_are_unbiased_and_smooth():
    """A careful annotator: no offset at zero wobble, no area bias on average, the edge error smooth along
    the contour (neighbouring edge pixels off by nearly the same amount, not a per-pixel wobble)."""
    rng = np.random.default_rng(1)
    bias, jumps = [], []
    for _ in range(20):
        truth = np.zeros((300, 300), bool)
        box = cv2.boxPoints(((150 + rng.uniform(), 150 + rng.uniform()), (100, 70), rng.uniform(0, 180)))
        cv2.fillPoly(truth.view(np.uint8), [np.round(box).astype(np.int32)], 1)
        assert np.array_equal(hand_drawn_mask(truth, rng, wobble_px=0.0), truth)
        m = hand_drawn_mask(truth, rng)
        bias.append((int(m.sum()) - int(truth.sum())) / truth.sum())
        # signed edge offset along the true contour: + where the mask grew, - where it shrank
        c = cv2.findContours(truth.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0][0].reshape(-1, 2)
        sd_m = signed_distance(m)[c[:, 1], c[:, 0]]
        jumps.append(np.abs(np.diff(sd_m)).mean())
    assert abs(np.mean(bias)) < 0.01
    assert np.mean(jumps) < 0.25                              # ~0.1 here; a 2 px-correlated wobble gives ~0.43


@pytest.mark.slow
def _plan_demo(tmp_path, monkeypatch, fn: str, spy) -> None:
    """Generate the demo size (seed 0) up to its first render with ``studio.<fn>`` replaced by ``spy(orig, *a,
    **kw)``: the planning runs, nothing is rendered."""
    from multilog_bpy.synth import studio

    orig = getattr(studio, fn)

    class Planned(Exception):
        pass

    def no_render(scene, samples):
        raise Planned

    monkeypatch.setattr(studio, fn, lambda *a, **kw: spy(orig, *a, **kw))
    with pytest.raises(Planned):
        generate(load_studio(STUDIO), tmp_path / "demo", size="demo", seed=0, renderer_factory=no_render,
                 progress=False)


def test_demo_board_walk_passes_every_camera_and_keeps_hard_views(tmp_path, monkeypatch):
    """The demo's board is carried along a walk past every camera (synth/board_path.py): every camera is
    turned to at least 3 times with the board at 3-6.5 m (the distances a person walks up to), sees >= 5
    boards a detector finds, and more than a third of the views are far (sheet < 160 px) or oblique
    (> 25 deg)."""
    from multilog_bpy.synth import studio
    from multilog_bpy.synth.motion import board_view_quality

    got = {}

    def spy(walk, cams, sheet, *args, **kw):
        got.update(cams=cams, sheet=sheet, poses=walk(cams, sheet, *args, **kw))
        return got["poses"]

    _plan_demo(tmp_path, monkeypatch, "board_path_poses", spy)
    assert len(got["poses"]) == 60
    hard = total = 0
    for i, cam in enumerate(got["cams"]):
        turned = [np.linalg.norm(T[:3, 3] - cam.T_mocap_cam[:3, 3]) for ci, T in got["poses"] if ci == i]
        assert sum(3000.0 < d < 6500.0 for d in turned) >= 3, (cam.name, np.round(turned))
        seen = [T for _, T in got["poses"] if studio.board_detectable(cam, T, got["sheet"], [])]
        assert len(seen) >= 5, cam.name
        for T in seen:
            T_cm = np.linalg.inv(cam.T_mocap_cam) @ T
            _, facing, _ = board_view_quality(cam.camera, T_cm, got["sheet"])
            uv = studio._sheet_corners_px(cam.camera, T_cm, got["sheet"])
            side = np.linalg.norm(uv - np.roll(uv, -1, axis=0), axis=1).min()
            hard += side < 160 or facing < np.cos(np.radians(25))
            total += 1
    assert hard > total / 3, (hard, total)


def test_models_have_real_shape_and_size():
    pallet = make_model("pallet")
    lo, hi = pallet.bounds_mm
    np.testing.assert_allclose(hi - lo, [1200, 800, 144])
    np.testing.assert_allclose((hi + lo) / 2, 0, atol=1e-9)
    klt = make_model("klt")
    lo, hi = klt.bounds_mm
    assert abs((hi - lo)[2] - 280) < 1e-9 and 600 <= (hi - lo)[0] <= 615
    for kind in MODEL_BUILDERS:
        m = make_model(kind)
        t = m.vertices_mm[m.faces]
        signed = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6
        box = np.prod(np.ptp(m.vertices_mm, axis=0))
        assert 0.05 * box < signed <= 1.1 * box, kind        # outward-facing (parts may overlap a little)
        if kind != "box":
            assert signed < 0.8 * box, kind                     # not a bare cuboid
        edges = np.linalg.norm(t - np.roll(t, 1, axis=1), axis=-1)
        assert edges.max() <= 100.0 * np.sqrt(2) + 1e-6
    # a KLT is open at the top: a vertical ray down its centre meets the bottom, not a lid
    top = klt.vertices_mm[:, 2].max()
    assert not np.any((np.abs(klt.vertices_mm[:, 0]) < 100) & (np.abs(klt.vertices_mm[:, 1]) < 100)
                      & (klt.vertices_mm[:, 2] > top - 20))


def test_studio_errors_name_file_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(STUDIO.read_text().replace("fps = 5.0", "fps = 5.0\nfsp = 3"))
    with pytest.raises(InputError, match=r"bad\.toml: cameras: unknown key\(s\) fsp"):
        load_studio(bad)
    bad.write_text(STUDIO.read_text().replace('model = "klt"', 'model = "crate"', 1))
    with pytest.raises(InputError, match=r"objects\[4\]\.model: 'crate'"):
        load_studio(bad)
    with pytest.raises(InputError, match="no size 'huge'"):
        load_studio(STUDIO).size("huge")
    bad.write_text(STUDIO.read_text().replace("intrinsics_tilt_deg = [25.0, 50.0]",
                                              "intrinsics_tilt_deg = [25.0, 80.0]"))
    with pytest.raises(InputError, match=r"bad\.toml: sizes\.demo\.intrinsics_tilt_deg: expected degrees within 0"):
        load_studio(bad)
    bad.write_text(STUDIO.read_text().replace("intrinsics_distance_mm = [1100.0, 2200.0]",
                                              "intrinsics_distance_mm = [2200.0, 1100.0]"))
    with pytest.raises(InputError, match=r"sizes\.demo\.intrinsics_distance_mm: expected \[lo, hi\]"):
        load_studio(bad)


def test_cli_reports_bad_input_without_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "multilog_bpy.cli", "synth", str(tmp_path / "none.toml"), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2 and "studio file not found" in r.stderr and "Traceback" not in r.stderr


def test_synth_core_does_not_import_bpy():
    code = ("import sys, multilog_bpy.synth, multilog_bpy.synth.studio, multilog_bpy.commands.synth; "
            "print('bpy' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "False"


def test_quick_size_is_the_demo_story_in_small(tmp_path):
    """Issue 14: the README's `make demo` size keeps what the demo shows (clocks for calibrate to estimate, none
    in session.toml, a hardware-triggered camera, the waved board walk, movers, the take's length) at 4 cameras
    and half resolution, the board waved harder and seen more often than at demo size (the drift is observable
    only so at half resolution: issue 14's measurements in the report of branch s6demo)."""
    spec = load_studio(STUDIO)
    q, demo = spec.size("quick"), spec.size("demo")
    assert len(q.cameras) == 4 and set(q.hardware_triggered) <= set(q.cameras) and q.hardware_triggered
    assert q.scale == 0.5 and q.intrinsics_views < demo.intrinsics_views and q.masked_frames == 0
    assert q.board_walk and q.mocap_capture_errors and q.take_s == demo.take_s
    assert (q.clock_origin_s, q.clock_spread_s, q.clock_drift_ppm) == \
        (demo.clock_origin_s, demo.clock_spread_s, demo.clock_drift_ppm)
    assert q.board_wobble_deg > demo.board_wobble_deg > 0 and q.snaps < demo.snaps
    assert spec.movers.people > 0

    class Planned(Exception):
        pass

    def no_render(scene, samples):
        raise Planned

    with pytest.raises(Planned):
        generate(spec, tmp_path / "quick", size="quick", seed=0, renderer_factory=no_render, progress=False)
    toml = (tmp_path / "quick" / "session.toml").read_text()
    assert toml.count("[[cameras]]") == 4 and "clock_offset_s" not in toml


def test_demo_close_ups_are_near_tilted_and_cover_the_image(tmp_path, monkeypatch):
    """The demo's intrinsics close-ups as a careful person takes them (issue 20): every one placed, the board
    at the size's close-up distance and always tilted within its range (a fronto-parallel view carries no
    focal length), fully in view, centres spread over all nine cells of a 3 x 3 image grid."""
    from multilog_bpy.synth.motion import board_view_quality

    spec = load_studio(STUDIO)
    sz = spec.size("demo")
    assert sz.intrinsics_tilt_deg[0] >= 20.0 and sz.intrinsics_distance_mm[1] <= 2500.0
    got = {}

    def spy(place, c, size, board, *args, **kw):
        got[c.name] = (c, board.sheet_mm, place(c, size, board, *args, **kw))
        return got[c.name][2]

    _plan_demo(tmp_path, monkeypatch, "_intrinsics_views", spy)
    assert len(got) == len(spec.cameras.names)
    for cam, sheet, poses in got.values():
        assert len(poses) == sz.intrinsics_views, cam.name
        cells = set()
        for T in poses:
            T_cm = np.linalg.inv(cam.T_mocap_cam) @ T
            centre = T_cm[:3, :3] @ np.array([sheet[0] / 2, sheet[1] / 2, 0.0]) + T_cm[:3, 3]
            tilt = np.degrees(np.arccos(abs(T_cm[:3, 2] @ centre) / np.linalg.norm(centre)))
            assert sz.intrinsics_tilt_deg[0] - 1e-6 <= tilt <= sz.intrinsics_tilt_deg[1] + 1e-6, (cam.name, tilt)
            assert sz.intrinsics_distance_mm[0] - 1e-6 <= np.linalg.norm(centre) <= sz.intrinsics_distance_mm[1] + 1e-6
            full, _, _ = board_view_quality(cam.camera, T_cm, sheet, 6.0)
            assert full, cam.name
            uv, _ = cam.camera.project_world(np.eye(4), centre[None])
            cells.add((int(3 * uv[0, 0] / cam.camera.width), int(3 * uv[0, 1] / cam.camera.height)))
        assert len(cells) == 9, (cam.name, sorted(cells))


def test_demo_close_ups_are_tracked_board_captures_before_the_walk(tmp_path, monkeypatch):
    """Issue 20: at demo size the close-ups are taken while the mocap records (``intrinsics_tracked``): no
    ``intrinsics/`` images; each close-up is a board capture of its own camera, in a slot of its own (a hold and
    a move) before the walk's first capture and within the take, the board held there at the close-up's pose."""
    got = {}

    def spy(plan, cams, intr_poses, poses, board, motion, tl, *args, **kw):
        got.update(cams=cams, intr=intr_poses, poses=poses, motion=motion)
        got["caps"] = plan(cams, intr_poses, poses, board, motion, tl, *args, **kw)
        return got["caps"]

    _plan_demo(tmp_path, monkeypatch, "_captures", spy)
    spec = load_studio(STUDIO)
    sz, b = spec.size("demo"), spec.board
    assert sz.intrinsics_tracked and all(not p for p in got["intr"].values())
    n_close = len(got["cams"]) * sz.intrinsics_views  # every close-up placed (the test above)
    assert len(got["poses"]) == n_close + sz.board_captures
    t = got["motion"].capture_t_s
    assert t[0] > 0.0 and np.allclose(np.diff(t[:n_close]), b.hold_s + b.move_s)
    assert t[n_close] - t[n_close - 1] >= b.hold_s + b.move_s - 1e-9
    for k in range(n_close):
        owner, T = got["poses"][k]
        cam = got["cams"][k // sz.intrinsics_views]
        assert owner == cam.name
        caps = [c for c in got["caps"][cam.name] if c.kind == "board" and c.index == k]
        assert len(caps) == 1 and caps[0].rel == f"board/board_{k:04d}.png", (cam.name, k)
        assert abs(caps[0].t_mocap_s - t[k]) < b.hold_s / 2
        held = got["motion"].T_at(np.array([t[k]]))[0][0]  # held still there, waved by the hand's wobble
        assert np.allclose(held[:3, 3], T[:3, 3]) and pose_error(held, T)[1] <= 3 ** 0.5 * sz.board_wobble_deg, k
    assert not any(c.kind == "intrinsics" for cs in got["caps"].values() for c in cs)
