"""Annotation QA: every instance scored against its photo (issue 14), no hand work.

For one planned instance (its pose ``T_cam_obj`` through the calibrated raw camera, distortion included)
and its photo, against the camera's background model (:mod:`multilog_bpy.evidence`, built from the
camera's own recording frames):

* the **occluding contour** of the mesh projected into the photo, sampled every ``contour_step_px``, keeping
  the points within ``OUTLINE_TOL_PX`` of the outline of the union of every planned instance of the image
  (rasterised ``QA_SUPERSAMPLE`` times finer: a part hidden behind another tracked object, or a part of
  the same mesh that another part overhangs by a pixel, is not scored);
* ``edge_px``: the mean distance of those points to the photo's nearest edge, each distance truncated at
  ``TRUNCATE_PX`` (0: every point on an edge; ``TRUNCATE_PX``: no edge anywhere near), ``edge_inliers`` the
  share of points within ``INLIER_PX``;
* ``shift_px`` ``[dx, dy]``: the image translation of the contour that fits the photo's edges best (every
  integer shift within ``search_px`` by the same truncated mean, then sub-pixel by robust Gauss-Newton on
  the signed point-to-edge distances); ``fit_px`` and ``fit_inliers`` the scores there;
* ``pose_px``: how far the photo's edges put the object, as the mean distance (px) between where the
  annotation and where the best-fitting rigid motion put the mesh's vertices in the image (the measure of
  the benchmark's "true projected error"): the motion is a turn about the object's up axis plus a 3D
  translation (:func:`fit_pose`, from ``shift_px``; tried when ``fit_px > POSE_MIN_FIT_PX``), taken when it
  fits at least ``POSE_GAIN_PX`` better than the shift, else the shift itself (``pose_px = |shift_px|``);
  ``pose_fit_px`` and ``pose_fit_inliers`` the scores of the motion taken;
* ``fg_precision``: the share of the instance's silhouette pixels the photo calls foreground (differs from
  the background by > 25 grey levels), counted where the background is known; ``fg_known`` the share of
  the silhouette where it is (a body that never moves covers its pixels in every frame: unknown, ``null``
  precision below ``MIN_FG_KNOWN``).

Flags, each with its reason (``QAOptions`` sets the numbers):

* ``misaligned``: ``pose_px > misaligned_px`` (2 px: the size of error a dataset must not hold) and the
  moved contour fits clearly better (``pose_fit_px <= FIT_GAIN * edge_px``, ``edge_px - pose_fit_px >
  FIT_IMPROVEMENT_PX`` and ``pose_fit_inliers - edge_inliers > INLIER_GAIN``) on both sides: the side the
  motion pulls inwards fits no worse after it (a shadow beside one side pulls only that side) and the side
  it pushes outwards fits at least ``LEADING_GAIN_PX`` better (a far side whose outer edge has no contrast
  and whose next edge lies a rim's width inside, with a near side against its own shadow, is not a shift):
  the photo says the object is elsewhere;
* ``no_evidence``: even at the best shift fewer than ``no_evidence_inliers`` of the contour lies on photo
  edges, and the foreground (where known) covers less than ``no_evidence_fg`` of the silhouette: the photo
  shows nothing there;
* ``pose_jump``: the same body's pose in the camera's image before and after agree with each other within
  ``pose_jump_px`` (mean box-corner displacement) but this one differs from both by more;
* across cameras, after every camera's pass (``annotate/qa_pass.py``): :func:`cross_camera_clear` clears a
  ``misaligned`` flag that the other cameras contradict, and :func:`cross_camera_confirm` flags
  ``misaligned`` an instance whose own photo says it is off but holds back (weak edges) when the other
  cameras together measure a translation of the body that is ``misaligned_px`` or more in its view;
* ``untracked_occluder`` (set by the writer, not here: ``annotate/occluding.py``, issue 15): something the
  mocap does not track hides part of the instance; its ``mask_visib`` lost those pixels, ``occluders.json``
  has the detail.

Pure numpy / OpenCV / scipy, no bpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..evidence.contours import ContourMesh, FineSilhouettes, on_outline
from ..evidence.edges import EdgeMap, edge_map
from ..transforms import transform_points
from ..tuning.silhouette import Projector, SilhouetteMesh, project_triangles, triangles_bbox

QA_FLAGS = ("misaligned", "no_evidence", "pose_jump", "untracked_occluder")  # the last: annotate/occluding.py
TRUNCATE_PX = 3.0
"""Contour-to-edge distances count at most this much (an untracked occluder or clutter costs no more)."""
INLIER_PX = 1.5
"""A contour point this close to a photo edge is on it."""
FIT_GAIN = 0.8
"""A shift is believed when its fit is at most this fraction of the fit where the annotation is, ..."""
FIT_IMPROVEMENT_PX = 0.3
"""... at least this much lower (px) ..."""
INLIER_GAIN = 0.1
"""... and puts at least this share more of the contour on photo edges."""
MIN_FG_KNOWN = 0.3
"""Below this share of known background under the silhouette, ``fg_precision`` is null."""
MIN_POINTS = 12
"""Fewer visible contour points than this: the instance is not scored (too small or hidden)."""
EDGE_BOX_PX = 8
"""The photo's edges are found only within this many px beyond the reach of an instance's search (its
contour's box grown by ``search_px + TRUNCATE_PX + 2``), not over the whole box of the image's instances.
Canny's hysteresis then misses a weak edge whose strong continuation lies further out (docs/dataset-format.md
gives the entries it moved on the demo; no flag changed); 48 px moved none, at about a third more cost of
the edges."""
QA_SUPERSAMPLE = 4
"""The image's silhouettes are rasterised this much finer to tell which contour points lie on the outline of
their union (:class:`~multilog_bpy.evidence.contours.FineSilhouettes`): a point counts within OUTLINE_TOL_PX =
0.5 px inside it, 2 fine pixels. 2 would halve the QA's rasterising, but on benchmarks/qa_faults.py's
baseline session it caught 93.7 % of the >= 2 px instances instead of 95.1 % (session 9, before
:func:`cross_camera_confirm`) and flagged 0.58 % of the clean ones instead of 0.25 %."""


@dataclass(frozen=True)
class QAOptions:
    """The QA's numbers (see the module docstring)."""

    misaligned_px: float = 2.0
    search_px: int = 12
    no_evidence_inliers: float = 0.25
    no_evidence_fg: float = 0.25
    pose_jump_px: float = 2.0
    contour_step_px: float = 2.0


@dataclass(frozen=True)
class ShiftFit:
    """The contour's best translation against the edges and the scores at zero and there (px)."""

    shift_px: np.ndarray
    edge_px: float
    edge_inliers: float
    fit_px: float
    fit_inliers: float


ORIENTATIONS = 1
"""Edge orientation bins (axial, 180 / ORIENTATIONS deg apart): a contour point is matched only with photo
edges whose normal lies within ``ORIENTATION_TOL_DEG`` of its own (oriented chamfer matching). On the demo
studio 4 bins of +-30 deg separated faulty from clean instances worse than no split
(benchmarks/qa_faults.py), so the default is one bin taking every edge."""
ORIENTATION_TOL_DEG = 90.0


@dataclass(frozen=True, eq=False)
class OrientedEdges:
    """A photo's edges split by orientation: ``maps[b]`` an :class:`EdgeMap` of the edge points whose
    normal is within ORIENTATION_TOL_DEG of bin b's (b * 180 / ORIENTATIONS deg, axial), and ``trunc[b]``
    its distance transform truncated at TRUNCATE_PX, padded by ``pad`` px (float32)."""

    maps: tuple
    trunc: tuple
    pad: int

    @classmethod
    def of(cls, edges: EdgeMap, pad: int) -> "OrientedEdges":
        ang = np.degrees(np.arctan2(edges.normals[:, 1], edges.normals[:, 0])) % 180.0
        maps, trunc = [], []
        for b in range(ORIENTATIONS):
            c = b * 180.0 / ORIENTATIONS
            d = np.abs((ang - c + 90.0) % 180.0 - 90.0)
            keep = d <= ORIENTATION_TOL_DEG
            m = edges if keep.all() else edge_map(edges.points_px[keep], edges.normals[keep], edges.shape,
                                                  edges.strength[keep])
            maps.append(m)
            H, W = m.dist_px.shape     # the distances truncated (inf: no edge), padded with TRUNCATE_PX
            D = np.full((H + 2 * pad, W + 2 * pad), np.float32(TRUNCATE_PX), np.float32)
            np.minimum(m.dist_px, np.float32(TRUNCATE_PX), out=D[pad:pad + H, pad:pad + W])
            trunc.append(D)
        return cls(tuple(maps), tuple(trunc), int(pad))


def orientation_bin(normals: np.ndarray) -> np.ndarray:
    """``(M,) int`` the orientation bin of unit normals ``(M, 2)`` (nearest bin centre, axial)."""
    ang = np.degrees(np.arctan2(normals[:, 1], normals[:, 0])) % 180.0
    return np.floor(ang / (180.0 / ORIENTATIONS) + 0.5).astype(np.int64) % ORIENTATIONS


def _bin_groups(bins: np.ndarray) -> list:
    """``[(b, sel)]``: each orientation bin holding points and its points' selection (indices; with one bin
    all the points, as a slice: a view, no copy)."""
    if ORIENTATIONS == 1:
        return [(0, slice(None))] if len(bins) else []
    return [(b, np.flatnonzero(bins == b)) for b in range(ORIENTATIONS) if (bins == b).any()]


def _residuals(edges: EdgeMap, uv: np.ndarray, max_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``EdgeMap.residuals_nearest(uv, max_px)`` where it is ok, in fewer steps: ``(r, near, sel)``, the
    signed residuals, their nearest edge points and the queries' indices into ``uv (M, 2)``, the same
    numbers."""
    H, W = edges.shape
    xf = np.floor(uv[:, 0] + 0.5)
    yf = np.floor(uv[:, 1] + 0.5)
    sel = np.flatnonzero((xf >= 0) & (xf < W) & (yf >= 0) & (yf < H))     # (nan and inf fail these)
    idx = edges.nearest[yf[sel].astype(np.int64), xf[sel].astype(np.int64)].astype(np.int64)
    has = idx >= 0
    sel, idx = sel[has], idx[has]
    d = uv[sel] - edges.points_px[idx]
    r = np.einsum("ij,ij->i", d, edges.normals[idx])
    near = ~(np.hypot(d[:, 0], d[:, 1]) > max_px)
    return r[near], idx[near], sel[near]


def _scores(oe: OrientedEdges, uv: np.ndarray, bins: np.ndarray) -> np.ndarray:
    """Truncated oriented distances ``(M,)`` px of points ``uv (M, 2)`` with orientation bins ``bins``."""
    if ORIENTATIONS == 1:
        return np.minimum(oe.maps[0].distance(uv), TRUNCATE_PX)
    out = np.full(len(uv), TRUNCATE_PX)
    for b in range(ORIENTATIONS):
        m = bins == b
        if m.any():
            out[m] = np.minimum(oe.maps[b].distance(uv[m]), TRUNCATE_PX)
    return out


def fit_shift(uv_px: np.ndarray, normals: np.ndarray, oe: OrientedEdges, search_px: int) -> ShiftFit:
    """:class:`ShiftFit` of contour points ``uv_px (M, 2)`` with unit normals ``(M, 2)`` against the oriented
    edges ``oe``: every shift on a 2 px grid within ``search_px`` (the truncated mean on the distance
    transforms), the best one's 1 px neighbours, then up to 10 steps of Cauchy-weighted Gauss-Newton on the
    signed distances, at most one pixel from the best integer shift."""
    uv = np.asarray(uv_px, np.float64)
    bins = orientation_bin(np.asarray(normals, np.float64))
    H, W = oe.maps[0].shape
    R = min(int(search_px), oe.pad)
    xi = np.clip(np.floor(uv[:, 0] + 0.5).astype(np.int64), 0, W - 1) + oe.pad
    yi = np.clip(np.floor(uv[:, 1] + 0.5).astype(np.int64), 0, H - 1) + oe.pad
    # per bin its padded distance transform, flat, and its points' flat indices there
    groups = [(oe.trunc[b].ravel(), yi[bins == b] * oe.trunc[b].shape[1] + xi[bins == b], oe.trunc[b].shape[1])
              for b in range(ORIENTATIONS) if (bins == b).any()]

    def best_of(cands: list) -> tuple[int, int]:
        """The candidate shift with the lowest truncated mean (ties: the smaller shift), all at once."""
        c = np.asarray(cands, np.int64)
        cost = sum(D[p[None, :] + (c[:, 1] * w + c[:, 0])[:, None]].sum(1) for D, p, w in groups) / len(uv)
        k = int(np.lexsort((np.arange(len(c)), np.abs(c).sum(1), cost))[0])   # the first of the lowest
        return int(c[k, 0]), int(c[k, 1])

    best = best_of([(dx, dy) for dy in range(-R, R + 1, 2) for dx in range(-R, R + 1, 2)])
    best = best_of([(best[0] + a, best[1] + b) for a in (-1, 0, 1) for b in (-1, 0, 1)
                    if abs(best[0] + a) <= R and abs(best[1] + b) <= R])
    d0 = np.array(best, np.float64)
    d = d0.copy()
    sels = _bin_groups(bins)
    for _ in range(10):
        rows, J = [], []
        for b, sel in sels:
            r, near, _ = _residuals(oe.maps[b], uv[sel] + d, TRUNCATE_PX)
            if len(r):
                rows.append(r)
                J.append(oe.maps[b].normals[near])
        if not rows or sum(len(r) for r in rows) < 3:
            break
        r, n = np.concatenate(rows), np.concatenate(J)
        w = 1.0 / (1.0 + (r / INLIER_PX) ** 2)
        A = (n * w[:, None]).T @ n + 1e-3 * np.eye(2)
        step = -np.linalg.solve(A, (n * (w * r)[:, None]).sum(0))
        d = d0 + np.clip(d + step - d0, -1.0, 1.0)
        if np.hypot(*step) < 1e-3:
            break
    at0, at_d, at_d0 = _scores(oe, uv, bins), _scores(oe, uv + d, bins), _scores(oe, uv + d0, bins)
    if at_d.mean() > at_d0.mean():                          # the refinement must not lose the grid's fit
        d, at_d = d0, at_d0
    return ShiftFit(d, float(at0.mean()), float(np.mean(at0 <= INLIER_PX)), float(at_d.mean()),
                    float(np.mean(at_d <= INLIER_PX)))


def contour_points(contour: ContourMesh, projector: Projector, T_cam_obj: np.ndarray, step_px: float,
                   edges: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The occluding contour of ``contour`` at ``T_cam_obj`` (model -> camera, mm) as pixels ``(M, 2)``
    about ``step_px`` apart (the raw camera's distortion included) and each point's unit image normal
    ``(M, 2)`` (perpendicular to its projected contour edge; its sign is arbitrary). ``edges``: the
    contour's edges at that pose when already known (``contour.contour_edges(T_cam_obj)``)."""
    _, uv, n = contour_points_3d(contour, projector, T_cam_obj, step_px, edges)
    return uv, n


def contour_points_3d(contour: ContourMesh, projector: Projector, T_cam_obj: np.ndarray, step_px: float,
                      edges: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`contour_points` with the points in the camera frame first: ``(M, 3)`` mm, ``(M, 2)`` px,
    ``(M, 2)``."""
    e = contour.contour_edges(T_cam_obj) if edges is None else edges
    if not len(e):
        return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 2))
    ends = projector.project(transform_points(T_cam_obj, np.concatenate(
        [contour.vertices_mm[contour.edges[e, 0]], contour.vertices_mm[contour.edges[e, 1]]]))).reshape(2, -1, 2)
    along = ends[1] - ends[0]
    pts, src = contour.sample(e, np.linalg.norm(along, axis=1), step_px=step_px)
    t = along[np.searchsorted(e, src)]                      # e is sorted (contour_edges: flatnonzero)
    n = np.stack([-t[:, 1], t[:, 0]], 1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    P = transform_points(T_cam_obj, pts)
    return P, projector.project(P), n


POSE_ITERATIONS = 6
"""Levenberg-Marquardt steps of :func:`fit_pose` (3 lost 5 of the 27 clock-fault instances the QA catches on
the baseline session of benchmarks/qa_faults.py)."""
POSE_VERTICES = 400
"""``pose_px`` is the mean over at most this many of the mesh's vertices (evenly taken from its list)."""
POSE_DAMPING = 0.01
"""Levenberg damping of :func:`fit_pose` per unit of summed robust weight, in parameters scaled to about one
pixel of image motion at the object's rim: a direction the visible contour hardly constrains (a turn about
an axis of symmetry, the depth of a far object) stays where it is instead of following the noise."""


@dataclass(frozen=True, eq=False)
class PoseFit:
    """The object's small rigid motion that fits the photo's edges best (:func:`fit_pose`).

    Attributes:
        T_delta: (4, 4) mm, in the camera frame: the fitted pose is ``T_delta @ T_cam_obj``.
        pose_px: the mean distance (px) between where the annotation and where the fitted pose put the
            mesh's vertices in the image (the benchmark's "true projected error" measured by the photo).
        moved_px: (M, 2) px, each contour point's image displacement.
        fit_px, fit_inliers: the contour's truncated mean distance and inlier share at the fitted pose.
    """

    T_delta: np.ndarray
    pose_px: float
    moved_px: np.ndarray
    fit_px: float
    fit_inliers: float


def fit_pose(P_cam_mm: np.ndarray, normals: np.ndarray, oe: OrientedEdges, projector: Projector,
             origin_px: np.ndarray, vertices_cam_mm: np.ndarray, init_shift_px: np.ndarray,
             max_px: float, yaw_axis: np.ndarray | None = None) -> PoseFit:
    """The rigid motion of an object (a turn about its centre and a translation, camera frame, mm) that
    moves its visible contour points ``P_cam_mm (M, 3)`` (image normals ``(M, 2)``) onto the photo's edges
    ``oe`` (whose pixel (0, 0) is the raw image's ``origin_px``): Levenberg-Marquardt with Cauchy weights on
    the signed point-to-edge distances, from the image translation ``init_shift_px`` (the contour's best
    shift, as a translation across the view at the object's depth); the pinhole Jacobian, the distortion in
    the residuals. ``yaw_axis (3,)``: turn about this camera-frame axis only (the object's up axis: a body
    on the floor turns about it, and the silhouette of a box constrains the other two turns poorly; on the
    demo they followed shading and shadows), None: any turn. ``vertices_cam_mm (V, 3)``: the mesh at the
    annotated pose (for ``pose_px``). A fit that moves the vertices by more than ``max_px`` on average, or
    fits worse than its start, falls back to the start (the plain shift)."""
    P = np.asarray(P_cam_mm, np.float64)
    V = np.asarray(vertices_cam_mm, np.float64)
    V = V[np.linspace(0, len(V) - 1, min(len(V), POSE_VERTICES)).round().astype(np.int64)]
    cam = projector.camera
    fx, fy = float(cam.fx), float(cam.fy)
    c = V.mean(0)
    z = max(float(c[2]), 1.0)
    radius = max(float(np.linalg.norm(V - c, axis=1).max()), 1.0)
    axes = np.eye(3) if yaw_axis is None else np.asarray(yaw_axis, np.float64).reshape(3, 1)
    axes = axes / np.linalg.norm(axes, axis=0)
    scale = np.array([fx * radius / z] * axes.shape[1] + [fx / z, fy / z, fx * radius / z ** 2])  # ~ px per unit
    bins = orientation_bin(np.asarray(normals, np.float64))
    off = np.asarray(origin_px, np.float64)
    R0 = np.eye(3)
    t0 = np.array([init_shift_px[0] * z / fx, init_shift_px[1] * z / fy, 0.0])

    def moved(R, t, X):
        return (X - c) @ R.T + c + t

    def project(X):
        return projector.project(X) - off

    uv_a = project(P)
    uv_V = project(V)
    R, t = R0, t0
    sels = _bin_groups(bins)
    for _ in range(POSE_ITERATIONS):
        Q = moved(R, t, P)
        if (Q[:, 2] <= 1.0).any():
            break
        uv = project(Q)
        res, G, A_pts = [], [], []
        for b, sel in sels:
            r, near, k = _residuals(oe.maps[b], uv[sel], TRUNCATE_PX)
            if not len(r):
                continue
            if not isinstance(sel, slice):
                k = sel[k]
            n_e = oe.maps[b].normals[near]
            X, Y, Z = Q[k, 0], Q[k, 1], Q[k, 2]
            # n_e . du/dQ (pinhole): (fx/Z n0, fy/Z n1, -(fx X n0 + fy Y n1)/Z^2)
            G.append(np.stack([fx / Z * n_e[:, 0], fy / Z * n_e[:, 1],
                               -(fx * X * n_e[:, 0] + fy * Y * n_e[:, 1]) / Z ** 2], 1))
            res.append(r)
            A_pts.append(Q[k] - c - t)
        if not res or sum(len(r) for r in res) < 6:
            break
        r, g, a = np.concatenate(res), np.concatenate(G), np.concatenate(A_pts)
        J = np.concatenate([_cross(a, g) @ axes, g], 1) / scale     # d r / d(scaled turn, translation)
        w = 1.0 / (1.0 + (r / INLIER_PX) ** 2)
        H = (J * w[:, None]).T @ J + POSE_DAMPING * w.sum() * np.eye(len(scale))
        dx = np.clip(-np.linalg.solve(H, (J * (w * r)[:, None]).sum(0)), -1.0, 1.0)
        d = dx / scale
        R = _rotation(axes @ d[:-3]) @ R
        t = t + d[-3:]
        if np.abs(dx).max() < 1e-3:
            break

    def result(R, t):
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = c + t - R @ c
        Q = moved(R, t, P)
        if (Q[:, 2] <= 1.0).any() or (moved(R, t, V)[:, 2] <= 1.0).any():
            return None
        uv = project(Q)
        sc = _scores(oe, uv, bins)
        err = float(np.linalg.norm(project(moved(R, t, V)) - uv_V, axis=1).mean())
        return PoseFit(T, err, uv - uv_a, float(sc.mean()), float(np.mean(sc <= INLIER_PX)))

    out = result(R, t)
    init = result(R0, t0)
    assert init is not None
    if out is None or out.pose_px > max_px or out.fit_px > init.fit_px:
        return init
    return out


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of ``(M, 3)`` rows, by the same products and differences (the same bits), without its
    axis handling."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], 1)


def _rotation(rotvec: np.ndarray) -> np.ndarray:
    """The rotation matrix of a rotation vector ``(3,)`` (rad): Rodrigues' formula, its series below 1e-6
    rad (scipy's ``Rotation.from_rotvec`` to ~1e-16, without its overhead: the turn fit makes one per step)."""
    w = np.asarray(rotvec, np.float64)
    th2 = float(w @ w)
    if th2 < 1e-12:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = np.sqrt(th2)
        a, b = np.sin(th) / th, (1.0 - np.cos(th)) / th2
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    return np.eye(3) + a * K + b * (K @ K)


@dataclass(frozen=True, eq=False)
class QAObject:
    """What the QA needs of an object: its silhouette mesh (prepared for the camera's distortion,
    ``tuning.silhouette.prepare_mesh``) and its contour mesh (model frame, mm)."""

    mesh: SilhouetteMesh
    contour: ContourMesh


TRAILING_TOLERANCE_PX = 0.1
"""How much worse the contour's trailing side may fit after the motion (see :func:`_trailing_side_agrees`)."""
LEADING_GAIN_PX = 0.2
"""How much better (px, truncated mean) the contour's leading side must fit after the motion (see
:func:`_trailing_side_agrees`)."""
POSE_GAIN_PX = 0.25
"""The turn of :func:`fit_pose` replaces the contour's plain shift only when it fits the photo's edges at
least this much better (px, truncated mean): on clean instances of the demo the extra freedom gained up to
~0.2 px by following shading and shadows, on a body turned by a late clock 0.3-0.9 px."""


POSE_MIN_FIT_PX = 0.6
"""The turn of :func:`fit_pose` is tried only when the shift leaves the contour at least this far (px,
truncated mean) from the photo's edges: below it the turn would have to fit under ``POSE_MIN_FIT_PX -
POSE_GAIN_PX`` to be taken. On the demo's two sessions, clean and with benchmarks/qa_faults.py's faults
(5.6 thousand scored instances), no turn was taken where the shift fitted under 0.70 px; with the faults
18-28 % of the instances fit under 0.6 px: a third of the turn fits, skipped without changing a score."""


def _trailing_side_agrees(uv: np.ndarray, normals: np.ndarray, sil: np.ndarray, oe: OrientedEdges,
                          shift_px: np.ndarray) -> bool:
    """A whole object that is elsewhere moves all its outline: the side that the motion pulls inwards
    (outward normal . its displacement < -0.5 |displacement|) fits the photo's edges at least about as well
    after the motion as before (within TRAILING_TOLERANCE_PX). A shadow or a parallel edge beside one side
    pulls only that side; the other side, on its edges where the annotation is, then falls off them.
    ``sil``: the instance's silhouette, orienting the normals outward; ``shift_px``: the displacement,
    ``(2,)`` for all points or ``(M, 2)`` per point."""
    probe = np.floor(uv + 2.0 * normals + 0.5).astype(np.int64)
    H, W = sil.shape
    inside = np.zeros(len(uv), bool)
    ok = (probe[:, 0] >= 0) & (probe[:, 0] < W) & (probe[:, 1] >= 0) & (probe[:, 1] < H)
    inside[ok] = sil[probe[ok, 1], probe[ok, 0]]
    out_n = np.where(inside[:, None], -normals, normals)
    d = np.broadcast_to(np.asarray(shift_px, np.float64), uv.shape)
    size = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    trailing = np.einsum("ij,ij->i", out_n, d) < -0.5 * size
    if trailing.sum() < 3:
        return True                     # no side faces away: nothing to contradict the shift
    bins = orientation_bin(normals[trailing])
    before = _scores(oe, uv[trailing], bins).mean()
    after = _scores(oe, uv[trailing] + d[trailing], bins).mean()
    if after > before + TRAILING_TOLERANCE_PX:
        return False
    leading = np.einsum("ij,ij->i", out_n, d) > 0.5 * size
    if leading.sum() >= 3:
        bins = orientation_bin(normals[leading])
        before = _scores(oe, uv[leading], bins).mean()
        after = _scores(oe, uv[leading] + d[leading], bins).mean()
        return bool(after <= before - LEADING_GAIN_PX)
    return True


def hull_mask(uv: np.ndarray, shape: tuple[int, int], out: np.ndarray | None = None) -> np.ndarray:
    """``(H, W) bool``: the convex hull of points ``uv (M, 2)`` (px) filled (pixel centres inside); with
    ``out`` (``(H, W) uint8``), filled with 1 into it instead (a union of hulls), which is returned."""
    canvas = np.zeros(shape, np.uint8) if out is None else out
    if len(uv) >= 3:
        hull = cv2.convexHull(np.round(uv * 16).astype(np.int32).reshape(-1, 1, 2))
        cv2.fillConvexPoly(canvas, hull, (1,), lineType=cv2.LINE_8, shift=4)
    return canvas.astype(bool) if out is None else canvas


def image_roi(uvs: list, shape: tuple[int, int], margin_px: int) -> tuple[int, int, int, int] | None:
    """``(x0, y0, x1, y1)`` the box of all points of ``uvs`` grown by ``margin_px``, clipped to the image."""
    pts = [u for u in uvs if len(u)]
    if not pts:
        return None
    p = np.concatenate(pts)
    p = p[np.isfinite(p).all(1)]
    if not len(p):
        return None
    H, W = shape
    x0, y0 = np.floor(p.min(0)).astype(int) - margin_px
    x1, y1 = np.ceil(p.max(0)).astype(int) + margin_px + 1
    x0, y0, x1, y1 = max(int(x0), 0), max(int(y0), 0), min(int(x1), W), min(int(y1), H)
    return None if x0 >= x1 or y0 >= y1 else (x0, y0, x1, y1)


def score_image(projector: Projector, objects: dict, poses: dict, image: np.ndarray, background,
                options: QAOptions, background_origin: tuple[int, int] = (0, 0),
                contour_edges: dict | None = None, only: set | frozenset | None = None) -> dict:
    """name -> QA entry (without ``pose_jump``) of every instance of one photo.

    Args:
        projector: the raw camera's projector.
        objects: name -> :class:`QAObject` (or anything with a ``contour``).
        poses: name -> ``T_cam_obj (4, 4)`` mm, every planned instance of the image.
        image: the photo, ``(H, W, 3) uint8`` BGR (raw).
        background: the camera's :class:`~multilog_bpy.evidence.background.BackgroundModel`, of the image
            or of a box of it whose top-left pixel is ``background_origin`` (x, y); pixels outside it count as
            unknown background.
        contour_edges: name -> the object's contour edges at its pose where already known
            (``ContourMesh.contour_edges``).
        only: score these instances only (None: all); the others still hide what they cover (calibrate's
            recording clock step scores the moving bodies only, ``annotate/clock_evidence.py``).
    The edges and the foreground are computed over the box of all instances grown by the search range only.
    (Convex hulls of the contours instead of the rasterised silhouettes were 3x faster but separated faulty
    from clean instances worse on the demo: the hull's outline of a concave body keeps hidden contour parts.)
    """
    from ..evidence.background import BackgroundModel, foreground
    from ..evidence.edges import image_edges

    H, W = image.shape[:2]
    edges_given = contour_edges or {}
    cont = {n: contour_points_3d(objects[n].contour, projector, poses[n], options.contour_step_px, edges_given.get(n))
            for n in sorted(poses)}
    pad = int(options.search_px) + int(TRUNCATE_PX) + 2
    roi = image_roi([c[1] for c in cont.values()], (H, W), pad + 4)
    out: dict = {}
    if roi is None:
        return out
    x0, y0, x1, y1 = roi
    off = np.array([x0, y0], np.float64)
    shape = (y1 - y0, x1 - x0)
    crop = np.ascontiguousarray(image[y0:y1, x0:x1])
    bx, by = background_origin
    bg_img = np.zeros((y1 - y0, x1 - x0, 3), np.uint8)
    bg_free = np.zeros((y1 - y0, x1 - x0), np.int32)
    bh, bw = background.n_free.shape
    ix0, iy0, ix1, iy1 = max(x0, bx), max(y0, by), min(x1, bx + bw), min(y1, by + bh)
    if ix0 < ix1 and iy0 < iy1:
        bg_img[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0] = background.image[iy0 - by:iy1 - by, ix0 - bx:ix1 - bx]
        bg_free[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0] = background.n_free[iy0 - by:iy1 - by, ix0 - bx:ix1 - bx]
    bg = BackgroundModel(bg_img, bg_free, background.n_frames)
    fg, fg_valid = foreground(crop, bg)
    boxes_px = [image_roi([uv - off], shape, pad + EDGE_BOX_PX) for _, uv, _ in cont.values()]
    oe = OrientedEdges.of(image_edges(crop, regions=[b for b in boxes_px if b is not None]), pad)
    tris = {n: project_triangles(projector, objects[n].mesh, poses[n]) - off for n in cont}
    boxes = {n: triangles_bbox(t) for n, t in tris.items()}
    fine = FineSilhouettes(tris, boxes, shape, supersample=QA_SUPERSAMPLE)
    for name, (P, uv, nrm) in cont.items():
        if only is not None and name not in only:
            continue
        uv = uv - off
        keep = np.isfinite(uv).all(1) & (uv[:, 0] > -0.5) & (uv[:, 1] > -0.5) & (uv[:, 0] < shape[1] - 0.5) \
            & (uv[:, 1] < shape[0] - 0.5)
        keep[keep] = on_outline(uv[keep], fine)
        P, uv, nrm = P[keep], uv[keep], nrm[keep]
        n_sil = known = n_fg = 0      # the silhouette's pixels, where its background is known, foreground
        sil_box = fine.coarse_box(name)
        if sil_box is not None:       # counted in the box it can be set in
            (sx0, sy0, sx1, sy1), sil = sil_box
            n_sil = int(np.count_nonzero(sil))
            known_sil = sil & fg_valid[sy0:sy1, sx0:sx1]
            known = int(np.count_nonzero(known_sil))
            n_fg = int(np.count_nonzero(known_sil & fg[sy0:sy1, sx0:sx1]))   # fg is False where not valid
        fg_known = known / n_sil if n_sil else 0.0
        prec = float(n_fg / known) if known and fg_known >= MIN_FG_KNOWN else None
        entry: dict = {"n_points": int(len(uv)), "fg_known": round(fg_known, 4),
                       "fg_precision": None if prec is None else round(prec, 4)}
        if len(uv) < MIN_POINTS:
            entry.update(edge_px=None, edge_inliers=None, fit_px=None, fit_inliers=None, shift_px=None,
                         pose_px=None, pose_fit_px=None, pose_fit_inliers=None, pose_fit_T=None,
                         flags=[], why=[f"not scored: {len(uv)} visible contour points < {MIN_POINTS}"])
            out[name] = entry
            continue
        f = fit_shift(uv, nrm, oe, options.search_px)
        V = transform_points(poses[name], objects[name].contour.vertices_mm)
        pf = None
        # else nothing can flag it, and a turn that fits no better than POSE_GAIN_PX below the shift is not
        # taken; below POSE_MIN_FIT_PX it is not tried
        if f.edge_px > FIT_IMPROVEMENT_PX and f.edge_inliers < 1.0 - INLIER_GAIN and f.fit_px > POSE_MIN_FIT_PX:
            pf = fit_pose(P, nrm, oe, projector, off, V, f.shift_px, float(options.search_px), poses[name][:3, 2])
        turned = pf is not None and pf.fit_px <= f.fit_px - POSE_GAIN_PX
        if pf is None or not turned:   # the turn explains no more than the shift alone
            pf = PoseFit(np.eye(4), float(np.hypot(*f.shift_px)), np.broadcast_to(f.shift_px, uv.shape), f.fit_px,
                         f.fit_inliers)
        flags, why = [], []
        if pf.pose_px > options.misaligned_px and pf.fit_px <= FIT_GAIN * f.edge_px \
                and f.edge_px - pf.fit_px > FIT_IMPROVEMENT_PX and pf.fit_inliers - f.edge_inliers > INLIER_GAIN \
                and _trailing_side_agrees(uv, nrm, fine.coarse(name), oe, pf.moved_px):
            flags.append("misaligned")
            why.append(f"misaligned: the photo's edges put the object {pf.pose_px:.1f} px away (mean over its "
                       f"vertices; shift alone ({f.shift_px[0]:+.1f}, {f.shift_px[1]:+.1f})) > "
                       f"{options.misaligned_px:g} px (fit {pf.fit_px:.2f} px vs {f.edge_px:.2f} px here)")
        if f.fit_inliers < options.no_evidence_inliers and (prec is None or prec < options.no_evidence_fg):
            flags.append("no_evidence")
            fg_txt = "unknown" if prec is None else f"{100 * prec:.0f} %"
            why.append(f"no_evidence: {100 * f.fit_inliers:.0f} % of the contour on photo edges "
                       f"(< {100 * options.no_evidence_inliers:.0f} %), foreground {fg_txt}")
        entry.update(edge_px=round(f.edge_px, 4), edge_inliers=round(f.edge_inliers, 4),
                     fit_px=round(f.fit_px, 4), fit_inliers=round(f.fit_inliers, 4),
                     shift_px=[round(float(f.shift_px[0]), 3), round(float(f.shift_px[1]), 3)],
                     pose_px=round(pf.pose_px, 4), pose_fit_px=round(pf.fit_px, 4),
                     pose_fit_inliers=round(pf.fit_inliers, 4),
                     pose_fit_T=_rounded_T(pf.T_delta) if turned else None, flags=flags, why=why)
        out[name] = entry
    return out


def _rounded_T(T: np.ndarray) -> list:
    """A rigid transform as the nested list scene_qa.json holds: rotation to 1e-7, translation (mm) to 1e-4."""
    T = np.asarray(T, np.float64)
    return [[round(float(T[i, j]), 7 if j < 3 else 4) for j in range(4)] for i in range(3)] + [[0.0, 0.0, 0.0, 1.0]]


def box_corners(mesh_vertices_mm: np.ndarray) -> np.ndarray:
    """The 8 corners ``(8, 3)`` mm of the axis-aligned box of vertices ``(N, 3)`` mm."""
    lo, hi = mesh_vertices_mm.min(0), mesh_vertices_mm.max(0)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def pose_jumps(camera, poses_in_time: list[dict], corners: dict, limit_px: float) -> list[dict]:
    """Per image of one camera, in time order (``poses_in_time[k]``: name -> ``T_cam_obj``), name -> the
    ``pose_jump`` reason of the instances that jump (see module). ``corners``: name -> (8, 3) mm box
    corners; ``camera`` projects them (``Camera.project``)."""
    def px(k, name):
        T = poses_in_time[k].get(name)
        if T is None:
            return None
        p = transform_points(T, corners[name])
        if (p[:, 2] <= 1.0).any():
            return None
        return camera.project(p)[0]

    out: list[dict] = [{} for _ in poses_in_time]
    for k in range(1, len(poses_in_time) - 1):
        for name in poses_in_time[k]:
            a, b, c = px(k - 1, name), px(k, name), px(k + 1, name)
            if a is None or b is None or c is None:
                continue
            d_ac = float(np.linalg.norm(a - c, axis=1).mean())
            d_ab = float(np.linalg.norm(a - b, axis=1).mean())
            d_bc = float(np.linalg.norm(b - c, axis=1).mean())
            if d_ac <= limit_px < min(d_ab, d_bc):
                out[k][name] = (f"pose_jump: {d_ab:.1f} px from the image before and {d_bc:.1f} px from the one "
                                f"after, which agree within {d_ac:.1f} px (> {limit_px:g} px)")
    return out


CROSS_WINDOW_S = 0.3
"""The cross-camera check (:func:`cross_camera_clear`) compares a body's instances within this many seconds."""
CROSS_STILL_MM = 5.0
"""A body counts as still when its mesh's box corners move less than this (mm) over the window (under
~10 mm/s: a clock error of 0.1 s moves it by under 2 mm, a fraction of a pixel at the demo's distances),
so that every camera sees the same pose."""
CROSS_ALIGNED_PX = 0.5
CROSS_MIN_CAMERAS = 2
"""... and aligned in another camera when scored there, unflagged, with ``pose_px`` below CROSS_ALIGNED_PX px
(a quarter of the limit: a 15 mm offset that makes 2 px in one camera still shows 0.6-1.2 px in the others
on the demo, while a body without error reads 0.2-0.4 px)."""
CROSS_CAMERA_WIDE = 2
"""At least this many (and half of the image's other scored instances) flagged: a camera-wide disagreement."""


def cross_camera_clear(instances: list[dict]) -> list[str | None]:
    """Clear the ``misaligned`` flags that the other cameras contradict (issue 14).

    ``instances``: one dict per scored instance of one body in one session, with ``t`` (its mocap instant,
    s), ``camera``, ``corners_mm (8, 3)`` (its mesh's box corners in the mocap frame at the planned pose),
    ``entry`` (its QA entry), ``others_scored`` and ``others_flagged`` (how many other instances of its
    image are scored, and flagged ``misaligned``). An instance flagged ``misaligned`` is cleared when

    * the body is still over ``t +- CROSS_WINDOW_S`` (its box corners move less than CROSS_STILL_MM there:
      no clock error can move it, every camera sees the same pose),
    * no other camera flags it ``misaligned`` in that window (a pose error shows in other views too),
    * at least CROSS_MIN_CAMERAS other cameras see it aligned there (scored, unflagged, ``pose_px <
      CROSS_ALIGNED_PX``),
    * and its image's disagreement is not camera-wide (fewer than CROSS_CAMERA_WIDE, and than half, of the
      image's other scored instances flagged: that would be a camera or clock fault).

    A still body aligned in the other cameras has no pose error: what this camera's photo shows is shading,
    a shadow or an outline without contrast (on the demo: one crate's far rim in one camera). Returns, per
    instance, the reason it was cleared (None: unchanged)."""
    out: list[str | None] = [None] * len(instances)
    if not instances:
        return out
    t = np.array([float(x["t"]) for x in instances])
    C = np.stack([np.asarray(x["corners_mm"], np.float64) for x in instances])
    for i, x in enumerate(instances):
        e = x["entry"]
        if "misaligned" not in e["flags"] or x["others_flagged"] >= max(CROSS_CAMERA_WIDE, 0.5 * x["others_scored"]):
            continue
        near = np.flatnonzero(np.abs(t - t[i]) <= CROSS_WINDOW_S)
        if float(np.linalg.norm(C[near] - C[i], axis=2).max()) > CROSS_STILL_MM:
            continue
        if any("misaligned" in instances[j]["entry"]["flags"] for j in near
               if instances[j]["camera"] != x["camera"]):
            continue                                   # another camera sees it off too: a pose error
        aligned = sorted({instances[j]["camera"] for j in near
                          if instances[j]["camera"] != x["camera"] and not instances[j]["entry"]["flags"]
                          and instances[j]["entry"].get("pose_px") is not None
                          and instances[j]["entry"]["pose_px"] < CROSS_ALIGNED_PX})
        if len(aligned) >= CROSS_MIN_CAMERAS:
            out[i] = (f"misaligned cleared by the other cameras: the body is still (within {CROSS_STILL_MM:g} mm over "
                      f"+-{CROSS_WINDOW_S:g} s) and aligned in {', '.join(aligned)} (pose_px < {CROSS_ALIGNED_PX:g})")
    return out



CONFIRM_WINDOW_S = 0.05
"""The views of a moving body that :func:`cross_camera_confirm` takes together lie within this many seconds
of each other: one instant of the mocap (the demo's cameras expose within ~12 ms of each other, 0.2 s
apart). A still body's (as :func:`cross_camera_clear` tells it: its box corners move less than CROSS_STILL_MM
over +-CROSS_WINDOW_S) are taken within CROSS_WINDOW_S: its pose is the same then, whatever a camera's
clock says (a camera 80 ms late has no other camera within 0.05 s)."""
CONFIRM_MIN_VIEWS = 4
"""At least this many other cameras must measure the body at that instant and agree on its translation
(8 equations or more for its 3 unknowns, so that one view that reads a wrong edge can be told from the
rest. With 3 a wrong translation was confirmed once: on the baseline session with cam03's clock 30 ms
late, klt_1's 15 mm / 1 deg offset read 37 mm by three views that happened to agree; with 4, none)."""
CONFIRM_RESIDUAL_PX = 1.0
"""The other cameras agree when one translation of the body explains each one's measured displacement
within this many px (clean views read 0.2-0.4 px on the demo); the worst is left out, one by one, while more
than CONFIRM_MIN_VIEWS remain (a camera with a late clock, a view whose shift found a shadow)."""


def _measured_px(entry: dict, c_cam: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """``(2,)`` px the image displacement of the object's centre ``c_cam (3,)`` mm (camera frame) that the
    photo measured: the turn fit's motion where one was taken (``pose_fit_T``), else ``shift_px``."""
    T = entry.get("pose_fit_T")
    if T is None:
        return np.asarray(entry["shift_px"], np.float64)
    T = np.asarray(T, np.float64)
    q = T[:3, :3] @ c_cam + T[:3, 3]
    return np.array([fx * (q[0] / q[2] - c_cam[0] / c_cam[2]), fy * (q[1] / q[2] - c_cam[1] / c_cam[2])])


def _translation_jacobian(c_cam: np.ndarray, R_cam_mocap: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """``(2, 3)`` px per mm: the image motion of the point ``c_cam (3,)`` (camera frame, mm) per translation
    of the body in the mocap frame (pinhole)."""
    X, Y, Z = (float(v) for v in c_cam)
    return np.array([[fx / Z, 0.0, -fx * X / Z ** 2], [0.0, fy / Z, -fy * Y / Z ** 2]]) @ R_cam_mocap


def cross_camera_confirm(instances: list[dict], misaligned_px: float) -> list[str | None]:
    """Flag ``misaligned`` the instances whose own photo says they are off and the other cameras confirm it
    (issue 14).

    A pose error (a marker frame re-defined, a body re-fitted) is one 3D motion of the body that every camera
    sees: each camera's photo measures its image part at the body's centre (the contour's best shift, or the
    turn fit's motion), and the other cameras at the same instant together fix the translation that one
    view cannot, the less so when its edges are weak or cluttered (an untracked person in front, a shadow
    across), which is where the one-view rule of :func:`score_image` holds back. ``instances``: one dict per
    scored instance of one body in one session, with ``t`` (its mocap instant, s), ``camera``, ``entry`` (its
    QA entry), ``corners_mm (8, 3)`` (its mesh's box corners in the mocap frame at the planned pose),
    ``c_cam (3,)`` (the body's centre in the camera frame at the planned pose, mm), ``R_cam_mocap (3, 3)``
    and ``fx``, ``fy`` (the camera's focal lengths, px). An instance that no rule
    flagged (its one-view flag cleared by :func:`cross_camera_clear` counts as unflagged: the confirm wins,
    ``annotate/qa_pass.py``) is flagged ``misaligned`` when

    * its own photo puts it more than ``misaligned_px`` away (``pose_px``) and fits better there than where
      the annotation is (``pose_fit_px < edge_px``);
    * at least CONFIRM_MIN_VIEWS other cameras measure the body within CONFIRM_WINDOW_S of it (CROSS_WINDOW_S
      when the body is still; the instance of each camera nearest in time; scored, not
      ``no_evidence``) and one translation of the body explains each of their measured displacements within
      CONFIRM_RESIDUAL_PX (least squares on the pinhole Jacobians at the centre; the worst view left out while
      more than CONFIRM_MIN_VIEWS remain);
    * and that translation moves the body by at least ``misaligned_px`` in this camera. (The direction of its
      own shift is not compared: a view that holds back because its edges are weak often found a wrong edge
      too.) A clean body's other views read no translation, and a camera with a wrong clock is the one that
      disagrees about a moving body (and sees a still one where the others do), so neither is confirmed.

    Returns, per instance, the reason it was flagged (None: unchanged)."""
    out: list[str | None] = [None] * len(instances)
    if not instances:
        return out
    t = np.array([float(x["t"]) for x in instances])
    C = np.stack([np.asarray(x["corners_mm"], np.float64) for x in instances])
    m, J, usable = [], [], []
    for x in instances:
        e = x["entry"]
        c = np.asarray(x["c_cam"], np.float64)
        ok = e.get("pose_px") is not None and "no_evidence" not in e["flags"] and c[2] > 1.0
        usable.append(ok)
        m.append(_measured_px(e, c, x["fx"], x["fy"]) if ok else None)
        J.append(_translation_jacobian(c, np.asarray(x["R_cam_mocap"], np.float64), x["fx"], x["fy"]) if ok else None)
    for i, x in enumerate(instances):
        e = x["entry"]
        if not usable[i] or e["flags"] or not e["pose_px"] > misaligned_px or not e["pose_fit_px"] < e["edge_px"]:
            continue
        views: dict[str, int] = {}     # camera -> its instance nearest in time
        near = np.flatnonzero(np.abs(t - t[i]) <= CROSS_WINDOW_S)
        still = float(np.linalg.norm(C[near] - C[i], axis=2).max()) <= CROSS_STILL_MM
        window = CROSS_WINDOW_S if still else CONFIRM_WINDOW_S
        for j in np.flatnonzero(np.abs(t - t[i]) <= window):
            cam = instances[j]["camera"]
            if usable[j] and cam != x["camera"] and (cam not in views or abs(t[j] - t[i]) < abs(t[views[cam]] - t[i])):
                views[cam] = int(j)
        js = sorted(views.values())
        if len(js) < CONFIRM_MIN_VIEWS:
            continue
        while True:                    # the worst-fitting view left out until the rest agree
            A = np.concatenate([J[j] for j in js])
            b = np.concatenate([m[j] for j in js])
            delta = np.linalg.lstsq(A, b, rcond=None)[0]
            resid = np.linalg.norm((A @ delta - b).reshape(-1, 2), axis=1)
            if resid.max() <= CONFIRM_RESIDUAL_PX or len(js) <= CONFIRM_MIN_VIEWS:
                break
            js.pop(int(np.argmax(resid)))
        pred = J[i] @ delta
        if resid.max() > CONFIRM_RESIDUAL_PX or float(np.hypot(*pred)) < misaligned_px:
            continue
        cams = ", ".join(sorted(instances[j]["camera"] for j in js))
        out[i] = (f"misaligned: the photo's edges put the object {e['pose_px']:.1f} px away and {cams} together "
                  f"move it ({pred[0]:+.1f}, {pred[1]:+.1f}) px here (a translation of "
                  f"{float(np.linalg.norm(delta)):.0f} mm) > {misaligned_px:g} px")
    return out
