"""BOP ground-truth info: 2D boxes, pixel counts and visible fractions, as bop_toolkit computes them.

Boxes are ``[x, y, w, h]`` in image pixel coordinates (integer pixel centres). Two conventions coexist
in the field and both are honoured where the format asks for them:

* :func:`calc_2d_bbox`: bop_toolkit's ``misc.calc_2d_bbox`` (``w = x_max - x_min``), used for
  ``bbox_obj`` and ``bbox_visib`` in ``scene_gt_info.json``;
* :func:`coco_bbox_from_mask`: bop_toolkit's ``pycoco_utils.bbox_from_binary_mask``
  (``w = x_max - x_min + 1``), used for the COCO ``bbox``.

``bbox_obj`` of an instance comes from its amodal mask on an enlarged canvas (bop_toolkit's
``calc_gt_info.py`` renders on a 3x canvas) so that truncated objects keep their whole box; the
renderer reports it in :class:`~multilog_bpy.dataset.types.InstanceRender`. An instance with no
visible pixel gets ``[-1, -1, -1, -1]`` for both boxes, as in ``calc_gt_info.py``.
"""

from __future__ import annotations

import numpy as np

from ..geometry.boxes import mask_bbox, mask_extent
from .types import InstanceRender, MaskCrop, as_mask_crop

NO_BOX = [-1, -1, -1, -1]


def calc_2d_bbox(xs, ys) -> list[int]:
    """bop_toolkit's ``calc_2d_bbox``: ``[x_min, y_min, x_max - x_min, y_max - y_min]`` (ints, unclipped).

    Args:
        xs, ys: (N,) int pixel coordinates, N >= 1.
    """
    xs = np.asarray(xs)
    ys = np.asarray(ys)
    x0, y0 = int(xs.min()), int(ys.min())
    return [x0, y0, int(xs.max()) - x0, int(ys.max()) - y0]


def bbox_from_mask(mask: np.ndarray, offset_xy: tuple[int, int] = (0, 0)) -> list[int]:
    """BOP box (:func:`calc_2d_bbox`) of the true pixels of ``mask (H, W) bool``; ``NO_BOX`` if empty.

    ``offset_xy`` is the image coordinate of ``mask[0, 0]`` (e.g. ``(-W, -H)`` for a 3x canvas whose
    centre tile is the image), so that boxes on an enlarged canvas come out in image coordinates.
    """
    e = mask_extent(np.asarray(mask))
    if e is None:
        return list(NO_BOX)
    x0, y0 = e[0] + int(offset_xy[0]), e[1] + int(offset_xy[1])
    return [x0, y0, e[2] - e[0], e[3] - e[1]]


def coco_bbox_from_mask(mask) -> list[int]:
    """COCO box of ``mask`` ((H, W) bool or :class:`MaskCrop`) as bop_toolkit's
    ``pycoco_utils.bbox_from_binary_mask``: ``[x_min, y_min, x_max - x_min + 1, y_max - y_min + 1]``;
    ``NO_BOX`` if empty."""
    x0, y0 = (mask.x, mask.y) if isinstance(mask, MaskCrop) else (0, 0)
    return list(mask_bbox(mask.data if isinstance(mask, MaskCrop) else mask, x0, y0))


def inclusive_bbox_from_mask(mask: np.ndarray, offset_xy: tuple[int, int] = (0, 0)) -> tuple:
    """The :class:`InstanceRender` box convention: ``(x_min, y_min, x_max - x_min + 1, y_max - y_min + 1)``
    of the true pixels of ``mask`` (offset as in :func:`bbox_from_mask`); (-1, -1, -1, -1) if empty."""
    return mask_bbox(np.asarray(mask), *offset_xy)


def bop_bbox_from_inclusive(bbox) -> list[int]:
    """An :class:`InstanceRender` box (inclusive, w = x_max - x_min + 1) as bop_toolkit's
    ``calc_2d_bbox`` box (w = x_max - x_min); ``NO_BOX`` for an empty one."""
    x, y, w, h = (int(v) for v in bbox)
    if w < 1 or h < 1:
        return list(NO_BOX)
    return [x, y, w - 1, h - 1]


def gt_info_entry(inst: InstanceRender, depth_valid=None) -> dict:
    """The ``scene_gt_info.json`` entry of one instance (bop_toolkit ``calc_gt_info.py`` semantics).

    Args:
        inst: the rendered instance (its masks in the output image, used as crops; ``px_count_all`` and
            ``bbox_obj`` (inclusive extents) from the enlarged canvas).
        depth_valid: pixels of the written depth image that are non-zero, (H, W) bool or
            :class:`MaskCrop`; None when the dataset has no depth (``px_count_valid`` is then 0).
    Returns:
        dict with ``bbox_obj``, ``bbox_visib`` ([x, y, w, h] int), ``px_count_all``, ``px_count_valid``,
        ``px_count_visib`` (int) and ``visib_fract`` (float, ``px_count_visib / px_count_all``).
    """
    visib = inst.visib_crop
    px_all = int(inst.px_count_all)
    px_visib = visib.count()
    px_valid = 0 if depth_valid is None else as_mask_crop(depth_valid).and_count(inst.mask_crop)
    visib_fract = float(px_visib) / float(px_all) if px_all > 0 else 0.0
    if px_visib > 0:
        bbox_obj = bop_bbox_from_inclusive(inst.bbox_obj)
        bbox_visib = bbox_from_mask(visib.data, (visib.x, visib.y))
    else:
        bbox_obj, bbox_visib = list(NO_BOX), list(NO_BOX)
    return {"bbox_obj": bbox_obj, "bbox_visib": bbox_visib, "px_count_all": px_all,
            "px_count_valid": px_valid, "px_count_visib": px_visib, "visib_fract": visib_fract}
