"""The smooth tuning objective: objects' occluding contours against edges, fitted by Gauss-Newton.

For one camera and many images at once. Each image (:class:`ContourImage`) has a camera-clock time, the
objects to place in it and its evidence terms (:class:`EdgeTerm`): an :class:`~multilog_bpy.evidence.EdgeMap`
to compare with, a weight, optionally where in the image it applies (``valid``) and which objects it scores.

* **masks**: one term per hand mask: the mask's boundary (holes filled, as annotators draw), scoring only
  its object;
* **photos**: the photo's sub-pixel edges (every object; its object edges by default,
  :mod:`~multilog_bpy.evidence.object_edges`), and the boundary of its foreground against the
  background model, where that is known (weight 0.5).

The residuals, for a camera at ``T_mocap_cam`` and a clock offset: the objects are posed at ``t_cam_s +
clock_offset_s``, sample points on their occluding contours (:mod:`multilog_bpy.evidence.contours`) that are
visible on the outline of the image's union silhouette are projected with the camera's distortion, and each
point's signed distance to the line of its nearest edge point is a residual (px; a point with no edge point
within ``max_px`` counts ``max_px``, without gradient). The points are chosen at a pose and kept while
:func:`fit_contours` runs Gauss-Newton steps (``scipy.optimize.least_squares``, Cauchy loss: far residuals
from untracked occluders, shadows or texture hardly count), then chosen again at the new pose (an ICP
loop); images whose median residual is far above the others' are down-weighted between rounds.

Parameters: the 7-vector correction of :mod:`.search` (mm, deg, ms; translation as an orbit about the
objects' centre), so results compare with the pattern search's.
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from ..camera import Camera
from ..errors import InputError
from ..evidence.contours import FineSilhouettes, on_outline, outline_band, visible_on_outline
from ..evidence.edges import EdgeMap, pixel_of
from ..evidence.scores import cauchy_cost
from ..evidence.session import SceneObject, paste_silhouette, scaled_shape
from ..mocap.sync import tried_instants_s
from ..transforms import invert_T
from .search import apply_correction, objects_centre_cam_mm
from .silhouette import Projector, project_triangles, triangles_bbox

log = logging.getLogger(__name__)

BAND_SCALE = 0.5
"""Without ``fine_outline`` (the photos' plain edges), visibility is decided on the union silhouette
rasterised at this scale: a contour point counts as on the outline within one coarse pixel (2 px), at a
quarter of the cost."""
@dataclass(frozen=True, eq=False)
class EdgeTerm:
    """One evidence term of an image.

    Attributes:
        edges: what the contours are compared with.
        weight: the term's weight (residuals are multiplied by its square root).
        valid: (H, W) bool, where the term applies (a point elsewhere has no residual in it), or None.
        objects: names of the objects it scores (None: every object of the image).
        outward: the edges bound regions (hand masks, foreground) and their normals point out of them: a
            uniform dilation of the regions (an annotator who draws a little outside the object, a
            foreground threshold) is fitted as one offset (px) over all such terms, so it cannot pull
            the camera closer.
    """

    edges: EdgeMap
    weight: float = 1.0
    valid: np.ndarray | None = None
    objects: frozenset | None = None
    outward: bool = False


@dataclass(frozen=True, eq=False)
class ContourImage:
    """One image's part of the objective: ``image`` (its path or id), ``t_cam_s`` (s), the ``objects``
    placed in it (names), its ``terms``, ``fill_holes`` (silhouettes with enclosed holes filled, for
    hand masks), ``fine_outline`` (how visible contour points are chosen, see :meth:`ContourObjective.select`)
    and ``t_exact_s`` (a hardware-triggered image's mocap instant, which no tried clock offset moves:
    ``mocap.sync.tried_instants_s``; NaN: posed at ``t_cam_s + offset``)."""

    image: str
    t_cam_s: float
    objects: tuple
    terms: tuple
    fill_holes: bool = False
    fine_outline: bool = False
    t_exact_s: float = float("nan")


@dataclass(frozen=True, eq=False)
class Selection:
    """Contour points chosen at one pose, flat.

    Attributes:
        groups: ``(image index, object name)`` per group of points.
        points_mm: (N, 3) float64, model-frame points (mm); ``group (N,) int64`` their group;
            ``tangent (N, 2)`` the unit image direction of the contour edge each lies on (at the pose chosen).
        row_point, row_term, row_image: (R,) int64, one residual row per point and term that scores it:
            the point, the term (index into ``terms``), the image; rows are sorted by term.
        terms: ``(image index, term index)`` of each term used.
        term_slices: (len(terms) + 1,) int64, the rows of term k are ``term_slices[k]:term_slices[k+1]``.
    """

    groups: tuple
    points_mm: np.ndarray
    group: np.ndarray
    tangent: np.ndarray
    row_point: np.ndarray
    row_term: np.ndarray
    row_image: np.ndarray
    terms: tuple
    term_slices: np.ndarray

    @property
    def n_points(self) -> int:
        return int(len(self.points_mm))

    @property
    def n_rows(self) -> int:
        return int(len(self.row_point))


@dataclass(frozen=True)
class ContourScore:
    """How well the contours agree with the edges at one pose.

    Attributes:
        robust_rms_px: ``sqrt(2 * mean Cauchy loss)`` over every residual (px; the RMS for residuals well
            under ``scale_px``, growing only logarithmically for outliers); lower is better.
        median_px: median |residual| of the points that found an edge point.
        inlier_fraction: share of residuals that found an edge point within ``max_px``.
        n_residuals: residuals scored.
    """

    robust_rms_px: float
    median_px: float
    inlier_fraction: float
    n_residuals: int


class ContourObjective:
    """Contour-to-edge residuals of one camera over many images (see module).

    Args:
        camera: intrinsics.
        images: the :class:`ContourImage` s.
        objects: name -> :class:`~multilog_bpy.evidence.session.SceneObject` for every object named.
        max_gap_s: longest mocap gap interpolated across.
        step_px: spacing of contour points (px).
        max_points: at most this many points per object and image (evenly thinned).
        max_px: a point with no edge point this close has residual ``max_px`` (px).
        scale_px: the Cauchy loss's scale (px).
        max_angle_deg: an edge point matches a contour point only where the edge runs within this angle of
            the contour (oriented chamfer: a texture line across an outline is no match).
    """

    def __init__(self, camera: Camera, images, objects: dict, *, max_gap_s: float = 0.05, step_px: float = 2.0,
                 max_points: int = 150, max_px: float = 8.0, scale_px: float = 1.0, max_angle_deg: float = 30.0):
        self.camera = camera
        self.images = tuple(images)
        missing = sorted({n for im in self.images for n in im.objects} - set(objects))
        if missing:
            raise InputError(f"camera {camera.name!r}: images name unknown object(s) {', '.join(missing)}")
        self.objects = dict(objects)
        self.max_gap_s = float(max_gap_s)
        self.step_px = float(step_px)
        self.max_points = int(max_points)
        self.max_px = float(max_px)
        self.scale_px = float(scale_px)
        self.max_angle_deg = float(max_angle_deg)
        self.max_sin = float(np.sin(np.radians(max_angle_deg)))
        self.projector = Projector.for_camera(camera)
        self.image_weights = np.ones(len(self.images))
        self.offset_px = 0.0
        self.n_evaluations = 0
        self._cache: OrderedDict = OrderedDict()

    def __len__(self) -> int:
        return len(self.images)

    @property
    def has_outward(self) -> bool:
        """Whether any term is ``outward`` (then :func:`fit_contours` fits :attr:`offset_px`)."""
        return any(t.outward for im in self.images for t in im.terms)

    @property
    def observations(self) -> tuple:
        """The images (what :func:`~.objective.split_holdout` splits: ``.image`` and ``.t_cam_s``)."""
        return self.images

    def subset(self, indices) -> "ContourObjective":
        """The objective over some of the images (same camera, objects and settings)."""
        sub = ContourObjective(self.camera, [self.images[i] for i in indices], self.objects,
                               max_gap_s=self.max_gap_s, step_px=self.step_px, max_points=self.max_points,
                               max_px=self.max_px, scale_px=self.scale_px, max_angle_deg=self.max_angle_deg)
        sub.image_weights = self.image_weights[list(indices)].copy()
        sub.offset_px = self.offset_px
        return sub

    @contextmanager
    def unweighted(self):
        """Within it every image weighs 1 (scores are unweighted)."""
        saved = self.image_weights
        self.image_weights = np.ones(len(self.images))
        try:
            yield self
        finally:
            self.image_weights = saved

    # -- poses ----------------------------------------------------------------------------------------------
    def image_poses(self, clock_offset_s: float) -> list[dict]:
        """Per image, object name -> ``T_mocap_obj (4, 4)`` mm of the objects with a valid pose at
        ``t_cam_s + clock_offset_s`` (a hardware-triggered image at ``t_exact_s``; cached per offset)."""
        key = float(clock_offset_s)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        out: list[dict] = [{} for _ in self.images]
        by_obj: dict = {}
        for i, im in enumerate(self.images):
            for n in im.objects:
                by_obj.setdefault(n, []).append(i)
        t = tried_instants_s([im.t_cam_s for im in self.images], key, [im.t_exact_s for im in self.images])
        for n, idx in by_obj.items():
            T, ok = self.objects[n].poses(t[idx], self.max_gap_s)
            for j, i in enumerate(idx):
                if ok[j]:
                    out[i][n] = T[j]
        self._cache[key] = out
        if len(self._cache) > 64:
            self._cache.popitem(last=False)
        return out

    def object_poses(self, clock_offset_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Every (image, object) pose ``(K, 4, 4)`` mm (NaN where invalid) and ``valid (K,)``: the shape
        :func:`~.search.objects_centre_cam_mm` reads."""
        poses = self.image_poses(clock_offset_s)
        T, ok = [], []
        for im, p in zip(self.images, poses, strict=True):
            for n in im.objects:
                T.append(p.get(n, np.full((4, 4), np.nan)))
                ok.append(n in p)
        return (np.array(T).reshape(-1, 4, 4), np.array(ok, dtype=bool))

    # -- silhouettes and point selection --------------------------------------------------------------------
    def union_silhouette(self, i: int, T_mocap_cam: np.ndarray, clock_offset_s: float, scale: float = 1.0
                         ) -> np.ndarray:
        """``(h, w) bool``: the union of image i's objects' silhouettes (holes filled when the image
        says), at ``scale`` of the image (:func:`~multilog_bpy.evidence.session.paste_silhouette`)."""
        T_cam_mocap = invert_T(T_mocap_cam)
        canvas = np.zeros(scaled_shape(self.camera, scale), bool)
        for n, T in self.image_poses(clock_offset_s)[i].items():
            paste_silhouette(canvas, self.projector, self.objects[n].mesh, T_cam_mocap @ T, scale=scale,
                             fill_holes=self.images[i].fill_holes)
        return canvas

    def _project(self, pts_mm: np.ndarray, T_cam_obj: np.ndarray) -> np.ndarray:
        p = pts_mm @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
        uv = np.full((len(p), 2), np.nan)
        front = p[:, 2] > 1.0
        if front.any():
            uv[front] = self.projector.project(p[front])
        return uv

    def select(self, T_mocap_cam: np.ndarray, clock_offset_s: float) -> Selection:
        """Visible occluding-contour points of every image's objects at this camera pose and clock.

        Visible: on the outline of the image's union silhouette. For an image with ``fine_outline`` (hand
        masks) within ``OUTLINE_TOL_PX`` of it, the union rasterised ``OUTLINE_SUPERSAMPLE`` times finer
        (:func:`~multilog_bpy.evidence.contours.on_outline`): contours a pixel inside it (a crate's walls
        under its rim, ribs) have no mask edge and pulled the fit (baseline demo, masks, from the paper
        calibration: 0.35 -> 0.24 px mean); the photos' object edges
        (:mod:`~multilog_bpy.evidence.object_edges`) take it too. Else within one pixel of the union
        rasterised at :data:`BAND_SCALE` (2 px): the photos' plain edges (``object_edges=False``), whose
        inward bias beside the dark crates that band's own bias partly cancels (the fine outline on them:
        0.226 -> 0.327 px mean on the same demo; docs/tuning.md)."""
        T_cam_mocap = invert_T(T_mocap_cam)
        shape = (self.camera.height, self.camera.width)
        groups, pts_all, grp_all, tan_all = [], [], [], []
        rows: dict = {}  # (image, term) -> list of point index arrays
        n = 0
        for i, im in enumerate(self.images):
            poses = self.image_poses(clock_offset_s)[i]
            if not poses:
                continue
            T_cam = {name: T_cam_mocap @ T for name, T in poses.items()}
            fine = band = None
            if im.fine_outline:
                tris = {name: project_triangles(self.projector, self.objects[name].mesh, T)
                        for name, T in T_cam.items()}
                fine = FineSilhouettes(tris, {name: triangles_bbox(t) for name, t in tris.items()}, shape,
                                       fill_holes=im.fill_holes)
            else:
                band = outline_band(self.union_silhouette(i, T_mocap_cam, clock_offset_s, BAND_SCALE), 1)
            for name, T_cam_obj in T_cam.items():
                obj: SceneObject = self.objects[name]
                e = obj.contour.contour_edges(T_cam_obj)
                if not len(e):
                    continue
                ends = self._project(obj.contour.vertices_mm[obj.contour.edges[e].reshape(-1)], T_cam_obj)
                ends = ends.reshape(-1, 2, 2)
                length = np.linalg.norm(ends[:, 0] - ends[:, 1], axis=1)
                pts, src = obj.contour.sample(e, length, self.step_px)
                d = ends[:, 1] - ends[:, 0]
                tan = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
                tan = tan[np.searchsorted(e, src)]
                uv = self._project(pts, T_cam_obj)
                if fine is not None:
                    vis = np.isfinite(uv).all(1) & (uv[:, 0] > -0.5) & (uv[:, 1] > -0.5) \
                        & (uv[:, 0] < shape[1] - 0.5) & (uv[:, 1] < shape[0] - 0.5)
                    vis[vis] = on_outline(uv[vis], fine)
                else:
                    assert band is not None
                    vis = visible_on_outline((uv + 0.5) * BAND_SCALE - 0.5, band)
                pts, tan = pts[vis], tan[vis]
                if len(pts) > self.max_points:
                    keep = np.linspace(0, len(pts) - 1, self.max_points).round().astype(np.int64)
                    pts, tan = pts[keep], tan[keep]
                if not len(pts):
                    continue
                idx = np.arange(n, n + len(pts))
                for j, term in enumerate(im.terms):
                    if term.objects is None or name in term.objects:
                        rows.setdefault((i, j), []).append(idx)
                pts_all.append(pts)
                tan_all.append(tan)
                grp_all.append(np.full(len(pts), len(groups), np.int64))
                groups.append((i, name))
                n += len(pts)
        terms = tuple(sorted(rows))
        row_point = [np.concatenate(rows[k]) for k in terms]
        counts = np.array([len(r) for r in row_point], dtype=np.int64)
        rp = np.concatenate(row_point) if row_point else np.zeros(0, np.int64)
        rt = np.repeat(np.arange(len(terms)), counts)
        ri = np.array([terms[k][0] for k in rt], dtype=np.int64) if len(rt) else np.zeros(0, np.int64)
        return Selection(tuple(groups), np.concatenate(pts_all) if pts_all else np.zeros((0, 3)),
                         np.concatenate(grp_all) if grp_all else np.zeros(0, np.int64),
                         np.concatenate(tan_all) if tan_all else np.zeros((0, 2)), rp, rt, ri, terms,
                         np.concatenate([[0], np.cumsum(counts)]).astype(np.int64))

    # -- residuals ------------------------------------------------------------------------------------------
    def project_selection(self, T_mocap_cam: np.ndarray, clock_offset_s: float, selection: Selection
                          ) -> np.ndarray:
        """The selected points projected at a pose: ``(N, 2)`` px (NaN where the object has no valid pose
        or a point is behind the camera)."""
        T_cam_mocap = invert_T(T_mocap_cam)
        poses = self.image_poses(clock_offset_s)
        G = len(selection.groups)
        Tg = np.full((G, 4, 4), np.nan)
        for g, (i, name) in enumerate(selection.groups):
            T = poses[i].get(name)
            if T is not None:
                Tg[g] = T_cam_mocap @ T
        R = Tg[selection.group, :3, :3]
        t = Tg[selection.group, :3, 3]
        pc = np.einsum("nij,nj->ni", R, selection.points_mm) + t
        uv = np.full((len(pc), 2), np.nan)
        with np.errstate(invalid="ignore"):
            front = pc[:, 2] > 1.0
        if front.any():
            uv[front] = self.projector.project(pc[front])
        return uv

    def _rows(self, uv: np.ndarray, selection: Selection, max_px: float):
        """Per residual row: signed distance (px, ``max_px`` where unmatched, 0 where not applicable),
        status (1 / 0 / -1, see :meth:`residuals`), the matched edge normal ``(R, 2)`` and the row weight."""
        R = selection.n_rows
        r = np.zeros(R)
        status = np.full(R, -1, np.int8)
        nrm = np.zeros((R, 2))
        w = np.ones(R)
        outward = np.zeros(R, bool)
        for k, (i, j) in enumerate(selection.terms):
            a, b = selection.term_slices[k], selection.term_slices[k + 1]
            term = self.images[i].terms[j]
            q = uv[selection.row_point[a:b]]
            idx = term.edges.lookup(q)
            ok = idx >= 0
            d = np.zeros((b - a, 2))
            d[ok] = q[ok] - term.edges.points_px[idx[ok]]
            n_k = np.zeros((b - a, 2))
            n_k[ok] = term.edges.normals[idx[ok]]
            rr = np.einsum("ij,ij->i", d, n_k)
            ok &= np.hypot(d[:, 0], d[:, 1]) <= max_px
            # oriented: the edge must run along the contour (its normal across the contour's tangent)
            ok &= np.abs(np.einsum("ij,ij->i", n_k, selection.tangent[selection.row_point[a:b]])) <= self.max_sin
            st = ok.astype(np.int8)
            rr = np.where(ok, rr, max_px)
            if term.valid is not None:  # not applicable there: no residual (0), not counted
                x, y, inside = pixel_of(q, term.valid.shape)
                applies = inside & term.valid[y, x]
                rr = np.where(applies, rr, 0.0)
                st = np.where(applies, st, np.int8(-1))
            if term.outward:
                rr = np.where(st == 1, rr + self.offset_px, rr)
                outward[a:b] = st == 1
            r[a:b] = rr
            status[a:b] = st
            nrm[a:b] = np.where((st == 1)[:, None], n_k, 0.0)
            w[a:b] = np.sqrt(term.weight * self.image_weights[i])
        return r, status, nrm, w, outward

    def residuals(self, T_mocap_cam: np.ndarray, clock_offset_s: float, selection: Selection, *,
                  max_px: float | None = None, with_ok: bool = False):
        """Weighted residuals ``(R,) float64`` px of the selected points at this pose, one per point and
        term that scores it (fixed length for a selection: a point whose object has no valid pose or that
        finds no edge point counts ``max_px``, one where a term does not apply (outside its ``valid``) 0);
        with ``with_ok`` also ``status (R,) int8`` (1: matched an edge point, 0: none within ``max_px``,
        -1: the term does not apply) and the image index of each residual ``(R,) int64``."""
        self.n_evaluations += 1
        max_px = self.max_px if max_px is None else float(max_px)
        uv = self.project_selection(T_mocap_cam, clock_offset_s, selection)
        r, status, _, w, _ = self._rows(uv, selection, max_px)
        if with_ok:
            return r * w, status, selection.row_image
        return r * w

    def score(self, T_mocap_cam: np.ndarray, clock_offset_s: float, *, selection: Selection | None = None
              ) -> ContourScore:
        """:class:`ContourScore` at this pose (points chosen at it unless ``selection`` is given)."""
        sel = self.select(T_mocap_cam, clock_offset_s) if selection is None else selection
        with self.unweighted():  # scores are unweighted
            r, status, _ = self.residuals(T_mocap_cam, clock_offset_s, sel, with_ok=True)
        r, ok = r[status >= 0], status[status >= 0] == 1
        if not len(r):
            return ContourScore(float("inf"), float("inf"), 0.0, 0)
        return ContourScore(robust_rms_px=float(np.sqrt(2 * cauchy_cost(r, self.scale_px))),
                            median_px=float(np.median(np.abs(r[ok]))) if ok.any() else float("inf"),
                            inlier_fraction=float(ok.mean()), n_residuals=int(len(r)))

    def image_scores(self, T_mocap_cam: np.ndarray, clock_offset_s: float) -> np.ndarray:
        """``(n_images,)`` each image's robust RMS (px, as :meth:`score`'s ``robust_rms_px``, points chosen at
        this pose); NaN for an image with no scored point."""
        sel = self.select(T_mocap_cam, clock_offset_s)
        with self.unweighted():
            r, status, where = self.residuals(T_mocap_cam, clock_offset_s, sel, with_ok=True)
        out = np.full(len(self.images), np.nan)
        for i in range(len(self.images)):
            ri = r[(where == i) & (status >= 0)]
            if len(ri):
                out[i] = np.sqrt(2 * cauchy_cost(ri, self.scale_px))
        return out

    def paired_gains(self, T0: np.ndarray, clock0_s: float, T1: np.ndarray, clock1_s: float, *,
                     scale_px: float = 0.5, max_px: float = 3.0) -> np.ndarray:
        """How much better pose 1 fits than pose 0, per (image, object): ``(G,)`` float64, the mean over the
        object's contour points in the image of ``loss(r0) - loss(r1)`` (px^2; Cauchy loss of scale
        ``scale_px``, a point with no edge point within ``max_px`` at ``max_px``), unweighted.

        Paired: the same model points are scored at both poses (the points chosen at each pose, pooled),
        so each difference is the pose's effect on one point, not a change of which points are scored;
        and tight (the sub-pixel residuals decide, a far point weighs little at either pose). :meth:`score`'s
        robust RMS chooses its points anew at each pose and is the root of a mean that the ~20 % of
        points without an edge (texture, occluders, capture 8 px) dominate: on the baseline demo a real
        0.3 px correction of cam03 moved it by 0.007 px, what noise moves it by. Per (image, object),
        the gains' mean over their standard error is the guard's test (``evidence_tune``). Groups without
        a point scored at both poses are left out."""
        sums: dict = {}
        for Ts, cs in ((T0, clock0_s), (T1, clock1_s)):
            sel = self.select(Ts, cs)
            if not sel.n_rows:
                continue
            with self.unweighted():
                r0, s0, _ = self.residuals(T0, clock0_s, sel, max_px=max_px, with_ok=True)
                r1, s1, _ = self.residuals(T1, clock1_s, sel, max_px=max_px, with_ok=True)
            both = (s0 >= 0) & (s1 >= 0)
            d = 0.5 * scale_px ** 2 * (np.log1p((r0[both] / scale_px) ** 2) - np.log1p((r1[both] / scale_px) ** 2))
            g = sel.group[sel.row_point[both]]
            for k, key in enumerate(sel.groups):
                m = g == k
                if m.any():
                    acc = sums.setdefault(key, [0.0, 0])
                    acc[0] += float(d[m].sum())
                    acc[1] += int(m.sum())
        return np.array([v[0] / v[1] for v in sums.values()], dtype=np.float64)


@dataclass(frozen=True, eq=False)
class ContourFitResult:
    """What :func:`fit_contours` found.

    Attributes:
        T_mocap_cam: (4, 4) mm, the fitted pose (the initial one when not accepted).
        clock_offset_s: the fitted clock offset (s).
        correction: (7,) the applied correction (mm, deg, ms; see :mod:`.search`).
        score_before, score_after: :class:`ContourScore` at the initial and the fitted pose.
        accepted: whether the fit improved the score.
        rounds: point re-selections done; n_evaluations: residual evaluations; seconds: wall time.
        note: why not accepted, or "".
        offset_px: the fitted offset of the ``outward`` terms (px; 0 without such terms); both scores
            are computed with it.
    """

    T_mocap_cam: np.ndarray
    clock_offset_s: float
    correction: np.ndarray
    score_before: ContourScore
    score_after: ContourScore
    accepted: bool
    rounds: int
    n_evaluations: int
    seconds: float
    note: str = ""
    image_weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    offset_px: float = 0.0


STAGES = ((2.0, 10.0), (1.0, 5.0))
"""(Cauchy scale px, max_px) per stage of :func:`fit_contours`: wide capture first, then tight."""


def _image_weights(r: np.ndarray, ok: np.ndarray, where: np.ndarray, n_images: int) -> np.ndarray:
    """Down-weight images whose median |residual| (found points) is far above the median image's:
    weight ``min(1, (2 m + 0.5) / m_i)^2`` with ``m`` the median over images."""
    med = np.full(n_images, np.nan)
    for i in range(n_images):
        sel = ok & (where == i)
        if sel.sum() >= 5:
            med[i] = np.median(np.abs(r[sel]))
    if not np.isfinite(med).any():
        return np.ones(n_images)
    limit = 2 * float(np.nanmedian(med)) + 0.5
    w = np.where(np.isfinite(med), np.minimum(1.0, limit / np.maximum(med, 1e-9)) ** 2, 1.0)
    return w


def fit_contours(objective: ContourObjective, T_mocap_cam0: np.ndarray, clock_offset0_s: float, *,
                 tune_clock: bool = True, max_rounds: int = 4, max_nfev: int = 50,
                 tol_px: float = 0.1) -> ContourFitResult:
    """Fit the camera pose (and clock offset) to ``objective``'s evidence from an initial pose.

    With ``outward`` terms (masks) a uniform offset of their regions is fitted too (:class:`EdgeTerm`).
    Stages of :data:`STAGES` (robust scale and capture distance, wide to tight); in each, rounds of:
    choose contour points at the current pose, Gauss-Newton/trust-region steps on them
    (``least_squares``, Cauchy loss, at most ``max_nfev`` evaluations), re-weight images; a stage ends
    when a round moves the contour points by less than ``tol_px`` on average or after ``max_rounds``.
    The result is accepted when its score (:meth:`ContourObjective.score`) is below the initial one.
    """
    t_start = time.perf_counter()
    T0 = np.asarray(T_mocap_cam0, dtype=np.float64)
    n0 = objective.n_evaluations
    before = objective.score(T0, clock_offset0_s)
    pivot = objects_centre_cam_mm(objective, T0, clock_offset0_s)
    n_par = 7 if tune_clock else 6
    n_x = n_par + (1 if objective.has_outward else 0)  # + the outward terms' offset (px)
    x = np.zeros(n_x)
    x_scale = np.append(np.array([10.0, 10.0, 10.0, 0.1, 0.1, 0.1, 10.0])[:n_par], [0.3])[:n_x]
    lo = np.append(np.array([-500.0, -500.0, -500.0, -10.0, -10.0, -10.0, -500.0])[:n_par], [-3.0])[:n_x]
    objective.offset_px = 0.0

    def pose(v):
        p = np.zeros(7)
        p[:n_par] = v[:n_par]
        return apply_correction(T0, clock_offset0_s, p, pivot)

    rounds = 0
    objective.image_weights = np.ones(len(objective))
    for scale, max_px in STAGES:
        for _ in range(max_rounds):
            rounds += 1
            T, off = pose(x)
            sel = objective.select(T, off)
            if sel.n_points < n_par:
                break

            fun, jac = _problem(objective, sel, pose, max_px, n_par)
            res = least_squares(fun, x, jac=jac, loss="cauchy", f_scale=scale, x_scale=x_scale,
                                max_nfev=max_nfev, bounds=(lo, -lo), method="trf")
            T1, off1 = pose(res.x)
            # how far the contour points moved (px): the round's step
            uv0 = objective.project_selection(T, off, sel)
            uv1 = objective.project_selection(T1, off1, sel)
            ok = np.isfinite(uv0).all(1) & np.isfinite(uv1).all(1)
            moved = float(np.linalg.norm(uv1[ok] - uv0[ok], axis=1).mean()) if ok.any() else 0.0
            x = res.x
            objective.image_weights = np.ones(len(objective))
            objective.offset_px = float(x[n_par]) if n_x > n_par else 0.0
            r, status, where = objective.residuals(T1, off1, sel, max_px=max_px, with_ok=True)
            objective.image_weights = _image_weights(r, status == 1, where, len(objective))
            if moved < tol_px:
                break
    T, off = pose(x)
    objective.image_weights = np.ones(len(objective))
    offset = float(x[n_par]) if n_x > n_par else 0.0
    objective.offset_px = offset
    after = objective.score(T, off)
    if offset:
        before = objective.score(T0, clock_offset0_s)  # compared with the same offset
    accepted = after.robust_rms_px < before.robust_rms_px
    note = "" if accepted else (f"contour score did not improve ({before.robust_rms_px:.3f} -> "
                                f"{after.robust_rms_px:.3f} px); initial pose kept")
    p = np.zeros(7)
    p[:n_par] = x[:n_par]
    return ContourFitResult(T_mocap_cam=T if accepted else T0, clock_offset_s=off if accepted else clock_offset0_s,
                            correction=p if accepted else np.zeros(7), score_before=before, score_after=after,
                            accepted=accepted, rounds=rounds, n_evaluations=objective.n_evaluations - n0,
                            seconds=time.perf_counter() - t_start, note=note, offset_px=offset)


def _problem(objective: ContourObjective, sel: Selection, pose, max_px: float, n_pose: int):
    """``fun(v)`` and ``jac(v)`` for ``least_squares`` on correction ``v``: the Jacobian of each matched
    row is its edge normal times the points' image motion (finite differences of the projection alone:
    the correspondences are held fixed for the derivative, as in point-to-line ICP); unmatched rows are flat."""
    last: dict = {}

    def evaluate(v):
        key = v.tobytes()
        if last.get("key") != key:
            T, off = pose(v)
            uv = objective.project_selection(T, off, sel)
            objective.n_evaluations += 1
            if len(v) > n_pose:
                objective.offset_px = float(v[n_pose])
            r, status, nrm, w, outward = objective._rows(uv, sel, max_px)
            last.update(key=key, uv=uv, r=r * w, nrm=nrm * w[:, None], dr_db=outward * w)
        return last

    def fun(v):
        return evaluate(v)["r"]

    def jac(v):
        e = evaluate(v)
        uv0 = e["uv"][sel.row_point]
        J = np.zeros((sel.n_rows, len(v)))
        if len(v) > n_pose:
            J[:, n_pose] = e["dr_db"]
        for k in range(n_pose):
            h = 1e-3 * (1.0 if k not in (3, 4, 5) else 0.01)  # mm / ms, deg
            dv = v.copy()
            dv[k] += h
            T, off = pose(dv)
            du = (objective.project_selection(T, off, sel)[sel.row_point] - uv0) / h
            J[:, k] = np.nan_to_num(np.einsum("ij,ij->i", e["nrm"], du))
        return J

    return fun, jac
