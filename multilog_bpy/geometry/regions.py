"""The renderer's region plan: which boxes of an image to render, with which objects (pure geometry).

``blender/render.py`` executes these plans with Cycles; everything here is numpy / OpenCV and is tested
without Blender (tests/test_regions.py). The design (docs/rendering.md):

- Every object's box is computed analytically from its convex-hull vertices (pinhole projection; for a
  distorted camera the outline of the pinhole box is distorted), plus a margin, on an enlarged canvas
  (``canvas_factor`` x the image, bop_toolkit's 3x) for truncated objects.
- Visible pass (:func:`plan_visible`): objects whose in-image boxes overlap form clusters; a cluster is one
  region over its union box with every object present, or one region per box when the union would be
  mostly empty (its pixels cost more than ``render_cost_px`` per extra render call).
- Amodal pass: an object is re-rendered alone only where it can be hidden (:func:`hider_window`: the
  overlap of its hull polygon with those of objects not entirely behind it; the renderer narrows it to the
  pixels the visible pass shows one of those hiders) and over the strips of its box outside the image
  (:func:`amodal_rects`). Objects with pairwise disjoint boxes are re-rendered together
  (:func:`group_disjoint`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import cv2
import numpy as np

from ..camera import Camera
from ..transforms import transform_points
from .boxes import (
    Box,
    box_area,
    box_is_empty,
    boxes_overlap,
    clip_box,
    cluster_boxes,
    outside_strips,
    union_box,
)


@dataclass(frozen=True, eq=False)
class Footprint:
    """Where one posed object can appear in one image.

    Attributes:
        box: half-open box on the enlarged canvas bounding its silhouette (with margin); None when the
            object lies entirely behind the near plane.
        z_range: (min, max) camera z of its hull vertices, mm.
        polygon: (M, 2) float32 px convex polygon containing the silhouette (pinhole camera, object wholly
            in front), else None.
    """

    box: Box | None
    z_range: tuple[float, float]
    polygon: np.ndarray | None = None


@dataclass(frozen=True)
class Region:
    """One render of the visible pass: ``box`` with every object present; ``owners`` are the objects whose
    whole in-image box it holds."""

    box: Box
    owners: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class RegionPlan:
    """The analytic part of one image's plan (before any pixel is rendered).

    Attributes:
        width, height: the output image's size.
        order: the posed objects, in the renderer's order.
        footprints: name -> :class:`Footprint`.
        boxes: name -> canvas box, for the objects with a non-empty one.
        in_image: name -> its box clipped to the image, for those with a non-empty one.
        visible: the regions of the visible pass.
    """

    width: int
    height: int
    order: tuple[str, ...]
    footprints: dict[str, Footprint]
    boxes: dict[str, Box]
    in_image: dict[str, Box]
    visible: list[Region] = field(default_factory=list)

    @property
    def image_box(self) -> Box:
        return (0, 0, self.width, self.height)


@dataclass(frozen=True, eq=False)
class AmodalJob:
    """One object's amodal re-render: ``rects`` of its canvas ``box`` are rendered with it alone."""

    name: str
    box: Box
    in_image: Box | None
    rects: tuple[Box, ...]


def canvas_box(width: int, height: int, factor: float) -> Box:
    """The enlarged canvas ``[-(f-1)/2 W, (f+1)/2 W) x [-(f-1)/2 H, (f+1)/2 H)``."""
    f = factor
    return (int(np.floor(-(f - 1) / 2 * width)), int(np.floor(-(f - 1) / 2 * height)),
            int(np.ceil((f + 1) / 2 * width)), int(np.ceil((f + 1) / 2 * height)))


def _margin_box(lo, hi, margin: int) -> Box:
    return (int(np.floor(lo[0])) - margin, int(np.floor(lo[1])) - margin,
            int(np.ceil(hi[0])) + 1 + margin, int(np.ceil(hi[1])) + 1 + margin)


def distorted_box_bounds(camera: Camera, lo, hi, n: int = 64):
    """(lo, hi) px of the pinhole box ``[lo, hi]``'s outline (``n`` points a side) through ``camera``'s
    distortion, or (None, None) where it does not map to finite pixels."""
    xs = np.linspace(lo[0], hi[0], n)
    ys = np.linspace(lo[1], hi[1], n)
    outline = np.concatenate([np.stack([xs, np.full(n, lo[1])], -1), np.stack([xs, np.full(n, hi[1])], -1),
                              np.stack([np.full(n, lo[0]), ys], -1), np.stack([np.full(n, hi[0]), ys], -1)])
    xn = (outline - [camera.cx, camera.cy]) / [camera.fx, camera.fy]
    uv, _ = camera.project(np.concatenate([xn, np.ones((len(xn), 1))], 1))
    if not np.all(np.isfinite(uv)):
        return None, None
    return uv.min(0), uv.max(0)


def object_footprint(camera: Camera, hull_mm: np.ndarray, T_cam_obj: np.ndarray, canvas: Box, margin_px: int,
                     near_mm: float) -> Footprint:
    """The :class:`Footprint` of an object with convex-hull vertices ``hull_mm (N, 3)`` (model frame) at
    ``T_cam_obj``. An object straddling the near plane gets the whole canvas."""
    p = transform_points(T_cam_obj, hull_mm)
    z_range = (float(p[:, 2].min()), float(p[:, 2].max()))
    front = p[:, 2] > near_mm
    if not front.any():
        return Footprint(None, z_range)
    if not front.all():  # straddles the near plane: the projection is unbounded
        return Footprint(canvas, z_range)
    uv = p[:, :2] / p[:, 2:3] * np.array([camera.fx, camera.fy]) + np.array([camera.cx, camera.cy])
    uv[:, 0] += camera.K[0, 1] * p[:, 1] / p[:, 2]
    lo, hi = uv.min(0), uv.max(0)
    polygon = None
    if not camera.is_pinhole:
        lo, hi = distorted_box_bounds(camera, lo, hi)
        if lo is None:
            return Footprint(canvas, z_range)
    else:
        polygon = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)
    return Footprint(clip_box(_margin_box(lo, hi, margin_px), canvas), z_range, polygon)


def polygon_overlap_box(a: np.ndarray, b: np.ndarray, margin: int, limit: Box) -> Box | None:
    """Integer box (with margin, clipped to ``limit``) of the intersection of convex polygons ``a``, ``b``
    (float32 (M, 2) px), or None when they do not intersect."""
    _, inter = cv2.intersectConvexConvex(a, b)
    if inter is None or len(inter) == 0:
        return None
    inter = inter.reshape(-1, 2)
    box = clip_box(_margin_box(inter.min(0), inter.max(0), margin), limit)
    return None if box_is_empty(box) else box


def plan_visible(in_image: Mapping[str, Box], render_cost_px: int) -> list[Region]:
    """The visible pass: per cluster of overlapping boxes one region over the union, or one per box when
    ``sum(box areas) + render_cost_px * (boxes - 1) < union area``."""
    regions = []
    for names, union in cluster_boxes(in_image):
        members = [in_image[n] for n in names]
        separate = len(members) > 1 and \
            sum(map(box_area, members)) + render_cost_px * (len(members) - 1) < box_area(union)
        if separate:
            regions += [Region(in_image[n], (n,)) for n in names]
        else:
            regions.append(Region(union, tuple(names)))
    return regions


def plan_regions(camera: Camera, hulls: Mapping[str, np.ndarray], T_cam_obj: Mapping[str, np.ndarray],
                 order: Sequence[str], *, canvas_factor: float, margin_px: int, near_mm: float,
                 render_cost_px: int) -> RegionPlan:
    """The :class:`RegionPlan` of one image: footprints of the posed objects ``order`` (hull vertices
    ``hulls[name]``, poses ``T_cam_obj[name]``) and the visible pass."""
    W, H = camera.width, camera.height
    canvas = canvas_box(W, H, canvas_factor)
    footprints = {n: object_footprint(camera, hulls[n], T_cam_obj[n], canvas, margin_px, near_mm) for n in order}
    boxes = {n: f.box for n, f in footprints.items() if f.box is not None and not box_is_empty(f.box)}
    image = (0, 0, W, H)
    in_image = {n: clip_box(b, image) for n, b in boxes.items() if not box_is_empty(clip_box(b, image))}
    return RegionPlan(W, H, tuple(order), footprints, boxes, in_image, plan_visible(in_image, render_cost_px))


def hider_window(plan: RegionPlan, name: str, margin_px: int) -> tuple[Box | None, tuple[str, ...]]:
    """Where ``name`` can be hidden by another object, and by which: the union of its box's overlaps with
    the in-image boxes of objects not entirely behind it (narrowed to the overlap of their hull polygons
    where both have one), and those objects. ``(None, ())`` when nothing can hide it."""
    box = plan.boxes[name]
    fp = plan.footprints[name]
    hidden, hiders = None, []
    for j, bj in plan.in_image.items():
        if j == name or plan.footprints[j].z_range[0] >= fp.z_range[1]:  # j entirely behind: cannot hide
            continue
        r = clip_box(clip_box(box, bj), plan.image_box)
        if box_is_empty(r):
            continue
        pj = plan.footprints[j].polygon
        if fp.polygon is not None and pj is not None:
            # the silhouettes lie inside the convex polygons: only their intersection can be hidden
            overlap = polygon_overlap_box(fp.polygon, pj, margin_px, r)
            if overlap is None:
                continue
            r = overlap
        hidden = union_box(r, hidden)
        hiders.append(j)
    return hidden, tuple(hiders)


def amodal_rects(plan: RegionPlan, name: str, hidden_px: Box | None) -> tuple[Box, ...]:
    """The rects to re-render ``name`` alone over: ``hidden_px`` (the box of the pixels where the visible
    pass shows one of its hiders; None when there are none) and its box's strips outside the image."""
    rects = [] if hidden_px is None else [hidden_px]
    return tuple(rects + outside_strips(plan.boxes[name], plan.width, plan.height))


def group_disjoint(jobs: Sequence[AmodalJob], *, pinhole: bool) -> list[list[AmodalJob]]:
    """Jobs dealt into groups whose boxes are pairwise disjoint (first fit, in order): a box bounds its
    object's silhouette, so inside one's box the others change nothing and a group is rendered with one
    visibility change. Distorted cameras: one job a group (their pinhole regions are not bounded by the
    raw boxes)."""
    groups: list[list[AmodalJob]] = []
    for job in jobs:
        for g in groups:
            if pinhole and all(not boxes_overlap(job.box, other.box) for other in g):
                g.append(job)
                break
        else:
            groups.append([job])
    return groups
