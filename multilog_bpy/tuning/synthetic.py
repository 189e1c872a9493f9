"""A synthetic tuning problem with known truth, for tests and benchmarks (no session folder needed).

One distorted 1296 x 1024 camera looks down at a floor on which three objects (a box, a pallet-like
non-convex block and a cube) drive and turn; their trajectories are sampled at 120 Hz as real
:class:`~multilog_bpy.mocap.trajectory.Trajectory` objects. Hand masks are drawn from the truth
independently of the tuning rasteriser (``cv2.fillConvexPoly`` of finely tessellated triangles projected by
``Camera.project``), then given ragged edges: the boundary is moved in and out by a smooth random field of
up to ``ragged_px`` pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera
from ..mesh import Mesh, box_mesh
from ..mocap.trajectory import Trajectory
from ..transforms import T_from_euler, invert_T, look_at, transform_points  # noqa: F401  (look_at: re-exported for callers)
from .objective import MaskObservation, TrackedObject
from .silhouette import prepare_mesh, subdivide


def merge_meshes(*meshes: Mesh) -> Mesh:
    """One mesh holding all triangles of ``meshes``."""
    vs, fs, base = [], [], 0
    for m in meshes:
        vs.append(m.vertices_mm)
        fs.append(m.faces + base)
        base += len(m.vertices_mm)
    return Mesh(np.concatenate(vs), np.concatenate(fs))


def pallet_mesh() -> Mesh:
    """A 1200 x 800 x 144 mm pallet-like mesh: a deck on three runners (non-convex), origin at its centre."""
    deck = box_mesh((1200, 800, 44), (0, 0, 50))
    runners = [box_mesh((1200, 145, 100), (0, y, -22)) for y in (-327.5, 0.0, 327.5)]
    return merge_meshes(deck, *runners)


@dataclass(frozen=True, eq=False)
class SyntheticProblem:
    """Truth and data of a synthetic tuning problem.

    Attributes:
        camera: intrinsics.
        T_mocap_cam: (4, 4) true camera pose (mm).
        clock_offset_s: true clock offset (s).
        objects: name -> TrackedObject (meshes prepared for ``camera``).
        meshes: name -> original Mesh.
        observations: ragged hand masks, one per object and image.
        true_masks: the exact silhouettes (full image bool) in the order of ``observations``.
    """

    camera: Camera
    T_mocap_cam: np.ndarray
    clock_offset_s: float
    objects: dict
    meshes: dict
    observations: tuple
    true_masks: tuple


def _reference_silhouette(camera: Camera, mesh: Mesh, T_cam_obj: np.ndarray, supersample: int = 8) -> np.ndarray:
    """Truth silhouette, independent of the tuning rasteriser: finely tessellated triangles projected by
    ``Camera.project`` (OpenCV), filled one by one with ``cv2.fillConvexPoly`` on a ``supersample``-times
    finer grid (OpenCV's fill includes the edges, about half a fine pixel of outward bias) and reduced
    by area: a pixel is set when at least half of it is covered."""
    return reference_coverage(camera, mesh, T_cam_obj, supersample) >= 0.5


def reference_coverage(camera: Camera, mesh: Mesh, T_cam_obj: np.ndarray, supersample: int = 8) -> np.ndarray:
    """``(H, W) float64`` in [0, 1]: the share of each pixel the mesh covers (the supersampled fill of
    :func:`_reference_silhouette`, before its threshold)."""
    v, f = subdivide(mesh.vertices_mm, mesh.faces, 60.0)
    p = transform_points(T_cam_obj, v)
    uv, _ = camera.project(p)
    W, H, S = camera.width, camera.height, supersample
    lo = np.clip(np.floor(uv.min(0)) - 2, 0, [W, H]).astype(int)
    hi = np.clip(np.ceil(uv.max(0)) + 3, 0, [W, H]).astype(int)
    out = np.zeros((H, W))
    if np.any(hi <= lo):
        return out
    # fine pixel (i, j) has its centre at coarse ((i + 0.5) / S - 0.5 + lo)
    fine = (uv - lo + 0.5) * S - 0.5
    img = np.zeros(((hi[1] - lo[1]) * S, (hi[0] - lo[0]) * S), np.uint8)
    for tri in fine[f]:
        cv2.fillConvexPoly(img, np.round(tri * 256).astype(np.int32), 1, lineType=cv2.LINE_8, shift=8)
    out[lo[1]:hi[1], lo[0]:hi[0]] = img.reshape(hi[1] - lo[1], S, hi[0] - lo[0], S).mean(axis=(1, 3))
    return out


def ragged(mask: np.ndarray, rng: np.random.Generator, ragged_px: float) -> np.ndarray:
    """``mask`` with its boundary moved in and out by a smooth random field of amplitude ``ragged_px``."""
    m = mask.astype(np.uint8)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, 5)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5)
    sdf = np.where(mask, inside - 0.5, 0.5 - outside)
    noise = cv2.GaussianBlur(rng.standard_normal(mask.shape).astype(np.float32), (0, 0), 4.0)
    noise *= ragged_px / max(float(np.abs(noise).max()), 1e-9)
    return sdf > noise


def make_problem(*, n_images: int = 8, ragged_px: float = 2.5, seed: int = 0, clock_offset_s: float = 0.1,
                 distorted: bool = True) -> SyntheticProblem:
    """Build a :class:`SyntheticProblem` (deterministic for a ``seed``)."""
    rng = np.random.default_rng(seed)
    K = np.array([[1050.0, 0.0, 652.3], [0.0, 1048.0, 507.9], [0.0, 0.0, 1.0]])
    dist = [-0.21, 0.09, 0.0007, -0.0004, -0.015] if distorted else []
    camera = Camera("cam0", 1296, 1024, K, dist)
    T_mocap_cam = look_at((600.0, -4200.0, 3300.0), (0.0, 200.0, 0.0))
    meshes = {"box": box_mesh((600, 400, 300)), "pallet": pallet_mesh(), "cube": box_mesh((300, 300, 300))}
    heights = {"box": 150.0, "pallet": 72.0, "cube": 150.0}
    starts = {"box": (-900.0, -300.0), "pallet": (300.0, 700.0), "cube": (800.0, -700.0)}
    vel = {"box": (250.0, 120.0), "pallet": (-180.0, -150.0), "cube": (-120.0, 260.0)}
    yaw_rate = {"box": 12.0, "pallet": -8.0, "cube": 25.0}
    t = np.arange(0.0, 12.0, 1.0 / 120.0)
    T_marker_model = {name: T_from_euler("xyz", [0, 0, 10.0 * i], [5.0 * i, -3.0, 20.0])
                      for i, name in enumerate(meshes)}
    tracks = {}
    for name in meshes:
        xy = np.asarray(starts[name]) + np.outer(t, vel[name])
        T_mocap_model = T_from_euler("xyz", np.stack([np.zeros_like(t), np.zeros_like(t), yaw_rate[name] * t], 1),
                                     np.concatenate([xy, np.full((len(t), 1), heights[name])], 1))
        T_mocap_marker = T_mocap_model @ invert_T(T_marker_model[name])
        tracks[name] = Trajectory(name, t, T_mocap_marker, np.ones(len(t), bool))
    depth = float(np.linalg.norm(T_mocap_cam[:3, 3])) * 0.6
    objects = {n: TrackedObject(n, prepare_mesh(meshes[n], camera, min_depth_mm=depth), tracks[n],
                                T_marker_model[n]) for n in meshes}
    T_cam_mocap = invert_T(T_mocap_cam)
    obs, truth = [], []
    for k in range(n_images):
        t_cam = 0.6 + k * (9.0 / max(n_images - 1, 1))
        for name in meshes:
            T_mocap_model = tracks[name].sample([t_cam + clock_offset_s]).T_mocap_marker[0] @ T_marker_model[name]
            true = _reference_silhouette(camera, meshes[name], T_cam_mocap @ T_mocap_model)
            if not true.any():
                continue
            obs.append(MaskObservation.from_mask(f"frames/{k:04d}.png", name, t_cam, ragged(true, rng, ragged_px)))
            truth.append(true)
    return SyntheticProblem(camera, T_mocap_cam, clock_offset_s, objects, meshes, tuple(obs), tuple(truth))


def reprojection_error_px(problem: SyntheticProblem, T_mocap_cam: np.ndarray, clock_offset_s: float,
                          *, annotation: bool = True) -> float:
    """Mean pixel distance between the object vertices as annotated with the tuned camera and as the true
    camera sees them, over every observation's object.

    ``annotation=True`` poses each object at ``t_cam + clock_offset_s`` (what an annotation made with the
    tuned calibration would use) and compares with the true pose at the true offset; ``False`` uses the
    true pose in both (camera pose error only).
    """
    errs = []
    for o in problem.observations:
        obj = problem.objects[o.object_name]
        v = problem.meshes[o.object_name].vertices_mm
        T_true = obj.track.sample([o.t_cam_s + problem.clock_offset_s]).T_mocap_marker[0] @ obj.T_marker_model
        off = clock_offset_s if annotation else problem.clock_offset_s
        T_est = obj.track.sample([o.t_cam_s + off]).T_mocap_marker[0] @ obj.T_marker_model
        uv_true, _ = problem.camera.project_world(invert_T(problem.T_mocap_cam) @ T_true, v)
        uv_est, _ = problem.camera.project_world(invert_T(T_mocap_cam) @ T_est, v)
        errs.append(np.linalg.norm(uv_est - uv_true, axis=1))
    return float(np.concatenate(errs).mean())


OBJECT_COLOURS_BGR = {"box": (60, 120, 200), "pallet": (90, 160, 210), "cube": (200, 110, 40)}


def floor_image(camera: Camera, seed: int = 0) -> np.ndarray:
    """A ``(H, W, 3) uint8`` room for :func:`render_photo`: mid grey with low-contrast smooth blotches and a
    few sharp dark lines (floor markings), deterministic for a ``seed``."""
    rng = np.random.default_rng(seed)
    H, W = camera.height, camera.width
    noise = cv2.GaussianBlur(rng.standard_normal((H, W)).astype(np.float32), (0, 0), 25.0)
    noise *= 12.0 / max(float(np.abs(noise).max()), 1e-9)
    img = np.clip(np.stack([np.full((H, W), 140.0, np.float32) + noise] * 3, -1), 0, 255).astype(np.uint8)
    for _ in range(4):
        p0 = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        p1 = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        cv2.line(img, p0, p1, (40, 170, 190), 6, cv2.LINE_AA)
    return img


def render_photo(problem: SyntheticProblem, t_cam_s: float, room: np.ndarray, *, noise_sd: float = 2.0,
                 seed: int = 0, occluder: tuple | None = None, colours: dict | None = None,
                 shadow_px: tuple | None = None, shadow_darkening: float = 0.55) -> np.ndarray:
    """A photo ``(H, W, 3) uint8`` BGR of the problem's objects at ``t_cam_s`` through the true camera over
    ``room``: each object a flat colour (:data:`OBJECT_COLOURS_BGR`) with its top a little brighter,
    area-sampled edges (:func:`reference_coverage`), far objects first, then Gaussian noise of
    ``noise_sd`` grey levels. ``occluder``: an untracked ``(x0, y0, x1, y1)`` grey block drawn over all.
    ``colours``: name -> BGR instead of those. ``shadow_px``: each object casts a shadow, its silhouette
    shifted by ``(dx, dy)`` px and blurred by 1 px, that darkens the room by ``shadow_darkening`` (a sun's
    shadow: a dark sliver beside one side of every object; colours unchanged)."""
    T_cam_mocap = invert_T(problem.T_mocap_cam)
    img = room.astype(np.float64)
    items = []
    for name, obj in problem.objects.items():
        s = obj.track.sample([t_cam_s + problem.clock_offset_s])
        if not s.valid[0]:
            continue
        T_cam_obj = T_cam_mocap @ s.T_mocap_marker[0] @ obj.T_marker_model
        items.append((float(T_cam_obj[2, 3]), name, T_cam_obj))
    covers = {name: reference_coverage(problem.camera, problem.meshes[name], T_cam_obj)[:, :, None]
              for _, name, T_cam_obj in items}
    if shadow_px is not None:
        shade = np.zeros(img.shape[:2], np.float32)
        shift = np.array([[1.0, 0.0, shadow_px[0]], [0.0, 1.0, shadow_px[1]]], np.float32)
        for c in covers.values():
            shade = np.maximum(shade, cv2.warpAffine(c[:, :, 0].astype(np.float32), shift, shade.shape[::-1]))
        img *= 1.0 - shadow_darkening * cv2.GaussianBlur(shade, (0, 0), 1.0)[:, :, None]
    palette = OBJECT_COLOURS_BGR if colours is None else {**OBJECT_COLOURS_BGR, **colours}
    for _, name, _ in sorted(items, key=lambda it: -it[0]):
        cover = covers[name]
        img = img * (1 - cover) + np.asarray(palette.get(name, (128, 60, 160)), float) * cover
    if occluder is not None:
        x0, y0, x1, y1 = occluder
        img[y0:y1, x0:x1] = (110, 110, 110)
    rng = np.random.default_rng(seed)
    img += rng.normal(0.0, noise_sd, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)
