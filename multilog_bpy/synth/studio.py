"""Generate a synthetic recording: a session folder exactly as a user's, plus ``truth/`` beside it.

:func:`generate` draws everything from one seed (deterministic), plans the take, renders and writes::

    OUT/session.toml                      the session (nominal board offset, not the truth)
    OUT/models/obj_XXXXXX.ply             procedural meshes (mm, origin at the bounding-box centre)
    OUT/mocap/take.csv                    Motive CSV export (noisy, with dropouts; Y-up by default)
    OUT/cameras/<cam>/timestamps.csv      image,t_cam_s (camera clock)
    OUT/cameras/<cam>/intrinsics/*.png    close-up board views before the take (no mocap)
    OUT/cameras/<cam>/board/*.png         tracked board captures (with the size's ``intrinsics_tracked``,
                                          the close-ups too, taken first, and no intrinsics/)
    OUT/cameras/<cam>/frames/*.jpg        recording frames (Cycles renders)
    OUT/masks/<cam>/<stem>__<obj>.png     hand-drawn masks for a few frames
    OUT/truth/calibration.json            true intrinsics, T_mocap_cam, clock offsets, T_marker_corner0
    OUT/truth/board_poses.json            [{"t_mocap_s", "T_mocap_marker"}] per board capture
    OUT/truth/image_poses.jsonl           one line per image: camera, image, t_mocap_s, T_mocap_obj, T_mocap_marker
    OUT/truth/studio.json                 seed, size, settings, and what was dropped

The take, on the mocap clock: the board phase (one hold per capture), then the recording (moving objects
start, snaps at the camera rate). Camera ``c`` takes the image of snap ``n`` at the true instant
``t_n + phase_c + jitter`` and stamps it ``t_cam_s = t_mocap_s - clock_offset_c``.

Rendering (the only bpy part) is injected: ``renderer_factory(RenderScene) -> renderer`` with
``render(job, mode) -> array`` and ``close()`` (``multilog_bpy.blender.synth_render.StudioRenderer``). Per
camera the static room is rendered once; each frame re-renders only the image regions around the moving
objects and their shadows (crop renders of the complete scene, pasted with a feathered seam).
"""

from __future__ import annotations

import logging
import shutil
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from ..calib.clock_sim import true_t_cam
from ..calibration import Calibration, CameraCalibration, write_calibration
from ..errors import InputError
from ..fileio import atomic_path, atomic_write_text, dumps_json, write_json
from ..geometry.boxes import merge_boxes
from ..mesh import Mesh, write_ply
from ..transforms import T_to_list, invert_T, make_T, transform_points
from .board import (
    BoardPrint,
    composite_board,
    make_board_print,
    sensor,
    sun_irradiance,
    undistortion_map,
)
from .board_path import board_path_poses  # issue 20
from .masks import hand_drawn_mask
from .meshes import MATERIALS, make_model
from .mocap_errors import board_hold_errors  # issue 20
from .motion import (
    RAMP_S,
    BoardMotion,
    ObjectPath,
    board_pose_facing,
    board_view_quality,
    footprint_radius_mm,
    marker_poses,
    mocap_samples,
    plan_paths,
)
from .movers import Mover, plan_movers
from .raster import RasterResult, rasterize_depth, rasterize_scene
from .rig import RigCamera, make_rig
from .scene import RenderItem, RenderScene, SynthJob, room_items
from .spec import SizeSpec, StudioSpec

log = logging.getLogger(__name__)

FRAME_SUFFIX = ".jpg"
JPEG_QUALITY = 93
CROP_MARGIN_PX = 10
FEATHER_PX = 5
GENERATED = ("cameras", "masks", "models", "mocap", "truth")
"""Sub-folders that ``generate`` writes (and clears when overwriting its own output)."""
REGION_INSET_MM = 1200.0
"""Objects keep this far from the walls (props stand there)."""


def _rng(seed: int, name: str) -> np.random.Generator:
    """An independent, reproducible random stream per purpose (changing one does not shift the others)."""
    return np.random.default_rng([int(seed), zlib.crc32(name.encode())])


@dataclass(frozen=True, eq=False)
class SynthObject:
    """A tracked instance of the generated session."""

    name: str
    object_class: str
    obj_id: int
    mesh: Mesh
    mesh_rel: str
    body: str
    T_marker_model: np.ndarray
    path: ObjectPath
    material: str
    pass_index: int

    @property
    def moving(self) -> bool:
        return self.path.kind != "static"


@dataclass(frozen=True)
class Capture:
    """One image to write: camera, kind, file path relative to the camera folder, true instant, and (board
    and intrinsics images) the board's marker pose."""

    camera: str
    kind: str
    rel: str
    t_mocap_s: float
    index: int
    T_mocap_marker: np.ndarray | None = None


@dataclass
class SynthResult:
    """What :func:`generate` wrote (counts per kind, dropped views with reasons)."""

    root: Path
    cameras: list[str]
    n_images: dict = field(default_factory=dict)
    n_masks: int = 0
    dropped: list[str] = field(default_factory=list)


# -- planning ---------------------------------------------------------------------------------------------------

def _marker_offset(mesh: Mesh, rng: np.random.Generator) -> np.ndarray:
    """``T_marker_model``: the rigid body's pivot sits on top of the object, a little off centre, turned."""
    lo, hi = mesh.bounds_mm
    t = np.array([rng.uniform(-0.2, 0.2) * (hi[0] - lo[0]), rng.uniform(-0.2, 0.2) * (hi[1] - lo[1]), hi[2] + 12.0])
    R = Rotation.from_euler("zyx", [rng.uniform(-180, 180), rng.uniform(-2, 2), rng.uniform(-2, 2)],
                            degrees=True).as_matrix()
    return invert_T(make_T(R, t))


def _nominal_offset(T_true: np.ndarray, err_mm: float, err_deg: float, rng: np.random.Generator) -> np.ndarray:
    """The user's belief: the true T_marker_corner0 off by ``err_mm`` and ``err_deg`` in random directions."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    dT = make_T(Rotation.from_rotvec(axis * np.radians(err_deg)).as_matrix(), d * err_mm)
    return T_true @ dT


def _obstacle_boxes(objects: list[SynthObject], props: list[RenderItem], t_rest: float = 0.0) -> list:
    """(T_world_box, lo, hi) of every object (at rest) and prop: model-frame bounding boxes, for keeping
    the board out of them."""
    out = [(o.path.T_at(np.array([t_rest]))[0], *o.mesh.bounds_mm) for o in objects]
    return out + [(p.T_world_obj, *p.mesh.bounds_mm) for p in props]


def _sheet_clear(T_mocap_marker: np.ndarray, sheet_mm: tuple, boxes: list, margin_mm: float = 80.0) -> bool:
    """True when no point of the sheet (a 9 x 12 grid) lies inside any obstacle box (grown by margin)."""
    u, v = np.meshgrid(np.linspace(0, sheet_mm[0], 9), np.linspace(0, sheet_mm[1], 12))
    pts = transform_points(T_mocap_marker, np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], -1))
    for T, lo, hi in boxes:
        q = (pts - T[:3, 3]) @ T[:3, :3]
        if np.any(np.all((q >= lo - margin_mm) & (q <= hi + margin_mm), axis=1)):
            return False
    return True


def _sheet_visible(cam_pos_mm: np.ndarray, T_mocap_marker: np.ndarray, sheet_mm: tuple, boxes: list) -> bool:
    """True when the lines of sight from the camera centre to a 5 x 7 grid of sheet points miss every
    obstacle box (slab test in each box's frame)."""
    u, v = np.meshgrid(np.linspace(0, sheet_mm[0], 5), np.linspace(0, sheet_mm[1], 7))
    pts = transform_points(T_mocap_marker, np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], -1))
    for T, lo, hi in boxes:
        o = (np.asarray(cam_pos_mm, float) - T[:3, 3]) @ T[:3, :3]
        d = (pts - T[:3, 3]) @ T[:3, :3] - o
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - o) / d, (hi - o) / d
        t1 = np.where(np.isnan(t1), -np.inf, t1)
        t2 = np.where(np.isnan(t2), np.inf, t2)
        tmin = np.minimum(t1, t2).max(axis=1)
        tmax = np.maximum(t1, t2).min(axis=1)
        if np.any((tmax >= np.maximum(tmin, 0.0)) & (tmin < 0.999)):
            return False
    return True


DETECT_MAX_ANGLE_DEG = 45.0
"""A board view counts as detectable when it faces the camera within this angle ..."""
DETECT_MIN_PX = 80.0
"""... its sheet's shorter side spans at least this many pixels (squares >= ~11 px), it lies fully in the
image and no obstacle hides it."""


def _sheet_corners_px(camera, T_cam_marker: np.ndarray, sheet_mm: tuple) -> np.ndarray:
    """The sheet's four corners (4, 2) px (marker-frame order (0,0), (w,0), (w,h), (0,h))."""
    w, h = sheet_mm
    pts = transform_points(T_cam_marker, np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], float))
    uv, _ = camera.project(pts)
    return uv


def board_detectable(cam: RigCamera, T_mocap_marker: np.ndarray, sheet_mm: tuple, boxes: list, *,
                     max_angle_deg: float = DETECT_MAX_ANGLE_DEG, min_px: float = DETECT_MIN_PX) -> bool:
    """True when a detector can be expected to find the board in ``cam``'s image: fully inside (12 px
    margin), its front facing the camera within ``max_angle_deg``, its sheet's sides spanning >= ``min_px``
    and unoccluded by the objects and props (``boxes``)."""
    T_cam_marker = invert_T(cam.T_mocap_cam) @ T_mocap_marker
    full, facing, _ = board_view_quality(cam.camera, T_cam_marker, sheet_mm, margin_px=12.0)
    if not full or facing < np.cos(np.radians(max_angle_deg)):
        return False
    uv = _sheet_corners_px(cam.camera, T_cam_marker, sheet_mm)
    sides = np.linalg.norm(uv - np.roll(uv, -1, axis=0), axis=1)
    if not np.all(np.isfinite(sides)) or sides.min() < min_px:
        return False
    return _sheet_visible(cam.T_mocap_cam[:3, 3], T_mocap_marker, sheet_mm, boxes)


def _board_poses(cams: list[RigCamera], board: BoardPrint, n: int, dist_mm: tuple, objects: list[SynthObject],
                 half_room: tuple, rng: np.random.Generator, *, boxes: list, uv_frac=(0.12, 0.88),
                 z_range=(500.0, 2200.0), t_rest: float = 0.0, tries: int = 3000,
                 candidates: int = 24, min_px: float = DETECT_MIN_PX) -> list[tuple[int, np.ndarray]]:
    """``n`` board poses planned like a person walking the board around in front of each camera (a list of
    (camera index, T_mocap_marker)).

    Each pose is shown to the camera with the fewest detectable views so far (:func:`board_detectable`),
    centred on the next cell of a 3 x 3 grid of its image and in the next third of ``dist_mm`` (so that
    its views spread over the image and over depth), facing it or a point between it and one of its two
    nearest neighbours. Of ``candidates`` valid poses the one detectable in the most cameras that still
    need views wins. The board stays inside the room, 0.5-2.2 m high, clear of objects (whoever holds it
    stands beside it) and out of every obstacle box. ``min_px``: see :func:`board_detectable` (scaled with
    the image size)."""
    out = []
    detectable = lambda c, T: board_detectable(c, T, sheet, boxes, min_px=min_px)  # noqa: E731
    obj_xy = [(o.path.xy_yaw(np.array([t_rest]))[0][0], footprint_radius_mm(o.mesh)) for o in objects]
    sheet = board.sheet_mm
    n_views = np.zeros(len(cams), int)       # detectable views per camera so far
    shown = np.zeros(len(cams), int)         # poses planned for each camera
    need = int(np.ceil(2.0 * n / max(len(cams), 1)))
    pos = np.array([c.T_mocap_cam[:3, 3] for c in cams])
    neighbours = [list(np.argsort(np.linalg.norm(pos - p, axis=1))[1:3]) for p in pos]
    cell_order = [4, 0, 8, 2, 6, 1, 7, 3, 5]  # centre, corners, edges
    lo, hi = dist_mm
    for k in range(n):
        ci = int(np.lexsort((shown, n_views))[0])
        cam = cams[ci]
        j = int(shown[ci])
        cell = cell_order[j % 9]
        gx, gy = cell % 3, cell // 3
        span = (uv_frac[1] - uv_frac[0]) / 3
        third = (j + j // 3) % 3
        d_lo, d_hi = lo + (hi - lo) * third / 3, lo + (hi - lo) * (third + 1) / 3
        best, best_score, n_valid = None, -1.0, 0
        for attempt in range(tries):
            relax = attempt >= tries // 2     # anywhere in the image and the distance range
            if relax:
                uv = [rng.uniform(*uv_frac) * cam.camera.width, rng.uniform(*uv_frac) * cam.camera.height]
                dist = rng.uniform(lo, hi)
            else:
                uv = [(uv_frac[0] + span * (gx + rng.uniform())) * cam.camera.width,
                      (uv_frac[0] + span * (gy + rng.uniform())) * cam.camera.height]
                dist = rng.uniform(d_lo, d_hi)
            mode = int(rng.integers(0, 1 + len(neighbours[ci])))
            face = None if mode == 0 else 0.5 * (cam.T_mocap_cam[:3, 3] + pos[neighbours[ci][mode - 1]])
            T = board_pose_facing(cam.camera, cam.T_mocap_cam, uv, dist, sheet, rng, face_from_mm=face,
                                  tilt_max_deg=25.0 if face is None else 12.0)
            corners = (np.array([[0, 0, 0, 1], [sheet[0], 0, 0, 1], [sheet[0], sheet[1], 0, 1], [0, sheet[1], 0, 1]])
                       @ T.T)[:, :3]
            centre = corners.mean(0)
            if not (z_range[0] <= centre[2] <= z_range[1] and corners[:, 2].min() > 80.0):
                continue
            if np.any(np.abs(corners[:, 0]) > half_room[0] - 400) or np.any(np.abs(corners[:, 1]) > half_room[1] - 400):
                continue
            if any(np.linalg.norm(centre[:2] - xy) < r + 350.0 for xy, r in obj_xy):
                continue
            if not _sheet_clear(T, sheet, boxes) or not detectable(cam, T):
                continue
            score = 0.0
            for i, c in enumerate(cams):
                if i == ci or detectable(c, T):
                    score += 1.0 + 2.0 * (n_views[i] < need)
            score += 0.01 * rng.uniform()
            if score > best_score:
                best, best_score = T, score
            n_valid += 1
            if n_valid >= candidates:
                break
        if best is None:
            raise InputError(f"could not place board pose {k} in front of camera {cam.name} within "
                             f"{lo:.0f}..{hi:.0f} mm; widen board_distance_mm")
        shown[ci] += 1
        for i, c in enumerate(cams):
            n_views[i] += bool(i == ci or detectable(c, best))
        out.append((ci, best))
    log.info("board poses: detectable views per camera %s",
             ", ".join(f"{c.name} {v}" for c, v in zip(cams, n_views, strict=True)))
    return out


# -- helpers for images -------------------------------------------------------------------------------------------

def _write_image(path: Path, rgb: np.ndarray) -> None:
    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if path.suffix.lower() in (".jpg", ".jpeg") else \
        [cv2.IMWRITE_PNG_COMPRESSION, 1]
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[..., ::-1]), params):
            raise InputError("cannot write image", path)


def _write_mask(path: Path, mask: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        cv2.imwrite(str(tmp), mask.astype(np.uint8) * 255)


def _bbox_px(camera, pts_cam: np.ndarray):
    """Pixel box (x0, y0, x1, y1) of points (N, 3) in front of the camera, clipped to the image (None if
    nothing is in view)."""
    pts = pts_cam[pts_cam[:, 2] > 50.0]
    if not len(pts):
        return None
    uv, _ = camera.project(pts)
    uv = uv[np.all(np.isfinite(uv), axis=1)]
    if not len(uv):
        return None
    x0, y0 = np.floor(uv.min(0)).astype(int) - CROP_MARGIN_PX
    x1, y1 = np.ceil(uv.max(0)).astype(int) + CROP_MARGIN_PX + 1
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, camera.width), min(y1, camera.height)
    if x0 >= x1 or y0 >= y1:
        return None
    return int(x0), int(y0), int(x1), int(y1)


def _paste(dst: np.ndarray, crop: np.ndarray, box: tuple) -> None:
    """Paste ``crop`` into ``dst`` at ``box``, blending the outer FEATHER_PX (except along the image border)."""
    x0, y0, x1, y1 = box
    h, w = y1 - y0, x1 - x0
    H, W = dst.shape[:2]
    wy = np.ones(h, np.float32)
    wx = np.ones(w, np.float32)
    ramp = (np.arange(FEATHER_PX, dtype=np.float32) + 1) / (FEATHER_PX + 1)
    if h > 2 * FEATHER_PX and w > 2 * FEATHER_PX:
        if y0 > 0:
            wy[:FEATHER_PX] = ramp
        if y1 < H:
            wy[-FEATHER_PX:] = ramp[::-1]
        if x0 > 0:
            wx[:FEATHER_PX] = ramp
        if x1 < W:
            wx[-FEATHER_PX:] = ramp[::-1]
    a = (wy[:, None] * wx[None, :])[..., None]
    dst[y0:y1, x0:x1] = dst[y0:y1, x0:x1] * (1 - a) + crop * a


def _shadow_points(pts_world: np.ndarray, sun_direction) -> np.ndarray:
    """Where points cast their shadow on the floor (z = 0) along the sun direction."""
    d = np.asarray(sun_direction, dtype=np.float64)
    d /= np.linalg.norm(d)
    if d[2] >= -1e-6:
        return pts_world
    s = pts_world[:, 2] / -d[2]
    return pts_world + s[:, None] * d


def _toml_T(T: np.ndarray) -> str:
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in T) + "]"


# -- the generator ------------------------------------------------------------------------------------------------

def generate(spec: StudioSpec, out_dir: str | Path, *, size: str = "tiny", seed: int = 0, no_noise: bool = False,
             renderer_factory: Callable[[RenderScene, int], object] | None = None, overwrite: bool = False,
             progress: bool = True) -> SynthResult:
    """Write a synthetic session (and its truth) for ``spec`` at ``size`` into ``out_dir``.

    Args:
        spec: the studio.
        out_dir: output folder (created; an existing session there needs ``overwrite``).
        size: one of the spec's sizes ('tiny', 'demo', 'full').
        seed: everything random derives from it (same seed, same output).
        no_noise: exact mocap (no noise, no dropouts) and exact clocks (zero offsets, phases and jitter).
        renderer_factory: ``(RenderScene, samples) -> renderer`` (see the module docstring); required.
        overwrite: allow writing over an existing session folder.
        progress: show progress bars.
    """
    if renderer_factory is None:
        raise InputError("generate() needs a renderer_factory (multilog_bpy.blender.synth_render.StudioRenderer)")
    out = Path(out_dir)
    _clear_output(out, overwrite)
    sz: SizeSpec = spec.size(size)
    rig_all = make_rig(spec.cameras, spec.room, _rng(seed, "rig"), scale=sz.scale, exact_clocks=no_noise)
    names = list(sz.cameras) or [c.name for c in rig_all]
    cams = _with_clocks([c for c in rig_all if c.name in names], spec, sz, _rng(seed, "clocks"), no_noise)
    result = SynthResult(root=out, cameras=[c.name for c in cams])
    half_room = (spec.room.size_mm[0] / 2, spec.room.size_mm[1] / 2)
    models: dict[int, Mesh] = {}
    for o in spec.objects:
        if o.obj_id not in models:
            models[o.obj_id] = make_model(o.model)
    board = make_board_print(spec.board, _rng(seed, "board_print"))
    tl = _timeline(spec, sz, len(names) * sz.intrinsics_views if sz.intrinsics_tracked else 0)
    objects = _place_objects(spec, models, tl, half_room, seed, result)
    items = room_items(spec.room, _rng(seed, "room"))
    props = [it for it in items if it.name.startswith("prop_")]
    boxes = _obstacle_boxes(objects, props)
    brng = _rng(seed, "board_poses")
    if sz.board_walk:  # issue 20: carried along a walk (synth/board_path.py)
        poses = board_path_poses(cams, board.sheet_mm, sz.board_captures, half_room, brng,
                                 clear=lambda T: _sheet_clear(T, board.sheet_mm, boxes),
                                 detectable=lambda c, T: board_detectable(c, T, board.sheet_mm, boxes,
                                                                          min_px=DETECT_MIN_PX * sz.scale))
    else:
        poses = _board_poses(cams, board, sz.board_captures, sz.board_distance_mm, objects, half_room, brng,
                             boxes=boxes, min_px=DETECT_MIN_PX * sz.scale)
    intr_rng = _rng(seed, "intrinsics_poses")
    intr_poses = {c.name: _intrinsics_views(c, sz, board, boxes, intr_rng, result) for c in cams}
    if sz.intrinsics_tracked:  # issue 20: the close-ups while the mocap records, before the walk: board captures
        close = [(c.name, T) for c in cams for T in intr_poses[c.name]]
        poses = close + list(poses)
        tl = replace(tl, capture_t=np.r_[tl.closeup_t[:len(close)], tl.capture_t])
        intr_poses = {c.name: [] for c in cams}
    board_motion = BoardMotion(capture_t_s=tl.capture_t, T_mocap_marker=np.stack([T for _, T in poses]),
                               hold_s=spec.board.hold_s, move_s=spec.board.move_s,
                               wobble_deg=sz.board_wobble_deg, wobble_seed=int(seed))
    caps = _captures(cams, intr_poses, poses, board, board_motion, tl, 0.0 if no_noise else spec.cameras.jitter_s,
                     _rng(seed, "jitter"), spec.mocap.rate_hz)

    # -- static files: models, session.toml, mocap -------------------------------------------------------------
    out.mkdir(parents=True, exist_ok=True)
    for oid, mesh in sorted(models.items()):
        write_ply(out / f"models/obj_{oid:06d}.ply", mesh)
    movers = _place_movers(spec, sz, objects, props, cams, half_room, tl, seed, result)
    for m in movers:
        write_ply(out / f"truth/movers/{m.name}.ply", m.mesh)
    T_nominal = _nominal_offset(board.T_marker_corner0, spec.board.nominal_error_mm, spec.board.nominal_error_deg,
                                _rng(seed, "nominal"))
    _write_session_toml(out, spec, cams, objects, T_nominal, None if _has_clocks(sz) else 0.0)
    _write_mocap(out, spec, objects, board_motion, tl.t_end, seed, no_noise,
                 capture_errors=sz.mocap_capture_errors)  # issue 20

    items += [RenderItem(o.name, o.mesh, o.material, o.pass_index, None) for o in objects]
    items += [RenderItem(m.name, m.mesh, m.material, 0, None) for m in movers]
    renderer = renderer_factory(RenderScene(light=spec.light, items=tuple(items)), sz.samples)
    shoot = _Shoot(out, spec, sz, objects, props, board, renderer, seed, result, tl.snap_t, movers)
    truth_lines = _render_images(shoot, cams, caps, progress)
    _write_truth(out, spec, cams, board, board_motion, tl, T_nominal, objects, result, truth_lines,
                 size=size, seed=seed, no_noise=no_noise, movers=movers)
    for msg in result.dropped:
        log.info("dropped: %s", msg)
    return result


def _clear_output(out: Path, overwrite: bool) -> None:
    """Refuse an existing session unless ``overwrite`` (and it was written by us); remove its images."""
    if not (out / "session.toml").exists():
        return
    if not overwrite:
        raise InputError("a session already exists here (use --force to overwrite)", out)
    if not (out / "truth/studio.json").is_file():
        raise InputError("refusing to overwrite a session that multilog synth did not write", out)
    for sub in GENERATED:                # a smaller run must not leave images of a bigger one behind
        if (out / sub).is_dir():
            shutil.rmtree(out / sub)


@dataclass(frozen=True)
class _Timeline:
    """The take's instants (mocap clock, s): board captures, end of the board part, start of the recording,
    the snaps and the end of the take; ``closeup_t``: the slots of tracked close-ups before the walk (empty
    unless the size's ``intrinsics_tracked``)."""

    capture_t: np.ndarray
    board_end: float
    t_rec0: float
    snap_t: np.ndarray
    t_end: float
    closeup_t: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _timeline(spec: StudioSpec, sz: SizeSpec, n_closeups: int = 0) -> _Timeline:
    """The walk's captures spread over the size's ``take_s`` (at least a hold and a move apart), after
    ``n_closeups`` close-up slots a hold and a move apart (the take that much longer)."""
    b = spec.board
    t_first = 1.0 + b.move_s
    closeup_t = t_first + np.arange(n_closeups) * (b.hold_s + b.move_s) + b.hold_s / 2
    tail = 2.5 + RAMP_S + sz.snaps / spec.cameras.fps  # from the last capture to the take's end (below)
    step = max(b.hold_s + b.move_s, (sz.take_s - t_first - tail) / max(1, sz.board_captures - 1))  # issue 13
    capture_t = t_first + n_closeups * (b.hold_s + b.move_s) + np.arange(sz.board_captures) * step + b.hold_s / 2
    board_end = float(capture_t[-1] + b.hold_s / 2 + 0.5)
    t_rec0 = board_end + 1.0
    snap_t = t_rec0 + RAMP_S + 0.5 + np.arange(sz.snaps) / spec.cameras.fps
    return _Timeline(capture_t, board_end, t_rec0, snap_t, float(snap_t[-1] + 1.0), closeup_t)


def _place_objects(spec: StudioSpec, models: dict, tl: _Timeline, half_room, seed: int,
                   result: SynthResult) -> list[SynthObject]:
    """The tracked objects with their paths over the recording and their marker offsets."""
    hx, hy = half_room
    mrng = _rng(seed, "markers")
    paths = plan_paths([o.motion for o in spec.objects], [models[o.obj_id] for o in spec.objects],
                       [o.max_speed_mm_s for o in spec.objects], (hx - REGION_INSET_MM, hy - REGION_INSET_MM),
                       tl.t_rec0, tl.t_end, _rng(seed, "paths"))
    objects = []
    for i, (o, p) in enumerate(zip(spec.objects, paths, strict=True)):
        if p.kind != o.motion:
            result.dropped.append(f"object {o.name}: no room for a {o.motion} path, it stands still")
        objects.append(SynthObject(name=o.name, object_class=o.object_class, obj_id=o.obj_id, mesh=models[o.obj_id],
                                   mesh_rel=f"models/obj_{o.obj_id:06d}.ply", body=o.name,
                                   T_marker_model=_marker_offset(models[o.obj_id], mrng), path=p,
                                   material=MATERIALS[o.model], pass_index=i + 1))
    return objects


def _place_movers(spec: StudioSpec, sz: SizeSpec, objects: list[SynthObject], props: list[RenderItem],
                  cams: list[RigCamera], half_room, tl: _Timeline, seed: int, result: SynthResult) -> list[Mover]:
    """The untracked movers (:mod:`.movers`), each crossing a line of sight in the middle of the recording;
    ``sz.people`` (when >= 0) replaces ``[movers] people``."""
    span = float(tl.snap_t[-1] - tl.snap_t[0])
    window = (float(tl.snap_t[0]) + 0.2 * span, float(tl.snap_t[-1]) - 0.2 * span)
    mspec = spec.movers if sz.people < 0 else replace(spec.movers, people=sz.people)
    movers, dropped = plan_movers(mspec, objects, props, cams, half_room,
                                  np.arange(tl.t_rec0, tl.t_end + 0.1, 0.1), window, _rng(seed, "movers"))
    result.dropped += dropped
    return movers


def _intrinsics_view(c: RigCamera, board: BoardPrint, boxes, frac, rng: np.random.Generator, sz: SizeSpec,
                     tries: int = 3000) -> np.ndarray | None:
    """A board pose ``T_mocap_marker`` whose centre falls in the image fraction ``frac`` ((x0, x1), (y0, y1))
    of camera ``c`` at the size's close-up distance and tilt, fully in view, facing it, clear of obstacles and
    visible; None after ``tries``."""
    sheet = board.sheet_mm
    corners = np.array([[0, 0, 0], [sheet[0], 0, 0], [0, sheet[1], 0], list(sheet) + [0]])
    for _ in range(tries):
        uv = [rng.uniform(*frac[0]) * c.camera.width, rng.uniform(*frac[1]) * c.camera.height]
        dist = rng.uniform(*sz.intrinsics_distance_mm)
        T = board_pose_facing(c.camera, c.T_mocap_cam, uv, dist, sheet, rng, tilt_min_deg=sz.intrinsics_tilt_deg[0],
                              tilt_max_deg=sz.intrinsics_tilt_deg[1])
        full, facing, _ = board_view_quality(c.camera, invert_T(c.T_mocap_cam) @ T, sheet, 6.0)
        corners_z = (T[:3, :3] @ corners.T).T[:, 2] + T[2, 3]
        if full and facing > 0.45 and corners_z.min() > 100 and _sheet_clear(T, sheet, boxes) \
                and _sheet_visible(c.T_mocap_cam[:3, 3], T, sheet, boxes):
            return T
    return None


def _intrinsics_views(c: RigCamera, sz: SizeSpec, board: BoardPrint, boxes, rng: np.random.Generator,
                      result: SynthResult) -> list[np.ndarray]:
    """``sz.intrinsics_views`` board poses for camera ``c``'s intrinsics images, their centres cycling over a
    3 x 3 grid of the image so that the corners get covered (views that cannot be placed are dropped, with a
    note)."""
    views = []
    for i in range(sz.intrinsics_views):
        gx, gy = i % 3, (i // 3) % 3
        frac = ((0.12 + 0.29 * gx, 0.12 + 0.29 * gx + 0.18), (0.12 + 0.29 * gy, 0.12 + 0.29 * gy + 0.18))
        T = _intrinsics_view(c, board, boxes, frac, rng, sz)
        if T is not None:
            views.append(T)
        else:
            result.dropped.append(f"{c.name}: intrinsics view {i} could not be placed")
    return views


def _captures(cams: list[RigCamera], intr_poses: dict, poses: list, board: BoardPrint, board_motion: BoardMotion,
              tl: _Timeline, jitter_s: float, jrng: np.random.Generator, rate_hz: float) -> dict[str, list[Capture]]:
    """Every image's true instant and content per camera: intrinsics views (before the take), board
    captures where the board faces the camera (where it is waved: its pose at the image's instant), and
    the snaps. A hardware-triggered camera's images fall on mocap frames (``_trigger``)."""
    caps: dict[str, list[Capture]] = {c.name: [] for c in cams}
    for c in cams:
        t0 = -60.0 - 3.0 * len(intr_poses[c.name])
        for i, T in enumerate(intr_poses[c.name]):
            caps[c.name].append(Capture(c.name, "intrinsics", f"intrinsics/intr_{i:04d}.png", t0 + 3.0 * i, i, T))
    for k, (_, T) in enumerate(poses):
        for c in cams:
            T_cam_marker = invert_T(c.T_mocap_cam) @ T
            _, facing, any_in = board_view_quality(c.camera, T_cam_marker, board.sheet_mm, 0.0)
            if not any_in or facing < 0.15:
                continue
            t = _trigger(float(tl.capture_t[k] + c.trigger_phase_s + jrng.normal(0.0, jitter_s)), c, rate_hz)
            T_at = board_motion.T_at(np.array([t]))[0][0] if board_motion.wobble_deg > 0 else T  # waved: at t
            caps[c.name].append(Capture(c.name, "board", f"board/board_{k:04d}.png", t, k, T_at))
    for n, tn in enumerate(tl.snap_t):
        for c in cams:
            t = _trigger(float(tn + c.trigger_phase_s + jrng.normal(0.0, jitter_s)), c, rate_hz)
            caps[c.name].append(Capture(c.name, "frames", f"frames/frame_{n:06d}{FRAME_SUFFIX}", t, n))
    return caps


def _render_images(shoot: "_Shoot", cams: list[RigCamera], caps: dict, progress: bool) -> list[dict]:
    """Render and write every camera's images; returns the truth lines (counts go into ``shoot.result``)."""
    truth_lines = []
    n_img = {"intrinsics": 0, "board": 0, "frames": 0}
    try:
        bar = tqdm(total=sum(len(v) for v in caps.values()), desc="synth images", unit="img", disable=not progress)
        for c in cams:
            n_img_c, lines, n_masks = _camera_images(shoot, c, caps[c.name], bar)
            for k, v in n_img_c.items():
                n_img[k] += v
            truth_lines += lines
            shoot.result.n_masks += n_masks
        bar.close()
    finally:
        close = getattr(shoot.renderer, "close", None)
        if close is not None:
            close()
    shoot.result.n_images = n_img
    return truth_lines


def _write_truth(out: Path, spec: StudioSpec, cams: list[RigCamera], board: BoardPrint, board_motion: BoardMotion,
                 tl: _Timeline, T_nominal: np.ndarray, objects: list[SynthObject], result: SynthResult,
                 truth_lines: list[dict], *, size: str, seed: int, no_noise: bool, movers: list[Mover]) -> None:
    """``truth/``: the true calibration, board poses, image poses and the studio's summary."""
    calib = Calibration(
        cameras={c.name: CameraCalibration(camera=c.camera, T_mocap_cam=c.T_mocap_cam, clock_offset_s=c.clock_offset_s,
                                           clock_drift_ppm=c.clock_drift_ppm, clock_ref_s=c.clock_ref_s,
                                           rms_px=0.0, n_views=0, extra={"trigger_phase_s": c.trigger_phase_s,
                                                  "hardware_triggered": c.hardware})
                 for c in cams},
        T_marker_corner0=board.T_marker_corner0,
        extra={"method": "synth truth", "session": spec.name, "seed": int(seed), "size": size})
    write_calibration(out / "truth/calibration.json", calib)
    write_json(out / "truth/board_poses.json",
               [{"t_mocap_s": float(t), "T_mocap_marker": T_to_list(T)}
                for t, T in zip(tl.capture_t, board_motion.T_mocap_marker, strict=True)])
    truth_lines.sort(key=lambda d: (d["camera"], d["image"]))
    atomic_write_text(out / "truth/image_poses.jsonl", "".join(dumps_json(d, indent=None) for d in truth_lines))
    write_json(out / "truth/studio.json", {
        "studio": spec.name, "size": size, "seed": int(seed), "no_noise": bool(no_noise),
        "cameras": result.cameras, "images": result.n_images, "masks": result.n_masks, "dropped": result.dropped,
        "board": {"T_marker_corner0_nominal": T_to_list(T_nominal), "capture_t_s": [float(t) for t in tl.capture_t],
                  "leaves_volume_s": board_motion.end_s, "markers_mm": board.markers_mm.tolist()},
        "take": {"t_end_s": tl.t_end, "recording_start_s": tl.t_rec0, "snap_t_s": [float(t) for t in tl.snap_t]},
        "objects": {o.name: {"motion": o.path.kind, "moving": o.moving, "T_marker_model": T_to_list(o.T_marker_model)}
                    for o in objects},
        "movers": {m.name: {"kind": m.kind, "target": m.target, "camera": m.camera, "t_cross_s": m.path.t_cross_s}
                   for m in movers}})


def _write_session_toml(out: Path, spec: StudioSpec, cams: list[RigCamera], objects: list[SynthObject],
                        T_nominal: np.ndarray, given_clock: float | None = 0.0) -> None:
    b = spec.board
    lines = ['format = "multilog-session/1"', f'name = "{spec.name}"', "",
             "[mocap]", f'files = ["{spec.mocap.file}"]', 'format = "motive"', f'up_axis = "{spec.mocap.up_axis}"',
             'units = "auto"', "max_gap_s = 0.05", "",
             "[board]", f'body = "{b.body}"', f"cols = {b.cols}", f"rows = {b.rows}", f"square_mm = {b.square_mm!r}",
             "# nominal offset of the first inner corner from the marker frame (as measured by hand)",
             f"T_marker_corner0 = {_toml_T(T_nominal)}", ""]
    for c in cams:
        # issue 13: with the size's clock options no clock is given (calibrate estimates it); without them the
        # nominal 0 (the rig's offsets are tens of ms) that calibrate keeps where the board cannot establish it
        lines += ["[[cameras]]", f'name = "{c.name}"'] + ([] if given_clock is None else [
            f"clock_offset_s = {given_clock}"]) + [""]
    for o in objects:
        lines += ["[[objects]]", f'name = "{o.name}"', f"obj_id = {o.obj_id}", f'class = "{o.object_class}"',
                  f'mesh = "{o.mesh_rel}"', f'body = "{o.body}"', f"T_marker_model = {_toml_T(o.T_marker_model)}", ""]
    atomic_write_text(out / "session.toml", "\n".join(lines))


def _has_clocks(sz: SizeSpec) -> bool:
    """The size sets camera clocks of its own (issue 13): session.toml then gives none."""
    return bool(sz.clock_origin_s or sz.clock_spread_s or sz.clock_drift_ppm)


def _with_clocks(cams: list[RigCamera], spec: StudioSpec, sz: SizeSpec, rng: np.random.Generator,
                 no_noise: bool) -> list[RigCamera]:
    """Issue 13: the size's camera clocks (origin, offsets of seconds, drift) and hardware-triggered cameras."""
    from dataclasses import replace as _replace

    out = []
    for c in cams:
        spread, ppm = rng.uniform(-1.0, 1.0, 2)
        if c.name in sz.hardware_triggered:
            out.append(_replace(c, clock_offset_s=0.0, trigger_phase_s=0.0, hardware=True))
        elif no_noise:
            out.append(c)
        else:
            out.append(_replace(c, clock_offset_s=c.clock_offset_s - sz.clock_origin_s + spread * sz.clock_spread_s,
                                clock_drift_ppm=float(ppm * sz.clock_drift_ppm), clock_ref_s=sz.clock_origin_s))
    return out


def _trigger(t_mocap_s: float, c: RigCamera, rate_hz: float) -> float:
    """A hardware-triggered camera's image falls on the mocap frame nearest to its nominal instant."""
    return float(round(t_mocap_s * rate_hz) / rate_hz) if c.hardware else t_mocap_s


def _write_mocap(out: Path, spec: StudioSpec, objects: list[SynthObject], board_motion: BoardMotion, t_end: float,
                 seed: int, no_noise: bool, capture_errors: bool = False) -> None:
    from ..mocap import Trajectory, write_motive_csv

    m = spec.mocap
    n = int(np.floor(t_end * m.rate_hz)) + 1
    t = np.arange(n) / m.rate_hz
    rng = _rng(seed, "mocap")
    kw = dict(noise_mm=0.0 if no_noise else m.noise_mm, noise_deg=0.0 if no_noise else m.noise_deg,
              dropouts_per_min=0.0 if no_noise else m.dropouts_per_min, dropout_s=m.dropout_s)
    trajs = {}
    lag = m.latency_s if capture_errors and not no_noise else 0.0  # issue 20: mocap latency
    T_b, in_vol = board_motion.T_at(t - lag)
    T, valid = mocap_samples(t, T_b, in_vol, rng, **kw)
    if capture_errors and not no_noise:  # issue 20: per-capture bias and outliers (synth/mocap_errors.py)
        T = board_hold_errors(t - lag, T, board_motion, spec.board, m, _rng(seed, "mocap_errors"))
    trajs[spec.board.body] = Trajectory(body=spec.board.body, t_mocap_s=t, T_mocap_marker=T, valid=valid)
    for o in objects:
        T_true = marker_poses(o.path.T_at(t - lag), o.T_marker_model)  # issue 20: latency
        T, valid = mocap_samples(t, T_true, np.ones(n, bool), rng, **kw)
        trajs[o.body] = Trajectory(body=o.body, t_mocap_s=t, T_mocap_marker=T, valid=valid)
    write_motive_csv(out / m.file, trajs, up_axis=m.up_axis, units=m.units, capture_rate_hz=m.rate_hz,
                     take_name=spec.name)


@dataclass(frozen=True, eq=False)
class _Shoot:
    """What every camera's images share: the output folder, studio, size, tracked objects, props, board
    print, the renderer, the seed, the result being filled and the snap instants."""

    out: Path
    spec: StudioSpec
    sz: SizeSpec
    objects: list[SynthObject]
    props: list[RenderItem]
    board: BoardPrint
    renderer: object
    seed: int
    result: SynthResult
    snap_t: np.ndarray
    movers: list[Mover] = field(default_factory=list)

    @property
    def moving(self) -> list[SynthObject]:
        return [o for o in self.objects if o.moving]


def _camera_images(shoot: _Shoot, c: RigCamera, caps: list[Capture], bar):
    """Render and write every image of camera ``c``; returns (counts per kind, truth lines, masks written)."""
    out, spec, sz, objects, props, board = shoot.out, shoot.spec, shoot.sz, shoot.objects, shoot.props, shoot.board
    renderer, seed, snap_t, moving = shoot.renderer, shoot.seed, shoot.snap_t, shoot.moving
    cam = c.camera
    T_cam_mocap = invert_T(c.T_mocap_cam)
    cdir = out / "cameras" / c.name
    lines, counts, n_masks = [], {"intrinsics": 0, "board": 0, "frames": 0}, 0
    moving_names = tuple(o.name for o in moving)
    mover_names = tuple(m.name for m in shoot.movers)   # issue 15: untracked, in the recording's frames only
    rest = {o.name: o.path.T_at(np.array([0.0]))[0] for o in objects}

    def poses_at(t: float) -> dict:
        return {o.name: (o.path.T_at(np.array([t]))[0] if o.moving else rest[o.name]) for o in objects} | \
            {m.name: m.path.T_at(np.array([t]))[0] for m in shoot.movers}

    def frame_image(poses: dict, key: str) -> np.ndarray:
        img = background.copy()
        boxes = []
        shown = [(o.name, o.mesh) for o in moving] + [(m.name, m.mesh) for m in shoot.movers if m.name in poses]
        for name, mesh in shown:
            v = transform_points(poses[name], mesh.vertices_mm)
            pts = np.concatenate([v, _shadow_points(v, spec.light.sun_direction)])
            boxes.append(_bbox_px(cam, transform_points(T_cam_mocap, pts)))
        hidden = tuple(n for n in mover_names if n not in poses)
        for k, box in enumerate(merge_boxes(boxes, touching=True)):
            crop = renderer.render(SynthJob(f"{c.name}/{key}/{k}", cam, c.T_mocap_cam, poses, hidden=hidden,
                                            region=box), "rgb")
            _paste(img, crop, box)
        return img

    # the static room (moving objects hidden), then the room at rest for board and intrinsics images
    background = renderer.render(SynthJob(f"{c.name}/static", cam, c.T_mocap_cam, rest,
                                          hidden=moving_names + mover_names), "rgb")
    at_rest = frame_image(rest, "rest")
    occluders = [(o.mesh, T_cam_mocap @ rest[o.name]) for o in objects] + \
                [(p.mesh, T_cam_mocap @ p.T_world_obj) for p in props]
    rest_depth = None
    props_rr = None
    und = None
    srng_base = zlib.crc32(c.name.encode())
    mask_frames = set(np.unique(np.linspace(0, len(snap_t) - 1, sz.masked_frames).round().astype(int)).tolist()) \
        if sz.masked_frames > 0 else set()
    for cap in sorted(caps, key=lambda q: (q.kind, q.index)):
        path = cdir / cap.rel
        srng = np.random.default_rng([seed, srng_base, {"intrinsics": 1, "board": 2, "frames": 3}[cap.kind], cap.index])
        T_mocap_marker = None
        if cap.kind in ("board", "intrinsics"):
            if und is None:
                und = undistortion_map(cam)
                rest_depth = np.full((cam.height, cam.width), np.inf)
                for mesh, T in occluders:
                    np.minimum(rest_depth, rasterize_depth(cam, mesh, T), out=rest_depth)
            T_mocap_marker = cap.T_mocap_marker
            T_cam_marker = T_cam_mocap @ T_mocap_marker
            board_depth = rasterize_depth(cam, _sheet_mesh(board), T_cam_marker, cull=False)
            occl = rest_depth < board_depth
            irr = sun_irradiance(-T_mocap_marker[:3, 2], spec.light)
            lin, cover = composite_board(at_rest, cam, und, board, T_cam_marker, irr, occluder_mask=occl)
            poses = rest
        else:
            poses = poses_at(cap.t_mocap_s)
            lin = frame_image(poses, cap.rel)
        rgb = sensor(lin, srng, blur_px=spec.cameras.blur_px * max(sz.scale, 0.5), vignetting=spec.cameras.vignetting,
                     noise_dn=spec.cameras.noise_dn)
        _write_image(path, rgb)
        counts[cap.kind] += 1
        lines.append({"camera": c.name, "image": f"cameras/{c.name}/{cap.rel}", "t_mocap_s": cap.t_mocap_s,
                      "T_mocap_obj": {o.name: T_to_list(poses[o.name]) for o in objects},
                      "T_mocap_marker": None if T_mocap_marker is None else T_to_list(T_mocap_marker)})
        if cap.kind == "frames":
            if props_rr is None:           # the props stand still: rasterised once per camera
                props_rr = rasterize_scene(cam, [p.mesh for p in props], [T_cam_mocap @ p.T_world_obj for p in props])
            rr = _visible_truth(out, cam, c.name, cap.rel, objects, props, props_rr, shoot.movers, poses,
                                T_cam_mocap, lines[-1])
            if cap.index in mask_frames:
                n_masks += _hand_masks(out, c.name, Path(cap.rel).stem, objects, rr, srng, sz,
                                       first_mover=len(objects) + len(props))
        bar.update(1)
    kind_order = {"intrinsics": 0, "board": 1, "frames": 2}
    stamps = ["image,t_cam_s,mocap_frame" if c.hardware else "image,t_cam_s"]
    for q in sorted(caps, key=lambda q: (kind_order[q.kind], q.t_mocap_s)):
        if c.hardware and q.kind != "intrinsics":  # on a mocap frame (``_trigger``): its number, exactly
            stamps.append(f"{q.rel},,{int(round(q.t_mocap_s * spec.mocap.rate_hz))}")
        else:  # the camera's own clock (a hardware-triggered camera's intrinsics images: the mocap's)
            t_cam = true_t_cam(q.t_mocap_s, c.clock_offset_s, c.clock_drift_ppm, c.clock_ref_s)
            stamps.append(f"{q.rel},{float(t_cam):.6f}" + ("," if c.hardware else ""))
    atomic_write_text(cdir / "timestamps.csv", "\n".join(stamps) + "\n")
    return counts, lines, n_masks


_SHEETS: dict = {}


def _sheet_mesh(board: BoardPrint) -> Mesh:
    """The board sheet as two triangles (marker frame), for depth tests."""
    key = board.sheet_mm
    if key not in _SHEETS:
        w, h = key
        _SHEETS[key] = Mesh(np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], float),
                            np.array([[0, 1, 2], [0, 2, 3]]))
    return _SHEETS[key]


VISIB_DIR = "truth/visib"
"""Per recording frame, ``<camera>/<frame stem>.png``: the true visible mask of every tracked instance."""


def _visible_truth(out: Path, cam, cam_name: str, rel: str, objects: list[SynthObject], props: list[RenderItem],
                   props_rr: RasterResult, movers: list[Mover], poses: dict, T_cam_mocap: np.ndarray, line: dict):
    """Rasterise one frame's tracked objects, props and movers (one z-buffer, the true lens); write the
    label image ``truth/visib/<cam>/<stem>.png`` (uint8: 1 + the object's index in the session, 0 where no
    tracked object is the front-most surface) and add ``"visib"`` to the frame's truth ``line``: per object
    ``px_amodal`` (its silhouette in the image), ``px_visib_tracked`` (what the other tracked objects leave),
    ``px_visib`` (what props and movers leave of that) and ``occluders`` (the untracked things in front of
    it). ``props_rr``: the props' raster (they stand still). Returns the raster (objects first, in session
    order, then props and movers)."""
    n = len(objects)
    tracked = rasterize_scene(cam, [o.mesh for o in objects], [T_cam_mocap @ poses[o.name] for o in objects])
    untracked = [p.name for p in props] + [m.name for m in movers]
    mv = rasterize_scene(cam, [m.mesh for m in movers], [T_cam_mocap @ poses[m.name] for m in movers])
    mv_front = mv.depth_mm < props_rr.depth_mm
    other = RasterResult(ids=np.where(mv_front, mv.ids + len(props), props_rr.ids).astype(np.int32),
                         depth_mm=np.minimum(mv.depth_mm, props_rr.depth_mm), masks=props_rr.masks + mv.masks)
    front = other.depth_mm < tracked.depth_mm
    rr = RasterResult(ids=np.where(front, other.ids + n, tracked.ids).astype(np.int32),
                      depth_mm=np.minimum(other.depth_mm, tracked.depth_mm), masks=tracked.masks + other.masks)
    tracked_ids = tracked.ids
    label = np.where((rr.ids >= 0) & (rr.ids < n), rr.ids + 1, 0).astype(np.uint8)
    stats = {}
    for i, o in enumerate(objects):
        amodal = int(rr.masks[i].sum())
        if amodal == 0:
            continue
        vis_t = tracked_ids == i
        covered = rr.ids[vis_t & (rr.ids >= n)]
        stats[o.name] = {"px_amodal": amodal, "px_visib_tracked": int(vis_t.sum()),
                         "px_visib": int((label == i + 1).sum()),
                         "occluders": sorted({untracked[j - n] for j in np.unique(covered)})}
    _write_mask_labels(out / VISIB_DIR / cam_name / f"{Path(rel).stem}.png", label)
    line["visib"] = {"mask": f"{VISIB_DIR}/{cam_name}/{Path(rel).stem}.png", "objects": stats}
    line["T_mocap_mover"] = {m.name: T_to_list(poses[m.name]) for m in movers}
    return rr


def _write_mask_labels(path: Path, label: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), label):
            raise InputError("cannot write image", path)


def _hand_masks(out: Path, cam_name: str, stem: str, objects: list[SynthObject], rr, rng: np.random.Generator,
                sz: SizeSpec, max_objects: int = 4, first_mover: int | None = None) -> int:
    """Masks of up to ``max_objects`` well-visible objects of one frame (``rr``: the frame's raster of
    objects, props and movers; :func:`_visible_truth`), spread over the image (the largest moving one
    first, then each time the candidate farthest from those already chosen); returns how many were
    written. Objects with a mover in front (``rr`` ids from ``first_mover`` on) are not masked: an
    annotator picks well visible ones, and the tuner compares the masks with tracked objects alone."""
    min_px = 400 * sz.scale ** 2
    cand = {}
    for i, o in enumerate(objects):
        vis = rr.ids == i
        amodal = rr.masks[i].sum()
        behind_mover = first_mover is not None and bool((rr.ids[rr.masks[i]] >= first_mover).any())
        if vis.sum() >= min_px and vis.sum() >= 0.6 * amodal and not behind_mover:
            ys, xs = np.nonzero(vis)
            cand[i] = (int(o.moving), int(vis.sum()), np.array([xs.mean(), ys.mean()]))
    chosen = []
    if cand:
        chosen.append(max(cand, key=lambda i: (cand[i][0], cand[i][1])))
    while cand and len(chosen) < min(max_objects, len(cand)):
        rest = [i for i in cand if i not in chosen]
        chosen.append(max(rest, key=lambda i: min(np.linalg.norm(cand[i][2] - cand[j][2]) for j in chosen)))
    for i in sorted(chosen):
        m = hand_drawn_mask(rr.ids == i, rng)
        _write_mask(out / "masks" / cam_name / f"{stem}__{objects[i].name}.png", m)
    return len(chosen)
