"""The seam between the renderer and the dataset writer: plain arrays, no bpy.

The renderer (``multilog_bpy.blender``) produces one :class:`ImageRender` per output image; the
dataset writer (``multilog_bpy.dataset``) turns it, the source photo and its provenance into BOP and
COCO files. Frames and units follow docs/CONVENTIONS: millimetres, OpenCV camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class InstanceRender:
    """One object instance as rendered into one image.

    Attributes:
        obj_name: session object (instance) name.
        obj_id: BOP obj_id (>= 1).
        T_cam_obj: (4, 4) float64, mm; model frame -> OpenCV camera frame of the output image.
        mask: (H, W) bool, amodal (full) silhouette clipped to the image.
        mask_visib: (H, W) bool, visible part (subset of ``mask``).
        px_count_all: amodal pixel count on an enlarged canvas (truncation-free).
        bbox_obj: (x, y, w, h) int, amodal box on the enlarged canvas, in image pixel coordinates
            (x, y may be negative, x + w may exceed the width). Inclusive extents, as COCO and
            ``pycoco_utils.bbox_from_binary_mask``: ``w = x_max - x_min + 1`` (one pixel has w = 1);
            (-1, -1, -1, -1) when the object has no pixel. The writer converts it to bop_toolkit's
            ``calc_2d_bbox`` (``w = x_max - x_min``) for ``scene_gt_info.json``
            (:func:`multilog_bpy.dataset.gt_info.bop_bbox_from_inclusive`).
    """

    obj_name: str
    obj_id: int
    T_cam_obj: np.ndarray
    mask: np.ndarray
    mask_visib: np.ndarray
    px_count_all: int
    bbox_obj: tuple


@dataclass(frozen=True, eq=False)
class ImageRender:
    """Everything rendered for one output image.

    Attributes:
        camera: camera name.
        width, height: image size in px.
        depth_mm: (H, W) float32 planar depth (z) in mm, 0 where background; None = no depth.
        instances: tuple[InstanceRender, ...].
    """

    camera: str
    width: int
    height: int
    depth_mm: np.ndarray | None
    instances: tuple


# -- a compact form of ImageRender: what render workers send through their pipes -----------------------
#
# ``(camera, width, height, depth, instances)`` with
#   depth: None, or a list of crops ``(x, y, float32 (h, w) mm)`` that are pasted in order onto a zero image
#          (regions may overlap: they then hold the same values);
#   instances: ``(obj_name, obj_id, T_cam_obj, mask_crop, visib_crop, px_count_all, bbox_obj)`` with crops
#          ``(x, y, bool (h, w))``.
# The renderer builds it from its rendered regions without ever allocating full-size arrays; a full-size
# ImageRender is made once, where the dataset writer needs it (``unpack_image_render``).


def crop_nonzero(a: np.ndarray) -> tuple:
    """``(x, y, sub)``: the bounding box of the non-zero entries of ``a`` (an empty crop when none)."""
    rows = np.flatnonzero(a.any(1))
    if rows.size == 0:
        return 0, 0, a[:0, :0].copy()
    cols = np.flatnonzero(a.any(0))
    return int(cols[0]), int(rows[0]), np.ascontiguousarray(a[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1])


def paste_crops(crops, height: int, width: int, dtype) -> np.ndarray:
    """A zero (height, width) array with the crops ``(x, y, sub)`` pasted in order."""
    out = np.zeros((height, width), dtype)
    for x, y, sub in crops:
        out[y:y + sub.shape[0], x:x + sub.shape[1]] = sub
    return out


def pack_image_render(r: ImageRender) -> tuple:
    """The compact form of a full-size ImageRender (masks and depth cropped to their non-zero boxes)."""
    insts = [(i.obj_name, i.obj_id, i.T_cam_obj, crop_nonzero(i.mask), crop_nonzero(i.mask_visib), i.px_count_all,
              tuple(i.bbox_obj)) for i in r.instances]
    depth = None if r.depth_mm is None else [crop_nonzero(r.depth_mm)]
    return (r.camera, r.width, r.height, depth, insts)


def unpack_image_render(p: tuple) -> ImageRender:
    """The full-size ImageRender of a compact form."""
    camera, W, H, depth, insts = p
    return ImageRender(camera=camera, width=W, height=H,
                       depth_mm=None if depth is None else paste_crops(depth, H, W, np.float32),
                       instances=tuple(InstanceRender(obj_name=a, obj_id=b, T_cam_obj=T,
                                                      mask=paste_crops([m], H, W, bool),
                                                      mask_visib=paste_crops([mv], H, W, bool), px_count_all=c,
                                                      bbox_obj=bb) for a, b, T, m, mv, c, bb in insts))
