"""Integer pixel boxes and mask boxes: the one implementation every room uses.

A *box* is half-open ``(x0, y0, x1, y1)``: columns ``x0 .. x1 - 1``, rows ``y0 .. y1 - 1`` (OpenCV pixel
centres at integer coordinates). A *mask box* is the COCO / ``InstanceRender`` form ``(x, y, w, h)`` with
inclusive extents (``w = x_max - x_min + 1``), ``EMPTY_BBOX`` for a mask without a true pixel.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

Box = tuple[int, int, int, int]
"""Half-open integer box ``(x0, y0, x1, y1)``."""

EMPTY_BBOX = (-1, -1, -1, -1)
"""The mask box of a mask with no true pixel (bop_toolkit's convention)."""


def boxes_overlap(a: Box, b: Box, *, touching: bool = False) -> bool:
    """Whether half-open boxes share a pixel (``touching``: also when they only share an edge)."""
    if touching:
        return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def union_box(a: Box, b: Box | None) -> Box:
    """The smallest box holding ``a`` and ``b`` (``a`` when ``b`` is None)."""
    if b is None:
        return a
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def clip_box(box: Box, limit: Box) -> Box:
    """``box`` cut to ``limit`` (may come out empty: see :func:`box_is_empty`)."""
    return (max(box[0], limit[0]), max(box[1], limit[1]), min(box[2], limit[2]), min(box[3], limit[3]))


def box_is_empty(box: Box) -> bool:
    return box[2] <= box[0] or box[3] <= box[1]


def box_area(box: Box) -> int:
    """Pixels in ``box`` (0 when empty)."""
    return 0 if box_is_empty(box) else (box[2] - box[0]) * (box[3] - box[1])


def cluster_boxes(boxes: Mapping[Any, Box], *, touching: bool = False) -> list[tuple[list, Box]]:
    """Group keyed boxes into clusters whose union boxes do not overlap (``touching``: nor touch).

    Returns ``[(sorted keys, union box)]`` sorted by their first key (deterministic).
    """
    groups = [([k], b) for k, b in sorted(boxes.items())]
    merged = True
    while merged:
        merged = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                if boxes_overlap(groups[i][1], groups[j][1], touching=touching):
                    groups[i] = (sorted(groups[i][0] + groups[j][0]), union_box(groups[i][1], groups[j][1]))
                    del groups[j]
                    merged = True
                    break
            if merged:
                break
    return sorted(groups, key=lambda g: g[0][0])


def merge_boxes(boxes: list[Box | None], *, touching: bool = True) -> list[Box]:
    """The union boxes of the clusters of ``boxes`` (None entries skipped), sorted."""
    keyed = {i: b for i, b in enumerate(boxes) if b is not None}
    return sorted(u for _, u in cluster_boxes(keyed, touching=touching))


def outside_strips(box: Box, width: int, height: int) -> list[Box]:
    """The parts of ``box`` outside the image ``[0, width) x [0, height)`` as disjoint boxes (top, bottom,
    left, right strips)."""
    x0, y0, x1, y1 = box
    out = []
    if y0 < 0:
        out.append((x0, y0, x1, min(y1, 0)))
    if y1 > height:
        out.append((x0, max(y0, height), x1, y1))
    ym0, ym1 = max(y0, 0), min(y1, height)
    if ym1 > ym0:
        if x0 < 0:
            out.append((x0, ym0, min(x1, 0), ym1))
        if x1 > width:
            out.append((max(x0, width), ym0, x1, ym1))
    return [r for r in out if not box_is_empty(r)]


def mask_extent(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """``(x_min, y_min, x_max, y_max)`` (inclusive) of the non-zero entries of ``mask (H, W)``; None if none."""
    rows = np.flatnonzero(mask.any(1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(0))
    return int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])


def mask_bbox(mask: np.ndarray, x0: int = 0, y0: int = 0) -> tuple[int, int, int, int]:
    """Mask box ``(x, y, w, h)`` (inclusive extents) of the true pixels of ``mask``, whose entry ``[0, 0]``
    is the pixel ``(x0, y0)``; ``EMPTY_BBOX`` when there is none."""
    e = mask_extent(mask)
    if e is None:
        return EMPTY_BBOX
    return (e[0] + int(x0), e[1] + int(y0), e[2] - e[0] + 1, e[3] - e[1] + 1)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks (1.0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)
