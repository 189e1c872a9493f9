"""Headless annotation renderer: Cycles Object Index + Depth passes -> visible/amodal masks and depth.

The renderer takes plain data (``Camera``, ``RenderObject``, per-image ``T_cam_obj``) and returns
``multilog_bpy.dataset.types.ImageRender``; it never reads a Session. One ``Renderer`` owns the bpy
session of its process: it builds a private scene once (objects created once and moved, persistent data
on) and renders many images without leaking.

What to render is planned without bpy by :mod:`multilog_bpy.geometry.regions` (object boxes from the
convex hulls, the visible pass's regions, where an object can be hidden, the strips leaving the image, the
groups re-rendered together; tested in tests/test_geometry.py); this module executes the plans:

- The Blender world is the output camera's OpenCV frame: the camera sits at the origin
  (``T_world_blendercam = diag(1, -1, -1, 1)``) and each object is placed at its ``T_cam_obj``.
- The Blender camera frames the whole enlarged canvas (the same K with the principal point shifted by the
  canvas corner) and a region is rendered with ``use_border`` + ``use_crop_to_border``, so its pixel
  ``(i, j)`` is the full image's pixel ``(x0 + i, y0 + j)`` exactly and costs only the region's pixels; the
  camera changes only with the image's K (a border change is cheaper than a camera change:
  benchmarks/annotate_throughput.py). Regions beyond the canvas (raw images' far undistortion) get a
  *virtual camera* of their own (K shifted by the region's corner, resolution = the region's size): the same
  pixels.
- Visible masks come from the index pass (``pass_index = 1 + position in the object list``). An object's
  amodal mask is its visible mask plus what it shows alone over the plan's re-render rects: the box of the
  pixels where the visible pass shows one of its possible hiders, and the strips of its box that leave the
  image. This also gives the truncation-free ``px_count_all`` and ``bbox_obj``.
- Output: :meth:`Renderer.render_packed` builds the ImageRender from crops only (mask crops over the
  objects' boxes, depth crops = the rendered regions), never a full-size array; render workers send it.
- Depth: Cycles' Depth pass is planar (z along the optical axis), metres -> mm, 0 for background.
- Sampling: 1 sample, box filter of width 0.01 px, so every pixel is sampled at its centre: the result is
  deterministic and independent of the thread count, the region split and the worker split.
- Distortion: Blender renders pinhole. A camera with distortion coefficients is a *raw* output image: the
  regions are rendered with the pinhole camera of the same K and the index/depth are warped back onto the
  distorted image by nearest-neighbour lookup (``cv2.undistortPointsIter`` maps, as
  ``Camera.distort_maps``). For undistorted datasets pass the pinhole camera (``Camera.pinhole()``).
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
import tempfile
import weakref
from contextlib import contextmanager
from pathlib import Path
from typing import Mapping, Sequence

import bpy
import cv2
import numpy as np

from ..camera import Camera
from ..dataset.types import ImageRender, InstanceRender, MaskCrop, RenderObject
from ..errors import GeometryError, InputError
from ..geometry.boxes import EMPTY_BBOX, clip_box, mask_bbox
from ..geometry.hull import hull_vertices
from ..geometry.regions import (
    AmodalJob,
    RegionPlan,
    amodal_rects,
    canvas_box,
    group_disjoint,
    hider_window,
    plan_regions,
)
from ..transforms import CV_FROM_BLENDER_CAM, validate_T
from .camera import CLIP_START_M, set_camera_intrinsics, use_camera
from .exr import read_exr
from .mesh import create_mesh_object, set_object_pose
from .scene_reset import reset_scene

log = logging.getLogger(__name__)

CLIP_START_MM = CLIP_START_M * 1000.0
MIN_REGION_PX = 8
"""Smallest region side rendered (Blender wants a few pixels); larger regions are cut back after render."""
BACKGROUND_DEPTH_M = 1e9
"""Depth values at or above this (Cycles writes 1e10 for background) mean 'no surface'."""
RENDER_COST_PX = 8000
"""The fixed cost of one more render call (border change, Cycles session update, EXR write and read) in
rendered pixels (measured by benchmarks/annotate_throughput.py): used to choose between one union region and
several box regions (:func:`multilog_bpy.geometry.regions.plan_visible`)."""
_EMPTY = np.zeros((0, 0), bool)
_EMPTY.flags.writeable = False


@contextmanager
def _quiet_stdout(devnull_fd):
    if devnull_fd is None:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(devnull_fd, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _virtual_camera(pinhole: Camera, x0: int, y0: int, w: int, h: int) -> Camera:
    """The pinhole camera whose image is the region ``[x0, x0 + w) x [y0, y0 + h)`` of ``pinhole``'s."""
    K = np.array(pinhole.K)
    K[0, 2] -= x0
    K[1, 2] -= y0
    return Camera(name=pinhole.name, width=w, height=h, K=K)


class Renderer:
    """Renders annotations for many images in one bpy session.

    Args:
        objects: the instances that can appear (each created once in Blender).
        depth: return depth maps (the Depth pass is always rendered; this only skips assembling it).
        margin_px: pixels added around every analytic box (covers rounding; >= 1).
        canvas_factor: the enlarged canvas for amodal boxes spans ``[-(f-1)/2 W, (f+1)/2 W)`` horizontally
            (and likewise vertically); 3 as bop_toolkit.
        threads: Cycles threads (0 = all cores).
        work_dir: where the pass EXR is written (default: a fresh folder in /dev/shm or the temp dir).
        quiet: silence Blender's per-render "Saved: ..." lines on stdout (file descriptor 1 is pointed at
            /dev/null for the duration of each render call).
        reset: start from an empty factory file (a process of its own: CLI, workers). ``False`` keeps the
            current file (the add-on, an interactive session) and builds a separate scene
            ``multilog_render`` in it, removed again with its objects by :meth:`close`.

    By default the constructor resets the bpy session (factory settings, empty scene): the Renderer owns its
    process's Blender data. Use it as a context manager or call :meth:`close` to remove its work folder.
    """

    def __init__(self, objects: Sequence[RenderObject], *, depth: bool = True, margin_px: int = 2,
                 canvas_factor: float = 3.0, threads: int = 0, work_dir: str | Path | None = None,
                 quiet: bool = True, reset: bool = True):
        names = [o.name for o in objects]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise InputError(f"renderer: duplicate object name(s) {', '.join(dup)}")
        self.objects = tuple(objects)
        self.depth = bool(depth)
        self.margin_px = max(1, int(margin_px))
        self.canvas_factor = float(canvas_factor)
        self._index = {o.name: i + 1 for i, o in enumerate(self.objects)}
        self._obj_ids = {o.name: o.obj_id for o in self.objects}
        self._hulls = {o.name: hull_vertices(o.mesh.vertices_mm, min_points=9) for o in self.objects}
        self._own_dir = work_dir is None
        if work_dir is None:
            base = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
            work_dir = tempfile.mkdtemp(prefix="multilog_render_", dir=base)
        self.work_dir = Path(work_dir)
        self.work_dir.mkdir(parents=True, exist_ok=True)
        # removed at interpreter exit too, when a caller forgets close()
        self._finalizer = weakref.finalize(self, shutil.rmtree, str(self.work_dir), True) if self._own_dir \
            else None
        self._exr = self.work_dir / "passes.exr"
        self._map_cache: dict = {}
        self._devnull = os.open(os.devnull, os.O_WRONLY) if quiet else None
        self.n_renders = 0
        self.n_pixels = 0
        self.render_cost_px = RENDER_COST_PX
        self._reset = bool(reset)
        self._build_scene(int(threads))

    # -- scene --------------------------------------------------------------------------------------
    def _build_scene(self, threads: int) -> None:
        scene = reset_scene() if self._reset else bpy.data.scenes.new("multilog_render")
        self.scene = scene
        self._created: list = []  # (collection of bpy.data, datablock) removed by close() when not reset
        scene.world = None
        r = scene.render
        r.engine = "CYCLES"
        c = scene.cycles
        c.device = "CPU"
        c.samples = 1
        c.use_adaptive_sampling = False
        c.use_denoising = False
        c.max_bounces = 0
        c.diffuse_bounces = c.glossy_bounces = c.transmission_bounces = c.volume_bounces = 0
        c.transparent_max_bounces = 0
        c.pixel_filter_type = "BOX"
        c.filter_width = 0.01  # samples at the pixel centres
        c.seed = 0
        c.use_animated_seed = False
        r.use_persistent_data = True
        r.threads_mode = "FIXED" if threads > 0 else "AUTO"
        if threads > 0:
            r.threads = threads
        r.use_motion_blur = False
        r.use_border = False
        r.use_crop_to_border = False
        r.use_compositing = False
        r.use_sequencer = False
        r.film_transparent = True
        r.resolution_percentage = 100
        scene.view_settings.view_transform = "Standard"
        vl = scene.view_layers[0]
        vl.use_pass_combined = False
        vl.use_pass_z = True
        vl.use_pass_object_index = True
        im = r.image_settings
        im.media_type = "MULTI_LAYER_IMAGE"
        im.file_format = "OPEN_EXR_MULTILAYER"
        im.exr_codec = "NONE"
        im.color_depth = "32"
        im.use_exr_interleave = True  # single-part file: what exr.read_exr reads
        r.filepath = str(self._exr)
        r.use_file_extension = False

        # A material without a surface shader: the passes are written at the first hit, the shading
        # (which would double the render time) is skipped.
        mat = bpy.data.materials.new("multilog_passes_only")
        self._created.append((bpy.data.materials, mat))
        tree = getattr(mat, "node_tree", None)
        if tree is None:  # pragma: no cover - older API
            mat.use_nodes = True
            tree = mat.node_tree
        for node in list(tree.nodes):
            if node.type != "OUTPUT_MATERIAL":
                tree.nodes.remove(node)

        cam_data = bpy.data.cameras.new("multilog_render_cam")
        self.cam_obj = bpy.data.objects.new("multilog_render_cam", cam_data)
        self._created += [(bpy.data.objects, self.cam_obj), (bpy.data.cameras, cam_data)]
        scene.collection.objects.link(self.cam_obj)
        # world = OpenCV frame of the output camera
        import mathutils

        self.cam_obj.matrix_world = mathutils.Matrix(CV_FROM_BLENDER_CAM.tolist())
        scene.camera = self.cam_obj
        self._bobjs = {}
        for o in self.objects:
            b = create_mesh_object(o.name, o.mesh, collection=scene.collection, pass_index=self._index[o.name])
            self._created += [(bpy.data.objects, b), (bpy.data.meshes, b.data)]
            b.data.materials.clear()
            b.data.materials.append(mat)
            b.hide_render = True
            self._bobjs[o.name] = b
        self._shown: set[str] = set()
        self._frame_key = None
        self._pass_names = None

    def _show(self, names) -> None:
        names = set(names)
        for n in self._shown - names:
            self._bobjs[n].hide_render = True
        for n in names - self._shown:
            self._bobjs[n].hide_render = False
        self._shown = names

    # -- low level ----------------------------------------------------------------------------------
    def _set_frame(self, pinhole: Camera, frame) -> None:
        """Make the Blender camera render the region ``frame = (x0, y0, x1, y1)`` of ``pinhole``'s image
        (a virtual camera: K with the principal point shifted by the corner, resolution = the frame's size).
        Unchanged frames cost nothing; a change costs a camera update in Cycles."""
        key = (pinhole.K.tobytes(), pinhole.width, pinhole.height, tuple(frame))
        if key == self._frame_key:
            return
        x0, y0, x1, y1 = frame
        vcam = _virtual_camera(pinhole, x0, y0, x1 - x0, y1 - y0)
        set_camera_intrinsics(self.cam_obj, vcam)
        use_camera(self.scene, self.cam_obj, vcam)
        self._frame_key = key

    def _set_border(self, frame, box) -> None:
        """Render only ``box`` of the current ``frame`` (both (x0, y0, x1, y1) px, box inside frame):
        ``use_border`` + ``use_crop_to_border``. Blender truncates ``border * resolution`` to whole pixels,
        so the fractions are taken at pixel centres; rows count from the bottom in Blender."""
        r = self.scene.render
        fx0, fy0, fx1, fy1 = frame
        wf, hf = fx1 - fx0, fy1 - fy0
        x0, y0, x1, y1 = box[0] - fx0, box[1] - fy0, box[2] - fx0, box[3] - fy0
        full = (x0, y0, x1, y1) == (0, 0, wf, hf)
        if full:
            if r.use_border:
                r.use_border = False
            return
        r.use_border = True
        r.use_crop_to_border = True
        r.border_min_x, r.border_max_x = (x0 + 0.5) / wf, (x1 + 0.5) / wf
        r.border_min_y, r.border_max_y = (hf - y1 + 0.5) / hf, (hf - y0 + 0.5) / hf

    def _render_pinhole_region(self, pinhole: Camera, box) -> tuple[np.ndarray, np.ndarray]:
        """Render ``box = (x0, y0, x1, y1)`` (half open, pinhole px; may leave the image).

        Inside the enlarged canvas the camera frames the whole canvas and only the box is rendered
        (``use_border`` + ``use_crop_to_border``: changing the border is cheaper per call than
        changing the camera); a box beyond the canvas (raw images' far undistortion) gets a virtual camera
        of its own. Both give the same pixels (tests/test_render.py).

        Returns (index (h, w) int32 pass index, 0 = none; depth (h, w) float32 mm, 0 = none).
        """
        x0, y0, x1, y1 = box
        w, h = x1 - x0, y1 - y0
        rw, rh = max(w, MIN_REGION_PX), max(h, MIN_REGION_PX)
        region = (x0, y0, x0 + rw, y0 + rh)
        canvas = canvas_box(pinhole.width, pinhole.height, self.canvas_factor)
        frame = canvas if clip_box(region, canvas) == region else region
        self._set_frame(pinhole, frame)
        self._set_border(frame, region)
        with _quiet_stdout(self._devnull):
            bpy.ops.render.render(write_still=True, scene=self.scene.name)
        self.n_renders += 1
        self.n_pixels += rw * rh
        if self._pass_names is None:  # first render: find the passes' channel names, then read only those
            ch = read_exr(self._exr)
            idx_name = next((k for k in ch if k.endswith(".Object Index.X") or k.endswith(".IndexOB.X")), None)
            z_name = next((k for k in ch if k.endswith(".Depth.Z") or k == "Z"), None)
            if idx_name is None or z_name is None:  # pragma: no cover - Blender changed its names
                raise GeometryError(f"render passes missing in {self._exr}: got {sorted(ch)}")
            self._pass_names = (idx_name, z_name)
        idx_name, z_name = self._pass_names
        ch = read_exr(self._exr, channels=self._pass_names)
        idx = ch[idx_name]
        if idx.shape != (rh, rw):  # pragma: no cover
            raise GeometryError(f"rendered {idx.shape[::-1]} px, asked for {rw}x{rh}")
        index = np.rint(idx[:h, :w]).astype(np.int32)
        z = ch[z_name][:h, :w]
        depth = np.where(z < BACKGROUND_DEPTH_M, z * np.float32(1000.0), np.float32(0.0)).astype(np.float32)
        return index, depth

    def _raw_map(self, camera: Camera, box) -> tuple[np.ndarray, np.ndarray]:
        """For raw pixels of ``box`` (x0, y0, x1, y1), their positions in the pinhole image (float64)."""
        x0, y0, x1, y1 = box
        W, H = camera.width, camera.height
        if 0 <= x0 and 0 <= y0 and x1 <= W and y1 <= H:
            key = (camera.name, camera.width, camera.height, camera.K.tobytes(), camera.dist.tobytes())
            maps = self._map_cache.get(key)
            if maps is None:
                if len(self._map_cache) > 16:
                    self._map_cache.clear()
                maps = camera.distort_maps(camera.with_(dist=np.zeros(0)))
                self._map_cache[key] = maps
            return maps[0][y0:y1, x0:x1], maps[1][y0:y1, x0:x1]
        u, v = np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64))
        pts = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
        und = cv2.undistortPointsIter(pts, camera.K, camera.dist, None, camera.K,
                                      (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6))
        und = und.reshape(y1 - y0, x1 - x0, 2)
        return und[..., 0], und[..., 1]

    def _render_region(self, camera: Camera, box) -> tuple[np.ndarray, np.ndarray]:
        """Index and depth (h, w) for the output image's region ``box``; raw cameras are warped."""
        if camera.is_pinhole:
            return self._render_pinhole_region(camera, box)
        mx, my = self._raw_map(camera, box)
        ix, iy = np.rint(mx), np.rint(my)
        ok = np.isfinite(ix) & np.isfinite(iy)
        h, w = mx.shape
        index = np.zeros((h, w), np.int32)
        depth = np.zeros((h, w), np.float32)
        if not ok.any():
            return index, depth
        lim = 4 * max(camera.width, camera.height)  # undistortion far outside the image: give up there
        ok &= (np.abs(ix) < lim) & (np.abs(iy) < lim)
        px0, py0 = int(ix[ok].min()), int(iy[ok].min())
        px1, py1 = int(ix[ok].max()) + 1, int(iy[ok].max()) + 1
        pin_index, pin_depth = self._render_pinhole_region(camera.with_(dist=np.zeros(0)), (px0, py0, px1, py1))
        sx = (ix[ok] - px0).astype(np.intp)
        sy = (iy[ok] - py0).astype(np.intp)
        index[ok] = pin_index[sy, sx]
        depth[ok] = pin_depth[sy, sx]
        return index, depth

    # -- public -------------------------------------------------------------------------------------
    def render(self, camera: Camera, T_cam_obj: Mapping[str, np.ndarray]) -> ImageRender:
        """Render one image.

        Args:
            camera: the output image's camera; pinhole (undistorted images) or with distortion (raw images).
            T_cam_obj: object name -> (4, 4) float64 mm pose in the OpenCV camera frame; objects left out
                are not in the image. Unknown names raise InputError.
        Returns:
            ImageRender with one InstanceRender per posed object, in the order of the renderer's objects.
        """
        return self.render_packed(camera, T_cam_obj)

    def render_packed(self, camera: Camera, T_cam_obj: Mapping[str, np.ndarray]) -> ImageRender:
        """:meth:`render` holding crops only (mask crops over the objects' boxes, depth crops = the rendered
        regions; no full-size array is made): what the render workers send."""
        poses = self._poses(T_cam_obj)
        order = [o.name for o in self.objects if o.name in poses]
        for n in order:
            set_object_pose(self._bobjs[n], poses[n])
        plan = plan_regions(camera, self._hulls, poses, order, canvas_factor=self.canvas_factor,
                            margin_px=self.margin_px, near_mm=CLIP_START_MM, render_cost_px=self.render_cost_px)
        for n in order:
            if n not in plan.boxes:
                log.debug("%s: object %r is behind the camera or off the canvas: empty masks", camera.name, n)
        regions, home = self._render_visible(camera, plan)
        visible = {n: self._crop_of(regions, home, n, c) == self._index[n] for n, c in plan.in_image.items()}
        jobs, done = [], {}
        for n in order:
            job = self._amodal_job(plan, regions, home, n)
            if job is None:
                done[n] = self._instance(camera, n, poses[n], plan, visible, None)
            else:
                jobs.append(job)
        for group in group_disjoint(jobs, pinhole=camera.is_pinhole):
            self._show([job.name for job in group])
            for job in group:
                done[job.name] = self._instance(camera, job.name, poses[job.name], plan, visible,
                                                self._render_amodal(camera, job, visible.get(job.name)))
        depth = [(r.box[0], r.box[1], rd) for r, (_, rd) in regions] if self.depth else None
        return ImageRender(camera=camera.name, width=camera.width, height=camera.height, depth_mm=depth,
                           instances=tuple(done[n] for n in order))

    def _poses(self, T_cam_obj: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        poses = {}
        for name, T in T_cam_obj.items():
            if name not in self._index:
                raise InputError(f"renderer: unknown object {name!r} (known: {', '.join(self._index)})")
            poses[name] = validate_T(T, what=f"T_cam_obj of {name!r}")
        return poses

    def _render_visible(self, camera: Camera, plan: RegionPlan) -> tuple[list, dict]:
        """Render the plan's visible regions with every posed object: ``[(Region, (index, depth))]`` and
        ``home``: name -> the position of the region that holds all of name's box."""
        regions, home = [], {}
        if plan.visible:
            self._show(plan.order)
        for i, region in enumerate(plan.visible):
            regions.append((region, self._render_region(camera, region.box)))
            for n in region.owners:
                home[n] = i
        return regions, home

    @staticmethod
    def _crop_of(regions: list, home: dict, name: str, box) -> np.ndarray:
        """The visible pass's index over ``box`` (inside the region that holds ``name``'s box)."""
        region, (ri, _) = regions[home[name]]
        rb = region.box
        return ri[box[1] - rb[1]:box[3] - rb[1], box[0] - rb[0]:box[2] - rb[0]]

    def _amodal_job(self, plan: RegionPlan, regions: list, home: dict, n: str) -> AmodalJob | None:
        """What ``n`` needs re-rendered alone (None: its amodal mask is its visible mask, or it has no box)."""
        if n not in plan.boxes:
            return None
        window, hiders = hider_window(plan, n, self.margin_px)
        hidden_px = None
        if window is not None:
            # n can only be hidden where the visible pass shows one of its hiders: the box of those pixels
            # is all that needs the re-render (background there means n is absent, n means visible)
            sub = self._crop_of(regions, home, n, window)
            x, y, w, h = mask_bbox(np.isin(sub, [self._index[j] for j in hiders]), window[0], window[1])
            if w > 0:
                hidden_px = (x, y, x + w, y + h)
        rects = amodal_rects(plan, n, hidden_px)
        # (an object off the image always has canvas strips, so it has a visible crop when rects is empty)
        return AmodalJob(n, plan.boxes[n], plan.in_image.get(n), rects) if rects else None

    def _render_amodal(self, camera: Camera, job: AmodalJob, visib) -> np.ndarray:
        """The amodal mask over ``job.box``: the visible mask, plus where ``job.name`` alone shows in its rects
        (the visible part is kept: equal up to exact ties, keeps visib a subset)."""
        bx0, by0, bx1, by1 = job.box
        canvas_mask = np.zeros((by1 - by0, bx1 - bx0), bool)
        c = job.in_image
        if c is not None:
            canvas_mask[c[1] - by0:c[3] - by0, c[0] - bx0:c[2] - bx0] = visib
        k = self._index[job.name]
        for r in job.rects:
            ri, _ = self._render_region(camera, r)
            sub = canvas_mask[r[1] - by0:r[3] - by0, r[0] - bx0:r[2] - bx0]
            sub |= ri == k
        return canvas_mask

    def _instance(self, camera: Camera, n: str, T_cam_obj: np.ndarray, plan: RegionPlan, visible: dict,
                  canvas_mask: np.ndarray | None) -> InstanceRender:
        """The InstanceRender of ``n`` from its visible crop and (when re-rendered) its amodal canvas mask."""
        W, H = camera.width, camera.height
        c = plan.in_image.get(n)
        visib = MaskCrop(c[0], c[1], visible[n], H, W) if c is not None else MaskCrop(0, 0, _EMPTY, H, W)
        if n not in plan.boxes:
            return InstanceRender(n, self._obj_ids[n], T_cam_obj, MaskCrop(0, 0, _EMPTY, H, W), visib, 0,
                                  EMPTY_BBOX)
        if canvas_mask is None:
            return InstanceRender(n, self._obj_ids[n], T_cam_obj, visib, visib, int(visible[n].sum()),
                                  mask_bbox(visible[n], c[0], c[1]))
        bx0, by0 = plan.boxes[n][:2]
        amodal = _EMPTY if c is None else \
            np.ascontiguousarray(canvas_mask[c[1] - by0:c[3] - by0, c[0] - bx0:c[2] - bx0])
        mask = MaskCrop(0, 0, amodal, H, W) if c is None else MaskCrop(c[0], c[1], amodal, H, W)
        return InstanceRender(n, self._obj_ids[n], T_cam_obj, mask, visib, int(canvas_mask.sum()),
                              mask_bbox(canvas_mask, bx0, by0))

    def render_naive(self, camera: Camera, T_cam_obj: Mapping[str, np.ndarray]) -> ImageRender:
        """The naive way, for comparison (benchmark baseline, tests): one full-frame render with every
        object, plus one full-frame render per object alone (as per-object mask pipelines do).

        Same output type as :meth:`render`; truncation is not handled (``px_count_all`` counts the
        in-image amodal pixels only and ``bbox_obj`` is clipped to the image).
        """
        W, H = camera.width, camera.height
        poses = {n: validate_T(T, what=f"T_cam_obj of {n!r}") for n, T in T_cam_obj.items()}
        order = [o.name for o in self.objects if o.name in poses]
        for n in order:
            set_object_pose(self._bobjs[n], poses[n])
        full = (0, 0, W, H)
        self._show(order)
        index, depth = self._render_region(camera, full)
        instances = []
        for o in self.objects:
            if o.name not in poses:
                continue
            self._show([o.name])
            solo, _ = self._render_region(camera, full)
            k = self._index[o.name]
            visib = index == k
            amodal = (solo == k) | visib
            instances.append(InstanceRender(obj_name=o.name, obj_id=o.obj_id, T_cam_obj=poses[o.name],
                                            mask=amodal, mask_visib=visib, px_count_all=int(amodal.sum()),
                                            bbox_obj=mask_bbox(amodal)))
        return ImageRender(camera=camera.name, width=W, height=H, depth_mm=depth if self.depth else None,
                           instances=tuple(instances))

    def close(self) -> None:
        """Remove the work folder (when the renderer created it)."""
        if self._devnull is not None:
            os.close(self._devnull)
            self._devnull = None
        if not self._reset and self._created:
            for coll, block in self._created:
                try:
                    coll.remove(block)
                except (ReferenceError, RuntimeError):  # already gone
                    pass
            self._created = []
            try:
                bpy.data.scenes.remove(self.scene)
            except (ReferenceError, RuntimeError):
                pass
        if self._finalizer is not None:
            self._finalizer()  # removes the work folder (once)

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def T_cam_obj_from_world(T_world_cam, T_world_obj) -> np.ndarray:
    """``T_cam_obj = T_world_cam^-1 @ T_world_obj`` (4, 4) mm, for callers holding world poses."""
    from ..transforms import invert_T

    return invert_T(np.asarray(T_world_cam, dtype=np.float64)) @ np.asarray(T_world_obj, dtype=np.float64)
