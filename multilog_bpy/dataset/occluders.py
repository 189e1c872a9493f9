"""Untracked occluders: the pixels of an instance's visible mask that the photo shows to be something else.

The mocap tracks the objects; people, forklifts and carts in front of them are not tracked, so a renderer
counts their pixels as visible object pixels. We predict every photo from what the recording itself says
and remove the pixels that contradict the prediction:

* the **background** of each camera (:func:`multilog_bpy.evidence.build_background`: per pixel the median
  of the frames where no tracked object covers it; where an object covers a pixel in every frame, as a
  standing object does, the median of all frames, i.e. that object's own look, robust to the frames in
  which something passes in front of it);
* each tracked object's **appearance**: a colour per mesh triangle, the median over every frame and camera
  that sees the triangle (a triangle's mean colour in each view, the views' median: robust to the views in
  which it was hidden). A photo pixel matches it within ``OBJECT_TOL`` grey levels after the best gain in
  ``GAIN_RANGE`` (shading changes as moving objects turn; vignetting).

A pixel of an object's rasterised visible region is **occluded** when it matches neither the background
within ``BACKGROUND_TOL`` nor the object (where the background is the room's, a match with it counts only
within ``BG_EDGE_PX`` of the outline, where a pose error shows it: further in, a person who stood there in
most of the free frames is in the background model, yet in front of the object; where an object covers
the pixel in every frame and the background disagrees with the object's look from the other cameras,
:func:`standing_map`, something stands in front of it and the match counts for nothing there,
:func:`standing_in_front`); the occluded pixels are cleaned (an opening removes specks along edges and compression
noise, components under ``MIN_AREA_PX`` go, what survives takes back its whole connected component of occluded
pixels, thin parts included, and a closing fills the gaps of textured occluders, ``CLOSE_BG_PX``). An instance is
flagged (``untracked_occluder``) and loses those pixels when they are at least ``FLAG_FRACTION`` of its visible
pixels and ``FLAG_MIN_PX`` pixels (their edge band decided again on the full-resolution photo, :func:`refine_band`);
else it is left as rendered.
What the removal leaves in slivers goes too (:func:`without_slivers`).

Everything runs on the raw photos at the working resolution (:func:`working_scale`: half resolution for
images 1000 px wide or more, else their own) with the core rasteriser
(:func:`multilog_bpy.raster.face_image`) at the annotated poses; :func:`occluded_pixels` carries a frame's
result onto an output-image mask (nearest neighbour through the camera model's undistortion map).
``docs/dataset-format.md`` (Untracked occluders).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Callable, Sequence

import cv2
import numpy as np

from ..camera import Camera
from ..evidence.background import build_background
from ..mesh import Mesh
from ..raster import face_window

SCALE = 0.5
"""Working resolution (fraction of the raw image) of images at least WIDE_PX wide; smaller ones are
examined at their own resolution (:func:`working_scale`)."""
WIDE_PX = 1000
BACKGROUND_TOL = 14.0
"""A pixel matches the background when no channel differs by more (grey levels, after a 3 x 3 blur)."""
OBJECT_TOL = 12.0
"""... and the object when no channel differs by more from its triangle's colour times the best gain."""
GAIN_RANGE = (0.8, 1.25)
"""Issue 15, session 7: 0.6-1.6 before; a dark occluder then matched a paler object of about its hue (the
forklift's body over the workstation and the pallets in cam06-07: photo (85, 99, 109) against a pallet's
(133, 161, 178) at gain 0.62). On cam01-04 of the occluders studio: 0.6-1.6 0.775, 0.7-1.4 0.781,
0.75-1.33 0.784, 0.8-1.25 0.784, 0.85-1.18 0.783 (clean instances 1.8 % flagged), 0.9-1.1 0.772 (3.1 %)."""
BG_EDGE_PX = 1
"""Where the camera's background is known (free of tracked objects in some frame), a pixel that matches it
is taken for a pose error only within this many working pixels of the instance's outline; further in, a
mover that stood there long enough to enter the background model is still an occluder."""
COVER_MARGIN_PX = 4
"""Objects' silhouettes are grown by this (working pixels) for the background model (pose and clock error)."""
MIN_AREA_PX = 6
"""Occluded components smaller than this (working pixels) are noise."""
CLOSE_PX = 3
CLOSE_BG_PX = 5
"""Issue 15, session 12: the closing that fills the gaps of the occluded pixels uses an ellipse CLOSE_BG_PX wide
(5: gaps of up to 4 px), but a pixel it fills that looks like the object stays visible unless the closing with
an ellipse CLOSE_PX wide (3, a cross: gaps of up to 2 px) fills it too. A gap that looks like the background is
the occluder's (its texture, or a part of it that stood long enough to enter the background model); a strip of
the object seen between two parts of the thing in front (a crate between the forklift's posts in cam07) is the
object, and the 5 px closing of before removed it with them. On the occluders studio (fast loop, the benchmark's
figures): hidden instances 0.8299 -> 0.8332 (cam01-04, tuned on: 0.8802 -> 0.8853; held out 0.7990 -> 0.8012),
clean instances flagged 0.8 -> 0.5 % (cam01-04 1.1 -> 0.55 %), their IoU -0.0003 -> -0.0002. A 3 px closing
alone: 0.8333 (cam01-04 0.8852; clean 0.6 %), but a hand-built rectangle's fringe that looks like the
background was then left (test_occluders' standing rectangle, 0.702 -> 0.682); the 5 px closing filling only
what does not look like the object: 0.8282; no closing: 0.8271 (cam01-04 0.8838, held out 0.7924)."""
FLAG_FRACTION = 0.03
FLAG_MIN_PX = 24
"""An instance is flagged when its occluded pixels reach FLAG_FRACTION of its visible pixels and FLAG_MIN_PX
(output pixels)."""
FLAG = "untracked_occluder"
BAND_WORKING_PX = 1.0
"""Issue 15, session 10: the edge band of an instance's detected occluded pixels, this many working pixels wide
each side of the edge, is decided again at full resolution (:func:`refine_band`). On the occluders studio
(fast loop; its photos are 648 px wide, so the detection already runs at their own resolution and the band
is the sharp, unblurred photo against the 3 x 3 blurred decision): hidden instances 0.8063 -> 0.8301
(cam01-04 0.8424 -> 0.8802, held out 0.7841 -> 0.7993), wrongly removed pixels 10.5k -> 7.9k; clean
instances unchanged (the band is decided only on flagged ones). A band of 2 working px: 0.8199 (with the ring
extension named below); two passes: 0.8272. On demo5 (1296 px wide: half resolution; numpy masks; not tuned
on): 0.8359 -> 0.8639 (cam01-04 0.8813 -> 0.9104, held out 0.8077 -> 0.8351), clean -0.0002, 0.5 % flagged
(unchanged) ..."""
BAND_REF_PX = 3
"""... around each pixel of the edge band (output pixels beyond the band), the surely occluded and surely
visible pixels whose mean colours decide it (measured with a one-pixel extension past the raster that was
not kept, worth +0.0002 here: 2 0.8304, 3 0.8303, 5 0.8291; cam01-04 0.8772, 0.8794, 0.8790)."""
STANDING_TOL = 12.0
"""Issue 15, session 8: a pixel covered by tracked objects in every frame shows "something standing" when its
background (the median of all frames) is further than this (largest channel, after the best gain in
GAIN_RANGE) from the median over the frames of the objects' look there as the OTHER cameras see it ...
(on the held-out cam05-08 of the occluders studio: 10 0.7252, 12 0.7235, 15 0.7204; cam01-04 have no
standing occluder and no clean instance flagged at any of them)."""
STANDING_SPREAD = 2.0
"""... and further than this many times the triangle's spread between those cameras (the median distance of
their colours from their median: a triangle whose look varies from view to view, as a crate's inside
does with its shadows, proves nothing)."""
MIN_OTHER_CAMERAS = 2
"""A triangle's look elsewhere needs this many other cameras (one other camera may itself be hidden)."""
STANDING_TOUCH_PX = 2
"""Such pixels count only in components that reach within this many working pixels of the instance's
outline: what stands in front of an object crosses its outline, a shadow inside a crate does not (without
it, 3.7 % of the clean instances of cam01-04 were flagged)."""
STANDING_CHROMA = 1.0
"""Issue 15, session 9: a pixel shows something standing also when its background is further than
STANDING_TOL from the look elsewhere by this many times the residual's spread over the channels (max - min
after the best gain: grey against tan differs in hue more than in brightness; where the forklift is parked
before box_2 in cam07 of the occluders studio, a background of (89, 95, 95) BGR against box_2's look
elsewhere (86, 104, 115) is 11.1 off, its residual's spread 19.9), provided that some frame's photo there
shows the objects as the other cameras see them (within OBJECT_TOL, the spread counted alike). Without that
proviso the hue test flagged all 20 views of klt_3 in cam04 (3.7 % of cam01-04's clean instances): cam04
sees a side of it paler and greyer than the others do in every frame; what stands in front of an object
came or goes while the camera looked. On the occluders studio's held-out cam05-08 (cam01-04 have no
standing occluder, so they only say that it is harmless: 0.0 % flagged at 0.8 and 1.0), mean IoU of the
hidden instances: 0 0.7490, 0.8 0.7635, 1.0 0.7642 (a fast loop that reproduces benchmarks/occluders.py's
figures)."""
STANDING_CHUNK = 1 << 21
""":func:`standing_map` takes its medians over the frames on at most this many (frame, pixel) pairs at a time
(16 bytes each, 28 with the photos: 56 MiB), whatever the number of frames and standing pixels."""


def working_scale(width: int) -> float:
    """The working resolution's scale for an image ``width`` px wide."""
    return SCALE if width >= WIDE_PX else 1.0


def scaled_camera(camera: Camera, scale: float) -> Camera:
    """``camera`` resampled by ``scale`` (pixel centres kept: ``x' = (x + 0.5) s - 0.5``), distortion unchanged."""
    K = np.array(camera.K, dtype=np.float64)
    K[:2, :2] *= scale
    K[:2, 2] = (K[:2, 2] + 0.5) * scale - 0.5
    return camera.with_(K=K, width=max(1, int(round(camera.width * scale))),
                        height=max(1, int(round(camera.height * scale))))


def _blur(img: np.ndarray) -> np.ndarray:
    return cv2.blur(img, (3, 3))


@dataclass(frozen=True, eq=False)
class FrameObjects:
    """One frame at the working resolution: the front-most tracked object per pixel and its triangle.

    Attributes:
        index: (h, w) int16, position of the object in ``names`` (-1: none).
        face: (h, w) int32, the triangle (row of the object's mesh faces), -1 where none.
        names: the instances rasterised, in order.
    """

    index: np.ndarray
    face: np.ndarray
    names: tuple


def rasterize_objects(camera: Camera, meshes: Sequence[Mesh], T_cam_objs: Sequence[np.ndarray],
                      names: Sequence[str]) -> FrameObjects:
    """The front-most of ``meshes`` (model frame, mm) at ``T_cam_objs`` (model -> OpenCV camera) per pixel
    of ``camera`` (the working camera, with distortion)."""
    H, W = camera.height, camera.width
    zbuf = np.full((H, W), np.inf)
    index = np.full((H, W), -1, np.int16)
    face = np.full((H, W), -1, np.int32)
    for i, (mesh, T) in enumerate(zip(meshes, T_cam_objs, strict=True)):
        win = face_window(camera, mesh, T)
        if win is None:
            continue
        x0, y0, d, f = win
        sl = (slice(y0, y0 + d.shape[0]), slice(x0, x0 + d.shape[1]))
        closer = d < zbuf[sl]
        zbuf[sl][closer] = d[closer]
        index[sl][closer] = i
        face[sl][closer] = f[closer]
    return FrameObjects(index, face, tuple(names))


@dataclass
class Appearance:
    """Colour observations of one object's triangles: per view, the mean colour (BGR) of each triangle seen
    in its interior; :meth:`colours` is the per-triangle median over the views."""

    n_faces: int
    faces: list = field(default_factory=list)
    values: list = field(default_factory=list)

    def add(self, photo: np.ndarray, face: np.ndarray, region: np.ndarray) -> None:
        """Add one view: ``photo (h, w, 3)`` float32, ``face (h, w)`` triangle ids, ``region (h, w) bool`` the
        object's front-most pixels (eroded by a pixel: no mixed edge pixels)."""
        inner = cv2.erode(region.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        f = face[inner]
        if not f.size:
            return
        cnt = np.bincount(f, minlength=self.n_faces)
        seen = np.nonzero(cnt)[0]
        cols = np.stack([np.bincount(f, weights=photo[..., c][inner], minlength=self.n_faces)[seen] / cnt[seen]
                         for c in range(3)], -1)
        self.faces.append(seen)
        self.values.append(cols.astype(np.float32))

    def colours(self) -> tuple[np.ndarray, np.ndarray]:
        """``(colour (F, 3) float32 BGR, known (F,) bool)``: per triangle the median of its views' colours."""
        out = np.zeros((self.n_faces, 3), np.float32)
        known = np.zeros(self.n_faces, bool)
        if not self.faces:
            return out, known
        f = np.concatenate(self.faces)
        v = np.concatenate(self.values)
        cnt = np.bincount(f, minlength=self.n_faces)
        start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        seen = cnt > 0
        mid = (start + (cnt - 1) // 2)[seen]
        for c in range(3):
            order = np.lexsort((v[:, c], f))
            out[seen, c] = v[order, c][mid]
        known[seen] = True
        return out, known


def occluded_mask(photo: np.ndarray, background: np.ndarray, predicted: np.ndarray, known: np.ndarray,
                  region: np.ndarray, bg_known: np.ndarray | None = None,
                  standing: np.ndarray | None = None, elsewhere: tuple | None = None) -> np.ndarray:
    """``(h, w) bool``: pixels of ``region`` where ``photo`` matches neither ``background`` nor the object's
    ``predicted`` colour (where ``known``), cleaned (see the module docstring). Images ``(h, w, 3)``
    float32 BGR at the working resolution, blurred alike. ``bg_known (h, w) bool``: where the background
    is the room's (seen free of tracked objects; elsewhere it is the standing object's own look); there
    a background match counts only within BG_EDGE_PX of the outline (None: everywhere). ``standing (h, w)
    bool`` (:func:`standing_map`): where the background shows something standing in front of the objects;
    in its components that reach the outline (:func:`standing_in_front`) a background match counts for
    nothing and the object's colour is ``elsewhere = (colour (h, w, 3), known (h, w))``, its look from the
    other cameras (None: the background is trusted everywhere)."""
    bg_like = np.abs(photo - background).max(axis=2) <= BACKGROUND_TOL
    if bg_known is not None:  # the true background shows only where the pose is off: along the outline
        inner = cv2.erode(region.astype(np.uint8), np.ones((2 * BG_EDGE_PX + 1,) * 2, np.uint8)) > 0
        bg_like &= ~inner | ~bg_known
    untrusted = None
    if standing is not None:
        untrusted = standing_in_front(standing, region)
        bg_like &= ~untrusted
    obj_like = (_gain_residual(photo, predicted) <= OBJECT_TOL) | ~known
    if untrusted is not None and elsewhere is not None and untrusted.any():
        # this camera's own look of the object is the occluder's there: the object is what the others see
        pe, ke = elsewhere
        obj_like = np.where(untrusted, (_gain_residual(photo, pe) <= OBJECT_TOL) | ~ke, obj_like)
    occ = (region & ~bg_like & ~obj_like).astype(np.uint8)
    if not occ.any():
        return occ.astype(bool)
    raw = occ
    occ = cv2.morphologyEx(occ, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(occ, connectivity=8)
    small = np.nonzero(stats[:, cv2.CC_STAT_AREA] < MIN_AREA_PX)[0]
    occ[np.isin(lab, small[small > 0])] = 0
    if occ.any():
        occ = _take_back(occ, raw)
    near = cv2.morphologyEx(occ, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (CLOSE_PX,) * 2))
    wide = cv2.morphologyEx(occ, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (CLOSE_BG_PX,) * 2))
    return (wide > 0) & ((near > 0) | ~obj_like) & region


def _take_back(kept: np.ndarray, raw: np.ndarray) -> np.ndarray:
    """``kept`` (uint8: what survived the opening) grown to the whole connected components of ``raw`` (the
    occluded pixels before it) that it touches: the thin parts of the thing in front (an arm, a mast seen
    edge on, the strip where it crosses the object's outline) that the opening took from a body it kept.
    Issue 15, session 9, on the occluders studio (fast loop): hidden instances 0.7913 -> 0.8063 (cam01-04
    0.8354 -> 0.8424, held out 0.7642 -> 0.7841; missed pixels 28.9k -> 23.6k, wrongly removed 8.9k ->
    10.5k), clean instances flagged 0.1 % -> 0.8 % (cam01-04 0.0 -> 1.1 %), their IoU -0.0003. Variants that
    took back only 1-2 px of the outline's ring, or grew by 1-2 px: 0.795-0.803."""
    _, lab = cv2.connectedComponents(raw, connectivity=8, ltype=cv2.CV_32S)
    keep = np.unique(lab[kept > 0])
    return np.isin(lab, keep[keep > 0]).astype(np.uint8)


def standing_in_front(standing: np.ndarray, region: np.ndarray) -> np.ndarray:
    """``(h, w) bool``: the components of ``standing & region`` that reach within STANDING_TOUCH_PX of the
    region's outline."""
    comp = (standing & region).astype(np.uint8)
    if not comp.any():
        return comp.astype(bool)
    inner = cv2.erode(region.astype(np.uint8), np.ones((2 * STANDING_TOUCH_PX + 1,) * 2, np.uint8),
                      borderValue=0) > 0
    n, lab = cv2.connectedComponents(comp, connectivity=8)
    hit = np.unique(lab[region & ~inner])
    return np.isin(lab, hit[hit > 0])


def looks_elsewhere(per_camera: dict) -> dict:
    """``camera -> (colour (F, 3) float32, known (F,) bool, spread (F,) float32)`` for one object: per triangle
    the median of the OTHER cameras' colours (each camera's median over its own views), known where at least
    MIN_OTHER_CAMERAS others saw it, and the median distance (largest channel) of their colours from it."""
    cams = sorted(per_camera)
    cols = [per_camera[c].colours() for c in cams]
    stack = np.stack([np.where(k[:, None], c, np.nan) for c, k in cols])  # (C, F, 3)
    out = {}
    for j, cam in enumerate(cams):
        others = np.delete(stack, j, axis=0)
        n = np.isfinite(others[..., 0]).sum(0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(others, 0) if len(others) else np.full(stack.shape[1:], np.nan)
            spread = np.nanmedian(np.abs(others - med[None]).max(2), 0) if len(others) else med[:, 0]
        known = n >= MIN_OTHER_CAMERAS
        out[cam] = (np.nan_to_num(med).astype(np.float32), known, np.nan_to_num(spread).astype(np.float32))
    return out


def _gain_residual(x: np.ndarray, pred: np.ndarray, chroma: float = 0.0) -> np.ndarray:
    """Largest channel of ``r = |x - g pred|`` at the best gain ``g`` in GAIN_RANGE (least squares, clipped);
    with ``chroma`` > 0 at least ``chroma`` x the spread of ``r`` over the channels (max - min: a difference of
    hue that a brightness offset does not explain)."""
    num = (x * pred).sum(axis=-1)
    den = np.maximum((pred * pred).sum(axis=-1), 1e-6)
    gain = np.clip(num / den, *GAIN_RANGE)[..., None]
    r = x - gain * pred
    out = np.abs(r).max(axis=-1)
    if chroma > 0:
        out = np.maximum(out, chroma * (r.max(axis=-1) - r.min(axis=-1)))
    return out


def standing_map(background: np.ndarray, bg_known: np.ndarray, rasters: list, elsewhere: dict,
                 chunk: int | None = None, photos: list | None = None) -> np.ndarray:
    """``(h, w) bool``: pixels covered by tracked objects in every frame (``~bg_known``) where the camera's
    background (the median of all frames) disagrees with the median over the frames of what the objects there
    look like from the other cameras (``elsewhere``: name -> (colour, known, spread), as :func:`looks_elsewhere`
    gives them): further than STANDING_TOL after the best gain; or, given the camera's ``photos`` (the frames
    of ``rasters``, blurred), further than that by STANDING_CHROMA x the residual's spread over the channels (a
    grey occluder before a tan box differs in hue more than in brightness) where some frame's photo shows the
    objects there as the other cameras see them (within OBJECT_TOL, hue counted alike): the thing in front
    came or went, it is not the way this camera sees the object. The medians are taken
    over at most ``chunk`` (frame, pixel) pairs at a time (default STANDING_CHUNK): the result does not
    depend on it, the memory does not grow with frames x pixels."""
    anyobj = np.logical_or.reduce([r.index >= 0 for r in rasters])
    idx = np.flatnonzero(~bg_known.ravel() & anyobj.ravel())
    out = np.zeros(bg_known.shape, bool)
    if not idx.size:
        return out
    step = max(1, (STANDING_CHUNK if chunk is None else chunk) // len(rasters))
    flat = out.ravel()
    bg = background.reshape(-1, 3)
    for s in range(0, idx.size, step):
        part = idx[s:s + step]
        preds, spreads = _looks_over_frames(rasters, elsewhere, part)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            pb, sp = np.nanmedian(preds, 0), np.nanmedian(spreads, 0)
        ok = np.isfinite(pb[:, 0])
        b = bg[part[ok]].astype(np.float32)
        tol = np.maximum(STANDING_TOL, STANDING_SPREAD * sp[ok])
        st = _gain_residual(b, pb[ok]) > tol
        if photos is not None and STANDING_CHROMA > 0:
            seen = np.stack([p.reshape(-1, 3)[part[ok]] for p in photos]).astype(np.float32)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                seen = np.nanmin(_gain_residual(seen, preds[:, ok], STANDING_CHROMA), 0) <= OBJECT_TOL
            st |= (_gain_residual(b, pb[ok], STANDING_CHROMA) > tol) & seen
        flat[part[ok]] = st
    return cv2.morphologyEx(out.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0


def _looks_over_frames(rasters: list, elsewhere: dict, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(colour (T, n, 3), spread (T, n))`` at the flat pixel indices ``idx``: in each frame the look elsewhere
    (and its spread) of the triangle that the frame's front-most object shows there (NaN where not known)."""
    preds = np.full((len(rasters), idx.size, 3), np.nan, np.float32)
    spreads = np.full((len(rasters), idx.size), np.nan, np.float32)
    for t, r in enumerate(rasters):
        oi, fi = r.index.ravel()[idx], r.face.ravel()[idx]
        for i, name in enumerate(r.names):
            if name not in elsewhere:
                continue
            col, known, spread = elsewhere[name]
            sel = np.nonzero(oi == i)[0]
            sel = sel[known[fi[sel]]]
            preds[t, sel] = col[fi[sel]]
            spreads[t, sel] = spread[fi[sel]]
    return preds, spreads


def without_slivers(visible: np.ndarray, scale: float) -> np.ndarray:
    """``visible (h, w) bool`` (output pixels) without its components that an erosion by one working pixel
    (a square of ``2 round(1 / scale) + 1`` output pixels) takes whole: what the removal leaves of a flagged
    instance along its outline and the occluder's edge, where neither the pose nor the detection is sure of
    a pixel. Issue 15, session 8: an instance hidden whole kept 5-80 such pixels of 400-900 (IoU 0 with its
    empty true mask); on the occluders studio hidden instances went 0.747 -> 0.782 (cam01-04 0.784 -> 0.836,
    held out 0.724 -> 0.749, those under 20 true pixels 0.03 -> 0.26)."""
    if not visible.any():
        return visible
    k = 2 * max(1, int(round(1.0 / scale))) + 1
    core = cv2.erode(visible.astype(np.uint8), np.ones((k, k), np.uint8), borderValue=0) > 0
    _, lab = cv2.connectedComponents(visible.astype(np.uint8), connectivity=8)
    keep = np.unique(lab[core])
    return np.isin(lab, keep[keep > 0])


def refine_band(found: np.ndarray, visible: np.ndarray, photo: np.ndarray, scale: float) -> np.ndarray:
    """``found (h, w) bool`` (an instance's detected occluded pixels on the output image, carried from the
    working resolution) with the pixels of its edge band decided again at full resolution: within
    ``round(1 / scale)`` output pixels of the edge between found and not found (one working pixel), inside
    ``visible``, a pixel is occluded when its colour in ``photo (h, w, 3)`` (the full-resolution photo on the
    same pixels, sharp) is nearer (largest channel) to the mean colour of the surely occluded pixels around
    it (found, further than the band from the edge, within BAND_REF_PX) than to that of the surely visible
    ones; a band pixel with no such pixels of both kinds around it keeps its decision. The cost grows with
    the band, not the image: only the band's bounding box is filtered."""
    b = max(1, int(round(BAND_WORKING_PX / scale)))
    ring = np.ones((2 * b + 1,) * 2, np.uint8)
    f8 = found.astype(np.uint8)
    grown = cv2.dilate(f8, ring) > 0
    band = visible & grown & ~(cv2.erode(f8, ring, borderValue=1) > 0)
    if not band.any():
        return found
    sure_occ = found & ~band
    sure_vis = visible & ~grown
    ys, xs = np.nonzero(band)
    r = BAND_REF_PX + b
    y0, x0 = max(ys.min() - r, 0), max(xs.min() - r, 0)
    y1, x1 = min(ys.max() + r + 1, found.shape[0]), min(xs.max() + r + 1, found.shape[1])
    sl = (slice(y0, y1), slice(x0, x1))
    p = photo[sl].astype(np.float32)
    k = (2 * r + 1,) * 2

    def local_mean(sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = cv2.boxFilter(sel.astype(np.float32), -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
        s = cv2.boxFilter(p * sel[..., None], -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
        return s / np.maximum(w, 1e-6)[..., None], w > 0.5

    m_occ, n_occ = local_mean(sure_occ[sl])
    m_vis, n_vis = local_mean(sure_vis[sl])
    d_occ = np.abs(p - m_occ).max(-1)
    d_vis = np.abs(p - m_vis).max(-1)
    bw = band[sl]
    decide = bw & n_occ & n_vis
    out = found.copy()
    out[sl][decide] = (d_occ < d_vis)[decide]
    return out


@dataclass(frozen=True, eq=False)
class OccludedMap:
    """A frame's detected occluders at the working resolution: ``label (h, w) uint8`` is 1 + the position in
    ``names`` of the instance whose visible pixel is hidden there, 0 elsewhere; ``scale`` the working
    resolution's scale of the raw image."""

    label: np.ndarray
    names: tuple
    scale: float


def occluded_pixels(occ: OccludedMap, name: str, x0: int, y0: int, shape: tuple, raw_xy: tuple | None
                    ) -> np.ndarray:
    """``(h, w) bool``: where the output-image window at ``(x0, y0)`` of ``shape`` lies on pixels detected as
    hiding instance ``name``. ``raw_xy``: the output -> raw pixel maps (``Camera.undistort_maps``), None when
    the output image is the raw one."""
    h, w = shape
    if name not in occ.names or h == 0 or w == 0:
        return np.zeros(shape, bool)
    k = occ.names.index(name) + 1
    if raw_xy is None:
        ys, xs = np.mgrid[y0:y0 + h, x0:x0 + w].astype(np.float32)
    else:
        xs, ys = raw_xy[0][y0:y0 + h, x0:x0 + w], raw_xy[1][y0:y0 + h, x0:x0 + w]
    lh, lw = occ.label.shape
    u = np.rint((xs + 0.5) * occ.scale - 0.5).astype(np.int64)
    v = np.rint((ys + 0.5) * occ.scale - 0.5).astype(np.int64)
    inside = (u >= 0) & (u < lw) & (v >= 0) & (v < lh)
    out = np.zeros(shape, bool)
    out[inside] = occ.label[v[inside], u[inside]] == k
    return out


@dataclass(frozen=True, eq=False)
class FrameInput:
    """One frame to examine: a key, its camera's name, the working camera, a loader of the photo at the
    working resolution (``() -> (h, w, 3) uint8 BGR`` or None when unreadable) and the instances with their
    meshes and ``T_cam_obj``, and the working camera's scale of the raw image."""

    key: object
    camera: str
    work_camera: Camera
    load: Callable[[], np.ndarray | None]
    names: tuple
    meshes: tuple
    T_cam_objs: tuple
    scale: float = SCALE


def _background(photos: list, rasters: list) -> tuple[np.ndarray, np.ndarray]:
    """``(image (h, w, 3) uint8, known (h, w) bool)``: one camera's
    :func:`~multilog_bpy.evidence.build_background` image and where it was seen free of tracked objects,
    computed only in the box of the pixels that any frame's objects cover (the detection looks nowhere else;
    zero and False outside). Cover masks: the objects' silhouettes grown by COVER_MARGIN_PX."""
    grow = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * COVER_MARGIN_PX + 1,) * 2)
    covered = [cv2.dilate((r.index >= 0).astype(np.uint8), grow) > 0 for r in rasters]
    out = np.zeros_like(photos[0])
    known = np.zeros(out.shape[:2], bool)
    ys, xs = np.nonzero(np.logical_or.reduce(covered))
    if not ys.size:
        return out, known
    sl = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
    model = build_background([p[sl] for p in photos], [c[sl] for c in covered])
    out[sl] = model.image
    known[sl] = model.valid(1)
    return out, known


@dataclass
class _Observed:
    """What :func:`detect_occluders` learns from the photos before it looks at any frame: per camera
    ``(background, bg_known, rasters, photos)``, per object and camera its :class:`Appearance`, and the
    frames read ``(frame, blurred photo, raster, camera)``."""

    cams: dict
    per_cam: dict
    kept: list

    def standing(self, elsewhere: dict) -> dict:
        """``camera -> standing_map`` (``elsewhere``: name -> :func:`looks_elsewhere`)."""
        return {cam: standing_map(bg, bg_known, rasters, {n: e[cam] for n, e in elsewhere.items() if cam in e},
                                  photos=photos)
                for cam, (bg, bg_known, rasters, photos) in self.cams.items()}


def _observe(frames: Sequence[FrameInput]) -> _Observed:
    by_cam: dict[str, list[FrameInput]] = {}
    for fr in frames:
        by_cam.setdefault(fr.camera, []).append(fr)
    per_cam: dict[str, dict[str, Appearance]] = {}
    kept: list[tuple[FrameInput, np.ndarray, FrameObjects, str]] = []
    cams = {}
    for cam in sorted(by_cam):
        photos, rasters, used = [], [], []
        for fr in by_cam[cam]:
            img = fr.load()
            if img is None:
                continue
            photos.append(_blur(img))
            rasters.append(rasterize_objects(fr.work_camera, fr.meshes, fr.T_cam_objs, fr.names))
            used.append(fr)
        if not photos:
            continue
        bg, bg_known = _background(photos, rasters)
        for fr, img, r in zip(used, photos, rasters, strict=True):
            pf = img.astype(np.float32)
            for i, (name, mesh) in enumerate(zip(fr.names, fr.meshes, strict=True)):
                look = per_cam.setdefault(name, {}).setdefault(cam, Appearance(len(mesh.faces)))
                look.add(pf, r.face, r.index == i)
        cams[cam] = (bg, bg_known, rasters, photos)
        kept.extend((fr, img, r, cam) for fr, img, r in zip(used, photos, rasters, strict=True))
    return _Observed(cams, per_cam, kept)


def standing_maps(frames: Sequence[FrameInput]) -> dict:
    """``camera -> (h, w) bool``: each camera's :func:`standing_map` as :func:`detect_occluders` computes it."""
    obs = _observe(frames)
    return obs.standing({name: looks_elsewhere(pc) for name, pc in obs.per_cam.items()})


def detect_occluders(frames: Sequence[FrameInput]) -> dict:
    """``key -> OccludedMap`` (frames whose photo could not be read are left out): background per camera,
    appearance per instance over all frames, then each frame's occluded pixels (module docstring)."""
    obs = _observe(frames)
    colours = {}
    for name, pc in obs.per_cam.items():
        allv = Appearance(next(iter(pc.values())).n_faces)
        for a in pc.values():
            allv.faces += a.faces
            allv.values += a.values
        colours[name] = allv.colours()
    elsewhere = {name: looks_elsewhere(pc) for name, pc in obs.per_cam.items()}
    standing = obs.standing(elsewhere)
    out = {}
    for fr, img, r, cam in obs.kept:
        bg, bg_known = obs.cams[cam][:2]
        st = standing[cam]
        label = np.zeros(r.index.shape, np.uint8)
        for i, name in enumerate(fr.names):
            ys, xs = np.nonzero(r.index == i)
            if not ys.size:
                continue
            sl = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
            region = r.index[sl] == i
            col, known = colours[name]
            ecol, eknown, _ = elsewhere[name][cam]
            fi = np.where(region, r.face[sl], 0)
            occ = occluded_mask(img[sl].astype(np.float32), bg[sl].astype(np.float32), col[fi],
                                known[fi] & region, region, bg_known[sl], st[sl],
                                (ecol[fi], eknown[fi] & region))
            label[sl][occ] = i + 1
        out[fr.key] = OccludedMap(label, fr.names, fr.scale)
    return out
