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
