"""Session glue of the contour method: a camera's :class:`~.contour_fit.ContourObjective` from its hand
masks, its photos or both, and the tuning of one camera with the held-out guard.

Evidence (``--evidence``): ``masks`` (each hand mask's boundary, holes filled, scores its own object),
``photos`` (each recording frame's sub-pixel edges, optionally its foreground's boundary,
:mod:`multilog_bpy.evidence.session`), ``both`` (all of these terms), ``auto`` (``masks`` where the session
has a ``masks/<camera>/`` folder with PNG files, ``photos`` otherwise).

Guard: whole images are held out of the fit (:func:`~.objective.split_holdout`, every 4th by default);
their contour score (robust RMS, px) is computed before and after, and a correction that raises it by more
than ``holdout_tolerance_px`` is rejected. It must also be significantly better on the held-out images:
their paired per-(image, object) gains (:meth:`~.contour_fit.ContourObjective.paired_gains`) must average
more than ``MIN_HOLDOUT_SIGMAS`` standard errors of their mean. Where there are masks, the held-out masks'
IoU must not fall by more than ``holdout_tolerance`` either (the IoU guard of the other methods). With
``masks`` evidence alone that IoU guard is the only one: the contour-score guards (these and
``MIN_GAIN_SIGMAS``) answer the photos' shading and texture, and refused real corrections on hand masks.
"""

from __future__ import annotations

import logging

import numpy as np

from ..calibration import Calibration
from ..errors import InputError
from ..evidence.edges import edge_map, smooth_boundary_points
from ..evidence.object_edges import ObjectEdgeOptions
from ..evidence.session import build_camera_evidence, scene_objects
from ..session import Session
from .contour_fit import ContourImage, ContourObjective, EdgeTerm, fit_contours
from .objective import CameraObjective, fill_enclosed_holes, split_holdout
from .search import camera_change

log = logging.getLogger(__name__)

EVIDENCE = ("auto", "masks", "photos", "both")


MIN_HOLDOUT_SIGMAS = 3.0
"""A correction is kept only when the held-out images' paired per-(image, object) gains
(:meth:`~.contour_fit.ContourObjective.paired_gains`) average more than this many standard errors of their
mean. It replaces a fixed 0.02 px on the held-out robust RMS, which a real correction could not show: on the
baseline demo from the paper calibration cam03 went from 0.635 to 0.315 px vertex error for a held-out RMS
gain of 0.007 px (refused), the paired gain is 3.3 sigma over 45 (image, object) pairs; the 8 fits started
from the joint calibration, which only move cameras worse (to 0.13-0.31 px), give at most 2.8 sigma there,
but for two (3.6 and 3.2 sigma) that the other guards refuse (docs/tuning.md)."""

MIN_GAIN_SIGMAS = 2.0
"""... and when the fit images' own per-image gains (score before - after) average more than this many
standard errors of their mean: a correction that some images like and others dislike is shading and
texture, not a camera error (the quick demo at half resolution: +0.007 +- 0.007 px over 8 images moved a
camera 8 mm and 9 ms off the truth, with a held-out 'gain' of 0.024 px on 2 images)."""


def gain_significance(before_px: np.ndarray, after_px: np.ndarray) -> tuple[float, float, int]:
    """Per-image gains ``before - after`` (NaN images left out): ``(mean px, standard error px, n)``; the
    standard error is inf for fewer than 2 images."""
    return mean_and_error(np.asarray(before_px, dtype=np.float64) - np.asarray(after_px, dtype=np.float64))


def mean_and_error(gains: np.ndarray) -> tuple[float, float, int]:
    """``(mean, standard error of the mean, n)`` of the finite ``gains``; the standard error is inf for
    fewer than 2 of them."""
    g = np.asarray(gains, dtype=np.float64)
    g = g[np.isfinite(g)]
    if len(g) < 2:
        return (float(g.mean()) if len(g) else 0.0), float("inf"), len(g)
    return float(g.mean()), float(g.std(ddof=1) / np.sqrt(len(g))), len(g)

def has_masks(session: Session, camera: str) -> bool:
    """Whether ``masks/<camera>/`` holds any PNG file."""
    folder = session.masks_dir() / camera
    return folder.is_dir() and any(folder.glob("*.png"))


def resolve_evidence(session: Session, camera: str, evidence: str) -> str:
    """``masks``, ``photos`` or ``both`` for ``camera`` (``auto``: masks where it has masks, else photos)."""
    if evidence not in EVIDENCE:
        raise InputError(f"unknown evidence {evidence!r} (choose from {', '.join(EVIDENCE)})")
    if evidence == "auto":
        return "masks" if has_masks(session, camera) else "photos"
    return evidence


def mask_images(mask_objective: CameraObjective) -> list[ContourImage]:
    """One :class:`ContourImage` per masked image: the boundary of each mask (enclosed holes filled;
    :func:`~multilog_bpy.evidence.edges.smooth_boundary_points`) in one edge map of the image; every
    object of the objective is placed (occluders too), each mask's object is scored, and silhouettes are
    hole-filled like the masks."""
    cam = mask_objective.camera
    by_image: dict = {}
    for o in mask_objective.observations:
        by_image.setdefault((o.t_cam_s, o.image), []).append(o)
    out = []
    for (t, image), obs in sorted(by_image.items()):
        pts, nrm = [], []
        for o in obs:  # each mask on its box grown by a margin (the blur of the normals needs room)
            x0, y0, x1, y1 = o.rect
            g = 4
            bx0, by0, bx1, by1 = max(x0 - g, 0), max(y0 - g, 0), min(x1 + g, cam.width), min(y1 + g, cam.height)
            m = np.zeros((by1 - by0, bx1 - bx0), bool)
            m[y0 - by0:y1 - by0, x0 - bx0:x1 - bx0] = fill_enclosed_holes(o.mask)
            p, n = smooth_boundary_points(m)
            p = p + np.array([bx0, by0], dtype=np.float64)
            pts.append(p)
            nrm.append(n)
        em = edge_map(np.concatenate(pts), np.concatenate(nrm), (cam.height, cam.width))
        term = EdgeTerm(em, 1.0, None, frozenset(o.object_name for o in obs), outward=True)
        out.append(ContourImage(image, float(t), tuple(mask_objective.objects), (term,), fill_holes=True,
                                fine_outline=True, t_exact_s=obs[0].t_exact_s))
    return out


def build_contour_objective(session: Session, calibration: Calibration, camera: str, trajectories: dict,
                            evidence: str, *, mask_objective: CameraObjective | None = None,
                            meshes: dict | None = None, dropped: list | None = None,
                            fg_weight: float = 0.0, object_edges: bool = True) -> ContourObjective:
    """The :class:`ContourObjective` of ``camera`` for ``evidence`` (``masks``, ``photos`` or ``both``;
    see module). ``mask_objective``: the camera's mask objective (needed for masks and both).
    ``fg_weight``: weight of the photos' foreground-boundary term (0: not used). ``object_edges``: the
    photos' edges are their object edges (:mod:`~multilog_bpy.evidence.object_edges`), scored on the fine
    outline as hand masks are; False: their plain edges on the coarse outline band (before issue 14's
    photo floor was fixed; benchmarks/photo_floor.py compares them)."""
    dropped = [] if dropped is None else dropped
    objects = scene_objects(session, calibration, camera, trajectories, meshes=meshes, dropped=dropped)
    images: list[ContourImage] = []
    if evidence in ("masks", "both"):
        if mask_objective is None:
            raise InputError(f"camera {camera!r}: mask evidence needs the mask objective")
        images += [ContourImage(im.image, im.t_cam_s, tuple(objects), im.terms, im.fill_holes, im.fine_outline,
                                im.t_exact_s)
                   for im in mask_images(mask_objective)]
    if evidence in ("photos", "both"):
        ev = build_camera_evidence(session, calibration, camera, trajectories, objects=objects,
                                   object_edge_options=ObjectEdgeOptions() if object_edges else None)
        dropped.extend(ev.dropped)
        for f in ev.frames:
            terms = [EdgeTerm(f.edges, 1.0)]
            if fg_weight > 0:
                terms.append(EdgeTerm(f.fg_edges, fg_weight, f.fg_valid, outward=True))
            images.append(ContourImage(f.record.path, f.t_cam_s, tuple(objects), tuple(terms),
                                       fine_outline=object_edges, t_exact_s=f.t_exact_s))
    return ContourObjective(calibration[camera].camera, images, objects, max_gap_s=session.mocap.max_gap_s)


def tune_camera_contour(objective: ContourObjective, calibration: Calibration, camera: str, *,
                        evidence: str, mask_objective: CameraObjective | None = None,
                        holdout_fraction: float = 0.25, holdout_tolerance: float = 0.0,
                        holdout_tolerance_px: float = 0.0, min_holdout_sigmas: float = MIN_HOLDOUT_SIGMAS,
                        min_gain_sigmas: float = MIN_GAIN_SIGMAS,
                        tune_clock: bool = True, **fit_options):
    """Tune one camera with :func:`~.contour_fit.fit_contours` on ``objective`` (held-out images kept out
    of the fit, the guard of the module); returns ``(calibration, CameraTuningReport)`` as
    :func:`~.tune.tune_camera` does."""
    from .tune import CameraTuningReport

    cc = calibration[camera]
    if not len(objective):
        return calibration, CameraTuningReport(camera, "contour", 0, 0, None, None, None, None, False,
                                               f"no {evidence} evidence", evidence=evidence)
    if evidence == "masks" and mask_objective is not None and len(mask_objective):
        # hand masks: the held-out masks' IoU guards the fit (as for the IoU methods); the contour-score
        # guards are for the photos' shading and texture. On masks traced within ~1 px they refused real
        # corrections (baseline demo from the paper calibration: 5 of 8 cameras kept, 0.47 px mean; with
        # the IoU guard alone all 8 tuned, 0.24 px mean)
        min_gain_sigmas, min_holdout_sigmas, holdout_tolerance_px = 0.0, 0.0, np.inf
    fit_idx, hold_idx = split_holdout(objective.images, holdout_fraction)
    fit, hold = objective.subset(fit_idx), objective.subset(hold_idx)
    held_names = {objective.images[i].image for i in hold_idx}
    res = fit_contours(fit, cc.T_mocap_cam, cc.clock_offset_s, tune_clock=tune_clock, **fit_options)
    T1, off1 = res.T_mocap_cam, res.clock_offset_s
    accepted, note = res.accepted, res.note
    hb = ha = None
    if accepted and min_gain_sigmas > 0:
        gain, se, n_img = gain_significance(fit.image_scores(cc.T_mocap_cam, cc.clock_offset_s),
                                            fit.image_scores(T1, off1))
        if not gain > min_gain_sigmas * se:
            accepted = False
            note = (f"the fit images' gain {gain:+.3f} +- {se:.3f} px (standard error over {n_img} images) is "
                    f"below {min_gain_sigmas:g} sigma: no significant gain; initial pose kept")
    if len(hold):
        hold.offset_px = res.offset_px  # the offset of the masks' regions fitted on the fit images
        hb = hold.score(cc.T_mocap_cam, cc.clock_offset_s).robust_rms_px
        ha = hold.score(T1, off1).robust_rms_px
        if accepted and ha > hb + holdout_tolerance_px:
            accepted = False
            note = f"held-out contour score rose from {hb:.3f} to {ha:.3f} px (over-fit?); initial pose kept"
        elif accepted and min_holdout_sigmas > 0:
            # the paired gains: a camera error moves every held-out contour the same way, shading and
            # texture edges move some points closer and others away
            gain, se, n_pairs = mean_and_error(hold.paired_gains(cc.T_mocap_cam, cc.clock_offset_s, T1, off1))
            if not gain > min_holdout_sigmas * se:
                accepted = False
                note = (f"held-out paired gain {gain:+.4f} +- {se:.4f} px^2 (standard error over {n_pairs} "
                        f"image-object pairs) is below {min_holdout_sigmas:g} sigma: no significant gain; "
                        "initial pose kept")
    ious = [None, None, None, None]
    if mask_objective is not None and len(mask_objective):
        m_fit = [i for i, o in enumerate(mask_objective.observations) if o.image not in held_names]
        m_hold = [i for i, o in enumerate(mask_objective.observations) if o.image in held_names]
        mf = mask_objective.subset(m_fit) if m_fit else None
        mh = mask_objective.subset(m_hold) if m_hold else None
        ious = [mf.mean_iou(cc.T_mocap_cam, cc.clock_offset_s) if mf else None,
                mf.mean_iou(T1, off1) if mf else None,
                mh.mean_iou(cc.T_mocap_cam, cc.clock_offset_s) if mh else None,
                mh.mean_iou(T1, off1) if mh else None]
        if accepted and ious[2] is not None and ious[3] < ious[2] - holdout_tolerance:
            accepted = False
            note = f"held-out IoU fell from {ious[2]:.4f} to {ious[3]:.4f} (over-fit?); initial pose kept"
    if not accepted:
        T1, off1 = cc.T_mocap_cam, cc.clock_offset_s
        ious[1], ious[3] = ious[0], ious[2]
        ha = hb
    if note:
        log.warning("camera %s: %s", camera, note)
    change = camera_change(cc.T_mocap_cam, T1)
    report = CameraTuningReport(
        camera=camera, method="contour", n_fit=len(fit), n_holdout=len(hold),
        fit_iou_before=ious[0], fit_iou_after=ious[1], holdout_iou_before=ious[2], holdout_iou_after=ious[3],
        accepted=accepted, note=note, translation_mm=change["translation_mm"],
        along_view_mm=change["along_view_mm"], rotation_deg=change["rotation_deg"],
        clock_ms=(off1 - cc.clock_offset_s) * 1000.0, centre_shift_mm=tuple(change["centre_shift_mm"]),
        n_evaluations=res.n_evaluations, seconds=res.seconds, evidence=evidence,
        fit_px_before=res.score_before.robust_rms_px,
        fit_px_after=res.score_after.robust_rms_px if accepted else res.score_before.robust_rms_px,
        holdout_px_before=hb, holdout_px_after=ha)
    extra = dict(cc.extra)
    extra["tuning"] = {k: v for k, v in report.to_dict().items() if k not in ("camera", "seconds")}
    calibration = calibration.with_camera(camera, T_mocap_cam=T1, clock_offset_s=off1, extra=extra)
    return calibration, report
