"""A session camera's evidence: its frames' edges and foreground against a background built from them.

:func:`build_camera_evidence` reads a camera's recording frames (``kind == 'frames'`` in its
timestamps.csv; a frame at a mocap glitch of an object's body, ``mocap.glitches.without_glitches``, is
left out), places every tracked object at its mocap pose at ``t_cam_s + clock_offset_s`` through the
given calibration, and builds:

* the cover mask of each frame: the union of the objects' silhouettes, dilated by ``margin_px`` (room for
  the calibration's and the clock's error), and from these the :class:`~.background.BackgroundModel`;
* per frame (:class:`FrameEvidence`): the photo's edges (:func:`~.edges.image_edges`), its foreground
  against the background (:func:`~.background.foreground`) and that foreground's boundary as an
  :class:`~.edges.EdgeMap` (boundaries touching unknown background left out).

Objects: :class:`SceneObject` holds what every consumer needs of a tracked object (its trajectory, its
mesh ready for silhouettes and for contours). Pure numpy/OpenCV, no bpy.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..calibration import Calibration
from ..errors import InputError
from ..imageio import ImageError, read_camera_image
from ..mesh import Mesh, read_ply
from ..mocap.sync import exact_instants_s, export_frame_times_s, records_t_mocap_s
from ..session import ImageRecord, Session
from ..transforms import invert_T
from ..tuning.objective import fill_enclosed_holes
from ..tuning.silhouette import (
    Projector,
    Rect,
    SilhouetteMesh,
    prepare_mesh,
    project_triangles,
    rasterize_triangles,
    triangles_bbox,
)
from .background import BackgroundModel, build_background, foreground
from .contours import ContourMesh
from .edges import EdgeMap, image_edges, mask_edges
from .object_edges import ObjectEdgeOptions, object_edges

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class SceneObject:
    """A tracked object as the evidence code sees it.

    Attributes:
        name: session object name.
        mesh: its silhouette mesh (model frame, mm; subdivided for the camera's distortion).
        contour: its :class:`~.contours.ContourMesh`.
        track: its body's trajectory (``sample(t_mocap_s, max_gap_s)``).
        T_marker_model: (4, 4) float64 mm, model frame -> body marker frame.
    """

    name: str
    mesh: SilhouetteMesh
    contour: ContourMesh
    track: object
    T_marker_model: np.ndarray = field(default_factory=lambda: np.eye(4))

    def poses(self, t_mocap_s: np.ndarray, max_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``T_mocap_obj (M, 4, 4)`` mm (NaN where invalid) and ``valid (M,) bool`` at ``t_mocap_s (M,)``."""
        s = self.track.sample(np.asarray(t_mocap_s, dtype=np.float64), max_gap_s=max_gap_s)  # type: ignore[attr-defined]
        return np.asarray(s.T_mocap_marker) @ self.T_marker_model, np.asarray(s.valid, dtype=bool)


@dataclass(frozen=True, eq=False)
class FrameEvidence:
    """One recording frame's evidence.

    Attributes:
        record: the frame's :class:`~multilog_bpy.session.ImageRecord` (path, ``t_cam_s``).
        edges: the photo's edges.
        fg: (H, W) bool, foreground against the background (False where unknown).
        fg_valid: (H, W) bool, where the background is known.
        image: (H, W, 3) uint8 BGR, the frame, when kept (``keep_images``), else None.
    ``fg_edges``: the foreground's boundary (pairs inside ``fg_valid`` only), built on first use.
    """

    record: ImageRecord
    edges: EdgeMap
    fg: np.ndarray
    fg_valid: np.ndarray
    image: np.ndarray | None = None
    t_obs_s: float = float("nan")
    """The frame's instant as the tuning objectives take it: ``t_mocap_s - clock_offset_s`` by the clock model
    (``mocap.sync.records_t_mocap_s``: drift removed, a hardware-triggered frame's exact instant), so that the
    objects are posed at ``t_cam_s + clock_offset_s`` while the offset is tuned; NaN: ``record.t_cam_s``."""
    t_exact_s: float = float("nan")
    """A hardware-triggered frame's mocap instant (its ``mocap_frame``'s time): no tried clock offset moves it
    (``mocap.sync.tried_instants_s``); NaN for a frame on the camera's clock."""

    @functools.cached_property
    def fg_edges(self) -> EdgeMap:
        return mask_edges(self.fg, self.fg_valid)

    @property
    def t_cam_s(self) -> float:
        return float(self.t_obs_s) if np.isfinite(self.t_obs_s) else float(self.record.t_cam_s)


@dataclass(frozen=True, eq=False)
class CameraEvidence:
    """A camera's background and per-frame evidence (see module); ``objects``: name -> SceneObject,
    ``max_gap_s``: the session's mocap gap limit; ``dropped``: one line per unreadable frame."""

    camera: str
    background: BackgroundModel
    frames: tuple
    objects: dict
    max_gap_s: float
    dropped: tuple = ()

    def __len__(self) -> int:
        return len(self.frames)


def _closest_depth_mm(cc, traj, T_marker_model: np.ndarray, radius_mm: float, n: int = 200) -> float:
    """The closest (camera z, mm) the object comes to the camera over its track (``n`` samples), less its
    radius; at least 100 mm."""
    t = np.asarray(traj.t_mocap_s, dtype=np.float64)
    if not len(t):
        return 100.0
    s = traj.sample(t[np.linspace(0, len(t) - 1, min(n, len(t))).round().astype(np.int64)])
    T = np.asarray(s.T_mocap_marker)[np.asarray(s.valid, dtype=bool)] @ T_marker_model
    if not len(T):
        return 100.0
    z = (invert_T(cc.T_mocap_cam) @ T)[:, 2, 3]
    return max(float(z.min()) - radius_mm, 100.0)


def scene_objects(session: Session, calibration: Calibration, camera: str, trajectories: dict, *,
                  meshes: dict | None = None, max_edge_px: float = 100.0, dropped: list | None = None) -> dict:
    """name -> :class:`SceneObject` of every session object whose body the mocap has (others are dropped
    with a line in ``dropped``). ``meshes``: a cache mesh path -> Mesh shared between cameras. Meshes are
    subdivided for a distorted camera so that no edge spans more than ``max_edge_px`` where the object
    comes closest to it (:func:`~multilog_bpy.tuning.silhouette.prepare_mesh`)."""
    meshes = {} if meshes is None else meshes
    dropped = [] if dropped is None else dropped
    cc = calibration[camera]
    out = {}
    contours: dict = {}
    for obj in session.objects:
        traj = trajectories.get(obj.body)
        if traj is None:
            dropped.append(f"object {obj.name!r}: mocap has no body {obj.body!r}; left out of the evidence")
            continue
        key = str(obj.mesh)
        if key not in meshes:
            meshes[key] = read_ply(obj.mesh)
        mesh: Mesh = meshes[key]
        if key not in contours:
            contours[key] = ContourMesh.from_mesh(mesh)
        radius = float(np.linalg.norm(mesh.vertices_mm, axis=1).max()) if len(mesh.vertices_mm) else 0.0
        depth = _closest_depth_mm(cc, traj, obj.T_marker_model, radius)
        out[obj.name] = SceneObject(obj.name, prepare_mesh(mesh, cc.camera, min_depth_mm=depth,
                                                           max_edge_px=max_edge_px),
                                    contours[key], traj, obj.T_marker_model)
    return out


def paste_silhouette(canvas: np.ndarray, projector: Projector, mesh: SilhouetteMesh, T_cam_obj: np.ndarray,
                     *, scale: float = 1.0, fill_holes: bool = False) -> Rect | None:
    """OR the silhouette of ``mesh`` at ``T_cam_obj (4, 4)`` mm into ``canvas (h, w) bool``, rasterising
    only its box clipped to the canvas; returns that box (None: not in view).

    ``scale``: the canvas is the camera's image scaled by this factor (0.5: half size; image pixel
    centre ``u`` is at ``(u + 0.5) * scale - 0.5``), coarser and faster where a pixel or two does not
    matter. ``fill_holes``: fill the silhouette's enclosed holes (an annotator's outline)."""
    tri = project_triangles(projector, mesh, T_cam_obj)
    if scale != 1.0:
        tri = (tri + 0.5) * scale - 0.5
    bb = triangles_bbox(tri)
    if bb is None:
        return None
    H, W = canvas.shape
    x0, y0, x1, y1 = max(bb[0], 0), max(bb[1], 0), min(bb[2], W), min(bb[3], H)
    if x0 >= x1 or y0 >= y1:
        return None
    crop = rasterize_triangles(tri, (x0, y0, x1, y1))
    if fill_holes and crop.any():
        crop = fill_enclosed_holes(crop)
    canvas[y0:y1, x0:x1] |= crop
    return (x0, y0, x1, y1)


def scaled_shape(camera, scale: float) -> tuple[int, int]:
    """``(h, w)`` of the camera's image at ``scale`` (see :func:`paste_silhouette`)."""
    return (max(int(np.ceil(camera.height * scale)), 1), max(int(np.ceil(camera.width * scale)), 1))


COVER_SCALE = 0.25
"""Cover masks are rasterised at this scale (then dilated and enlarged): they are margins anyway."""


def cover_mask(camera_calibration, objects: dict, t_mocap_s: float, max_gap_s: float, margin_px: int,
               projector: Projector | None = None) -> np.ndarray:
    """``(H, W) bool``: the union of the objects' silhouettes at ``t_mocap_s`` through the camera at
    ``camera_calibration.T_mocap_cam``, dilated by ``margin_px`` (rasterised at :data:`COVER_SCALE` and
    dilated by one coarse pixel more: a slightly larger margin, never a smaller one)."""
    cc = camera_calibration
    cam = cc.camera
    projector = projector or Projector.for_camera(cam)
    T_cam_mocap = invert_T(cc.T_mocap_cam)
    small = np.zeros(scaled_shape(cam, COVER_SCALE), bool)
    for o in objects.values():
        T, ok = o.poses(np.array([t_mocap_s]), max_gap_s)
        if ok[0]:
            paste_silhouette(small, projector, o.mesh, T_cam_mocap @ T[0], scale=COVER_SCALE)
    r = int(np.ceil(margin_px * COVER_SCALE)) + 1  # + 1: the coarse pixel's own extent
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    small = cv2.dilate(small.astype(np.uint8), k)
    return cv2.resize(small, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST).astype(bool)


def frame_silhouettes(camera, T_mocap_cam: np.ndarray, objects: dict, t_mocap_s: float, max_gap_s: float,
                      projector: Projector | None = None) -> tuple[list, list]:
    """Each object's ``(H, W) bool`` silhouette at ``t_mocap_s`` through ``camera`` at ``T_mocap_cam`` and
    its distance (mm) from the camera (its origin's z), for the objects with a valid pose in view:
    ``(silhouettes, depths_mm)``."""
    projector = projector or Projector.for_camera(camera)
    T_cam_mocap = invert_T(T_mocap_cam)
    sils, depths = [], []
    for o in objects.values():
        T, ok = o.poses(np.array([t_mocap_s]), max_gap_s)
        if not ok[0]:
            continue
        T_cam_obj = T_cam_mocap @ T[0]
        canvas = np.zeros((camera.height, camera.width), bool)
        if paste_silhouette(canvas, projector, o.mesh, T_cam_obj) is not None:
            sils.append(canvas)
            depths.append(float(T_cam_obj[2, 3]))
    return sils, depths


def _without_glitch_frames(session: Session, recs: list, t_mocap_s: np.ndarray, objects: dict,
                           dropped: list) -> list:
    """``recs`` less the frames at a mocap glitch of an object's body (its track a
    ``mocap.glitches.GlitchFreeTrajectory``): the photo shows the body where the mocap does not say, so
    neither the background nor the edges of that frame are used (one line in ``dropped`` each)."""
    from ..mocap.glitches import glitch_reasons

    why: list = [None] * len(recs)
    for o in objects.values():
        for k, w in enumerate(glitch_reasons(list(getattr(o.track, "glitches", ())), t_mocap_s)):
            why[k] = why[k] or w
    for rec, w in zip(recs, why, strict=True):
        if w is not None:
            dropped.append(f"{session.root / rec.path}: {w}; frame left out of the evidence")
    return [r for r, w in zip(recs, why, strict=True) if w is None]


def build_camera_evidence(session: Session, calibration: Calibration, camera: str, trajectories: dict, *,
                          records: list | None = None, meshes: dict | None = None, margin_px: int = 12,
                          fg_threshold: float = 25.0, keep_images: bool = False,
                          objects: dict | None = None, edge_options: dict | None = None,
                          object_edge_options: ObjectEdgeOptions | None = None) -> CameraEvidence:
    """The :class:`CameraEvidence` of ``camera`` (see module).

    Args:
        records: the frames to use (default: every ``frames`` image of the camera).
        margin_px: dilation of the cover masks (px).
        fg_threshold: grey levels a channel must differ from the background by to be foreground.
        keep_images: keep each frame's image in its FrameEvidence.
        objects: name -> SceneObject (default: :func:`scene_objects`).
        edge_options: keyword arguments of :func:`~.edges.image_edges` (thresholds, blur, linear).
        object_edge_options: given, each frame's ``edges`` are its object edges
            (:func:`~.object_edges.object_edges`, near the objects' silhouettes at the calibration's pose;
            the plain edges elsewhere) instead of its plain edges.
    Unreadable frames are dropped with their reason (``dropped``); no readable frame raises InputError.
    """
    cc = calibration[camera]
    spec = session.camera(camera)
    dropped: list = []
    if objects is None:
        objects = scene_objects(session, calibration, camera, trajectories, meshes=meshes, dropped=dropped)
    recs = list(session.images(camera, "frames")) if records is None else list(records)
    frame_times = export_frame_times_s(trajectories)
    ts_path = session.camera_dir(camera) / "timestamps.csv"
    recs = _without_glitch_frames(session, recs, records_t_mocap_s(recs, cc, frame_times, ts_path), objects,
                                  dropped) if recs else recs
    images, used = [], []
    for rec in recs:
        try:
            img = read_camera_image(session.root / rec.path, spec.bayer)
        except ImageError as exc:
            dropped.append(f"{session.root / rec.path}: {exc.message}; frame left out of the evidence")
            continue
        if img.shape[:2] != (cc.camera.height, cc.camera.width):
            dropped.append(f"{session.root / rec.path}: {img.shape[1]}x{img.shape[0]} px, camera {camera!r} is "
                           f"{cc.camera.width}x{cc.camera.height}; frame left out of the evidence")
            continue
        images.append(img)
        used.append(rec)
    if not images:
        raise InputError(f"camera {camera!r}: no readable recording frame for image evidence",
                         session.camera_dir(camera))
    projector = Projector.for_camera(cc.camera)
    max_gap = session.mocap.max_gap_s
    # the clock model (drift, hardware-triggered frames), as annotate and the mask objective take it
    t_mocap = records_t_mocap_s(used, cc, frame_times, ts_path)
    covers = [cover_mask(cc, objects, float(t), max_gap, margin_px, projector) for t in t_mocap]
    bg = build_background(images, covers)
    frames = []
    exact = exact_instants_s(used, t_mocap)
    for rec, img, t, te in zip(used, images, t_mocap, exact, strict=True):
        fg, valid = foreground(img, bg, threshold=fg_threshold)
        edges = image_edges(img, **(edge_options or {}))
        if object_edge_options is not None:
            sils, depths = frame_silhouettes(cc.camera, cc.T_mocap_cam, objects, float(t), max_gap, projector)
            edges = object_edges(img, sils, depths, fallback=edges, options=object_edge_options)
        frames.append(FrameEvidence(rec, edges, fg, valid,
                                    img if keep_images else None, float(t) - cc.clock_offset_s, float(te)))
    for line in dropped:
        log.info("camera %s: %s", camera, line)
    return CameraEvidence(camera, bg, tuple(frames), objects, max_gap, tuple(dropped))
