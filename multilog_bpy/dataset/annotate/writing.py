"""Per-image writing (runs on the writer threads): the filters after rendering, then the image's RGB, depth,
mask PNGs and its record (gt, gt_info, COCO annotations, drops) written after its files."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ...camera import Camera
from ...errors import MultilogError
from ...imageio import camera_image_problem
from .. import bop, coco
from ..gt_info import gt_info_entry, inclusive_bbox_from_mask
from ..types import ImageRender, InstanceRender, MaskCrop
from .occluding import remove_occluded
from .options import RECORD_VERSION, AnnotateOptions, SessionInput
from .planning import CameraModel, ImageJob, drop_entry
from .resume import write_record

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class WriteContext:
    """What every image of a run shares: the options, obj_id -> class, the dataset folder, and the warnings
    already given (a set shared by the writer threads)."""

    options: AnnotateOptions
    obj_classes: dict
    out_dir: Path
    warned: set = field(default_factory=set)


@dataclass(frozen=True, eq=False)
class ImageTask:
    """One image for the writer: its plan, session, camera model, the render (None when nothing was
    rendered), the render's share of the time (s) and where its record goes."""

    job: ImageJob
    inp: SessionInput
    camera: CameraModel
    render: ImageRender | None
    render_s: float
    record_path: Path

    def drop(self, reason: str, obj: str | None = None) -> dict:
        j = self.job
        return drop_entry(self.inp.session.name, j.record, reason, obj, j.t_mocap_s, j.scene_id, j.im_id)


def check_render(render: ImageRender, camera: Camera, job: ImageJob) -> None:
    """A renderer's answer has the camera's size and an instance for every posed object (MultilogError)."""
    if (render.width, render.height) != (camera.width, camera.height):
        raise MultilogError(f"renderer returned {render.width}x{render.height} for camera {job.record.camera}, "
                            f"expected {camera.width}x{camera.height}")
    names = {i.obj_name for i in render.instances}
    missing = set(job.poses) - names
    if missing:
        raise MultilogError(f"renderer returned no instance for {', '.join(sorted(missing))} "
                            f"({job.record.path})")
    for inst in render.instances:
        if inst.mask_crop.shape != (camera.height, camera.width):
            raise MultilogError(f"renderer returned a mask of shape {inst.mask_crop.shape} for {inst.obj_name}")


def _distorted_box_edges(inst: InstanceRender, cm: CameraModel) -> np.ndarray:
    """Pixels (N, 2) int of the pinhole amodal box's edges carried onto the raw image."""
    x, y, w, h = inst.bbox_obj
    w, h = w - 1, h - 1                       # inclusive extents -> last pixel offsets
    t = np.linspace(0.0, 1.0, 33)
    edge = np.concatenate([np.stack([x + w * t, np.full_like(t, y)], -1),
                           np.stack([x + w * t, np.full_like(t, y + h)], -1),
                           np.stack([np.full_like(t, x), y + h * t], -1),
                           np.stack([np.full_like(t, x + w), y + h * t], -1)])
    Kp = cm.render.K
    xn = np.stack([(edge[:, 0] - Kp[0, 2]) / Kp[0, 0], (edge[:, 1] - Kp[1, 2]) / Kp[1, 1], np.ones(len(edge))], -1)
    uv, _ = cm.raw.project(xn)
    return np.round(uv).astype(int)


def warp_instance(inst: InstanceRender, cm: CameraModel) -> InstanceRender:
    """Carry a pinhole-rendered instance onto the raw (distorted) image: masks by nearest-neighbour
    remapping; the amodal count and box exactly when the object is untruncated, else approximately (the
    out-of-image part is taken as in the pinhole image, the box from distorting the pinhole box edges)."""
    mx, my = cm.distort_maps
    mask = cv2.remap(inst.mask.astype(np.uint8), mx, my, cv2.INTER_NEAREST, borderValue=0) > 0
    visib = cv2.remap(inst.mask_visib.astype(np.uint8), mx, my, cv2.INTER_NEAREST, borderValue=0) > 0
    visib &= mask
    n_in = inst.mask_crop.count()
    if inst.px_count_all <= n_in:          # untruncated in the pinhole render
        px_all = int(mask.sum())
        bbox = inclusive_bbox_from_mask(mask)
    else:
        px_all = int(mask.sum()) + int(inst.px_count_all - n_in)
        pts = _distorted_box_edges(inst, cm)
        ys, xs = np.nonzero(mask)
        allx = np.concatenate([pts[:, 0], xs])
        ally = np.concatenate([pts[:, 1], ys])
        x0, y0 = int(allx.min()), int(ally.min())
        bbox = (x0, y0, int(allx.max()) - x0 + 1, int(ally.max()) - y0 + 1)
    return InstanceRender(obj_name=inst.obj_name, obj_id=inst.obj_id, T_cam_obj=inst.T_cam_obj, mask=mask,
                          mask_visib=visib, px_count_all=px_all, bbox_obj=bbox)


def _read_source(task: ImageTask):
    """``(source image, None)`` or ``(None, reason to drop the image)``."""
    cm, r = task.camera, task.job.record
    src, why = camera_image_problem(task.inp.session.root / r.path,  # verified reader (truncated JPEG/PNG);
                                    task.inp.session.camera(r.camera).bayer)  # 16-bit/mono/Bayer: issue 16
    if src is None:
        return None, f"image file unreadable: {why}"
    if (src.shape[1], src.shape[0]) != cm.raw.size:
        return None, f"image is {src.shape[1]}x{src.shape[0]}, the calibration says {cm.raw.width}x{cm.raw.height}"
    return src, None


def _rendered_instances(task: ImageTask):
    """The posed objects' instances on the output image (warped in raw mode with a pinhole backend) and
    the depth band ``(r0, float32 (n, W) mm)``: the rows [r0, r0 + n) of the depth image, zero elsewhere
    (None without depth)."""
    render, cm = task.render, task.camera
    by_name = {i.obj_name: i for i in render.instances}
    insts = [by_name[o.name] for o in task.inp.session.objects if o.name in task.job.poses]
    if cm.distort_maps is None:
        return insts, render.depth_band()  # from the renderer's crops: no full-size array
    band = None
    if render.depth_crops is not None:
        mx, my = cm.distort_maps
        band = (0, cv2.remap(render.depth_mm, mx, my, cv2.INTER_NEAREST, borderValue=0))
    return [warp_instance(i, cm) for i in insts], band


OCCLUDED_AFTER = " after untracked occluders were removed"


def _filter_instances(task: ImageTask, insts: list, min_px_visib: int, drops: list,
                      after: str = "") -> list[InstanceRender]:
    """The instances whose projection enters the image and that keep ``min_px_visib`` visible pixels; the others go to
    ``drops`` with their reason (``after`` appended to the visible-pixel one)."""
    kept = []
    for inst in insts:
        n_vis = inst.visib_crop.count()
        if not inst.mask_crop.any():
            why = "projection outside the image"
        elif n_vis < min_px_visib:
            why = f"{n_vis} visible px < {min_px_visib}{after}"
        else:
            kept.append(inst)
            continue
        drops.append(task.drop(why, inst.obj_name))
    return kept


def _write_rgb(task: ImageTask, ctx: WriteContext, src: np.ndarray, sdir: Path) -> str:
    options, r = ctx.options, task.job.record
    ext = options.rgb_format
    src_ext = Path(r.path).suffix.lower()
    if ext == "auto":
        ext = "jpg" if src_ext in (".jpg", ".jpeg") else "png"
    rel = bop.rgb_name(task.job.im_id, ext, task.job.sensor)
    if task.camera.undistort_maps is not None:
        mx, my = task.camera.undistort_maps
        img = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        data = bop.encode_image(img, ext, options.jpeg_quality)
    elif src_ext.lstrip(".").replace("jpeg", "jpg") == ext:
        data = (task.inp.session.root / r.path).read_bytes()
    else:
        data = bop.encode_image(src, ext, options.jpeg_quality)
    bop.write_if_changed(sdir / rel, data)
    return rel


def _write_depth(task: ImageTask, ctx: WriteContext, kept: list, depth_band, sdir: Path):
    """``(file or None, MaskCrop of the valid depth pixels or None)``."""
    options = ctx.options
    mode = options.depth
    if mode == "real" and depth_band is None and kept:
        if "no-depth" not in ctx.warned:
            ctx.warned.add("no-depth")
            log.warning("the renderer gave no depth; writing mock depth instead")
        mode = "mock"
    if mode == "none":
        return None, None
    H, W = task.camera.out.height, task.camera.out.width
    if mode == "mock" or depth_band is None:
        union = np.zeros((H, W), bool)
        for inst in kept:
            v = inst.visib_crop
            union[v.y:v.y + v.data.shape[0], v.x:v.x + v.data.shape[1]] |= v.data
        r0, dmm = 0, np.where(union, options.mock_depth_mm, 0.0)
    else:
        r0, dmm = depth_band
    d16, n_over = bop.depth_to_uint16(dmm, options.depth_scale)
    if n_over:
        log.warning("%s: %d depth px beyond %.0f mm cannot be stored with depth_scale %g; set to 0",
                    task.job.record.path, n_over, 65535 * options.depth_scale, options.depth_scale)
    rel = bop.depth_name(task.job.im_id, task.job.sensor)
    bop.write_if_changed(sdir / rel, bop.encode_depth(d16, r0, H))
    return rel, MaskCrop(0, r0, d16 > 0, H, W)


def _write_instances(task: ImageTask, kept: list, depth_valid, sdir: Path, files: list):
    """Mask PNGs (appended to ``files``) and the gt, gt_info and COCO entries of the kept instances."""
    im_id = task.job.im_id
    gts, infos, anns = [], [], []
    for gt_id, inst in enumerate(kept):
        for visib in (False, True):
            rel = bop.mask_name(im_id, gt_id, visib, task.job.sensor)
            bop.write_if_changed(sdir / rel, bop.encode_mask(inst.visib_crop if visib else inst.mask_crop))
            files.append(rel)
        gts.append(bop.scene_gt_entry(inst.T_cam_obj, inst.obj_id))
        info = gt_info_entry(inst, depth_valid)
        infos.append(info)
        ann = coco.annotation_info(0, im_id, inst.obj_id, inst.visib_crop, inst.mask_crop, info["visib_fract"])
        if ann is not None:
            ann["bop_gt_id"] = gt_id
        anns.append(ann)
    return gts, infos, anns


def finish_image(task: ImageTask, ctx: WriteContext) -> dict:
    """Worker: filters after rendering, then writes the image's files and its record. Returns the record."""
    t0 = time.perf_counter()
    drops = list(task.job.drops)
    image_drop, src = task.job.image_drop, None
    if image_drop is None:
        src, image_drop = _read_source(task)
    kept: list[InstanceRender] = []
    depth_band = None
    if image_drop is None and task.render is not None:
        insts, depth_band = _rendered_instances(task)
        kept = _filter_instances(task, insts, ctx.options.min_px_visib, drops)
    occluders = None
    if image_drop is None and task.job.occluded is not None and kept:  # issue 15: untracked occluders
        kept, occluders = remove_occluded(kept, task.job.occluded, task.camera.undistort_maps, src)
        # the minimum applies to what the occluders leave, too (an instance they hide is dropped)
        left = {id(i) for i in _filter_instances(task, kept, ctx.options.min_px_visib, drops, OCCLUDED_AFTER)}
        occluders = [e for i, e in zip(kept, occluders, strict=True) if id(i) in left]
        kept = [i for i in kept if id(i) in left]
    if image_drop is None and not kept and not ctx.options.keep_empty:
        image_drop = "no instance left"
    if image_drop is not None:
        drops.append(task.drop(image_drop))
        rec = _record(task, ctx.options, ImageEntries(drops=drops), kept=False,
                      time_s=task.render_s + time.perf_counter() - t0)
        write_record(task.record_path, rec)
        return rec
    sdir = bop.scene_dir(ctx.out_dir, ctx.options.split, task.job.scene_id)
    files = [_write_rgb(task, ctx, src, sdir)]
    depth_rel, depth_valid = _write_depth(task, ctx, kept, depth_band, sdir)
    if depth_rel is not None:
        files.append(depth_rel)
    gts, infos, anns = _write_instances(task, kept, depth_valid, sdir, files)
    entries = ImageEntries(gts, infos, anns, files, drops, [i.obj_name for i in kept], occluders)
    rec = _record(task, ctx.options, entries, kept=True, time_s=task.render_s + time.perf_counter() - t0)
    write_record(task.record_path, rec)
    return rec


@dataclass(frozen=True)
class ImageEntries:
    """What one image adds to its scene's files: scene_gt, scene_gt_info and COCO entries (one per kept
    instance), its files (relative to the scene folder), its drops, the kept instances' names and their
    untracked-occluder QA entries (:func:`.occluding.remove_occluded`; None when not detected)."""

    gt: list = field(default_factory=list)
    gt_info: list = field(default_factory=list)
    coco: list = field(default_factory=list)
    files: list = field(default_factory=list)
    drops: list = field(default_factory=list)
    instances: list = field(default_factory=list)
    occluders: list | None = None


def _record(task: ImageTask, options: AnnotateOptions, e: ImageEntries, *, kept: bool, time_s: float) -> dict:
    job, cm = task.job, task.camera
    r = job.record
    cam_model = bop.cam_model_block(cm.raw) if options.image_model == "raw" else None
    t_ns = int(round(job.t_mocap_s * 1e9))
    return {"version": RECORD_VERSION, "scene_id": job.scene_id, "im_id": job.im_id, "sensor": job.sensor,
            "session": task.inp.session.name, "camera": r.camera, "image": r.path, "t_cam_s": r.t_cam_or_none,
            "mocap_frame": r.mocap_frame, "t_mocap_s": job.t_mocap_s, "kept": kept, "width": cm.out.width,
            "height": cm.out.height,
            "scene_camera": bop.scene_camera_entry(cm.out.K, cm.T_cam_mocap, options.depth_scale, cam_model, t_ns),
            "gt": e.gt, "gt_info": e.gt_info, "coco": e.coco, "instances": list(e.instances), "files": e.files,
            "drops": e.drops, "annotation_time_s": round(float(time_s), 6),
            **({"qa": _qa_entries(job.qa, e)} if options.qa else {}),
            **({"occluders": e.occluders} if e.occluders is not None else {})}


def _qa_entries(qa: dict, e: ImageEntries) -> list[dict]:
    """The image's ``scene_qa.json`` entries, one per written instance that the QA pass scored, with the
    ``untracked_occluder`` flag of the occluder detection (issue 15; its detail is in ``occluders.json``)
    folded in."""
    occ = {o["object"]: o for o in (e.occluders or [])}
    out = []
    for n in e.instances:
        if n not in qa:
            continue
        q = dict(qa[n], object=n)
        o = occ.get(n)
        if o is not None and o["flags"]:
            q["flags"] = [*q["flags"], *o["flags"]]
            q["why"] = [*q["why"], f"untracked occluder: {o['px_occluded']} of {o['px_count_visib_modelled']} "
                                   "modelled visible px contradicted by the photo"]
        out.append(q)
    return out
