"""Where the photo tune's floor comes from (issue 14): the photos' edges against the models' exact outlines.

    .venv/bin/python benchmarks/photo_floor.py SESSION [--cameras cam03,cam06] [--frames 4] [--no-fits]

For a synthetic session with ``truth/`` (the demo studio). Per camera, at the TRUE camera and the true
object poses of ``--frames`` recording frames:

* **edges**: the photo's plain sub-pixel edges (``image_edges``, sRGB and linear light) and its object
  edges (``evidence.object_edges``, as tune reads them; looked for near the silhouettes through the camera
  of ``--start``, else the true one) within 2 px of each object's outline where that object is the
  front-most surface and no other tracked object is within 3 px; their signed distance to the outline of
  the PLY's exact silhouette (8x supersampled, ``synth.raster.outline_offsets``: + outside, - inside),
  median per side of the outline (by its outward normal in the image). A side that lies off by a pixel
  while the others do not is what the image shows there (a shadow beside a dark object, a rim's inner
  edge), not a misplaced model.
* **fits** (unless ``--no-fits``): the photo fit (``build_contour_objective(..., 'photos')`` and
  ``tune_camera_contour``, guards off) started from the truth (or ``--start CALIBRATION``), on the photos'
  plain edges with the coarse outline band (``object_edges=False``, the tune before the fix), on their
  object edges with the fine outline (tune's default), and on *ideal* edges: the boundaries of the PLYs
  rasterised at the true poses (what a perfect photo's edges would be, to the pixel), with the coarse
  outline band and with the hand masks' fine (4x) outline. The mean vertex reprojection error against the
  true camera where each ends.

The studio's rendering itself is checked in tests/test_render_outline.py (Cycles' Object Index equals our
rasteriser's pixel for pixel; its RGB edges lie on the projected outline within 0.03 px).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from multilog_bpy.calibration import read_calibration
from multilog_bpy.evidence.edges import edge_map, image_edges, smooth_boundary_points
from multilog_bpy.evidence.object_edges import object_edges
from multilog_bpy.mesh import read_ply
from multilog_bpy.mocap import load_session_trajectories
from multilog_bpy.mocap.glitches import GlitchLimits, without_glitches
from multilog_bpy.session import load_session
from multilog_bpy.synth.raster import outline_offsets, rasterize_scene
from multilog_bpy.transforms import invert_T
from multilog_bpy.tuning.contour_fit import ContourObjective
from multilog_bpy.tuning.evidence_tune import build_contour_objective, tune_camera_contour

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tuning_accuracy import camera_errors  # noqa: E402

SIDES = (("right", -45.0), ("down", 45.0), ("left", 135.0), ("up", -135.0))


def frame_raster(truth, cam: str, line: dict, meshes: dict):
    """The tracked objects of one frame rasterised at their true poses through the true camera."""
    names = list(line["T_mocap_obj"])
    T_cam_mocap = invert_T(truth[cam].T_mocap_cam)
    Ts = [T_cam_mocap @ np.array(line["T_mocap_obj"][n]) for n in names]
    return names, Ts, rasterize_scene(truth[cam].camera, [meshes[n] for n in names], Ts)


def edge_offsets(session_dir: Path, truth, cam: str, lines: list, meshes: dict, start=None) -> dict:
    """``{object: {encoding: (N,) offsets, encoding + '_out': (N, 2) outward normals}}`` over ``lines``;
    encodings ``srgb`` and ``linear`` (the plain edges) and ``object`` (the object edges, looked for near the
    silhouettes through ``start``'s camera, default the truth's)."""
    out: dict = {}
    camera = truth[cam].camera
    start = truth if start is None else start
    for line in lines:
        photo = cv2.imread(str(session_dir / line["image"]))
        names, Ts, rr = frame_raster(truth, cam, line, meshes)
        _, Ts0, rr0 = frame_raster(start, cam, line, meshes)
        plain = image_edges(photo)
        edges = {"srgb": plain, "linear": image_edges(photo, linear=True),
                 "object": object_edges(photo, rr0.masks, [T[2, 3] for T in Ts0], fallback=plain)}
        for i, n in enumerate(names):
            front = rr.ids == i
            if front.sum() < 100:
                continue
            others = cv2.dilate(((rr.ids >= 0) & ~front).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
            ys, xs = np.nonzero(rr.masks[i])
            box = (max(xs.min() - 8, 0), max(ys.min() - 8, 0), min(xs.max() + 9, camera.width),
                   min(ys.max() + 9, camera.height))
            for enc, em in edges.items():
                p = em.points_px
                k = (p[:, 0] >= box[0]) & (p[:, 0] < box[2]) & (p[:, 1] >= box[1]) & (p[:, 1] < box[3])
                p = p[k]
                xi = np.clip(np.rint(p[:, 0]).astype(int), 0, camera.width - 1)
                yi = np.clip(np.rint(p[:, 1]).astype(int), 0, camera.height - 1)
                p = p[~others[yi, xi]]
                off = outline_offsets(camera, meshes[n], Ts[i], p, box=box)
                near = np.abs(off.offset_px) < 2.0
                d = out.setdefault(n, {})
                d.setdefault(enc, []).append(off.offset_px[near])
                d.setdefault(enc + "_out", []).append(off.outward[near])
    return {n: {k: np.concatenate(v) for k, v in d.items()} for n, d in out.items()}


def side_line(off: np.ndarray, outward: np.ndarray) -> str:
    ang = np.degrees(np.arctan2(outward[:, 1], outward[:, 0]))
    parts = []
    for name, lo in SIDES:
        on = (ang - lo) % 360.0 < 90.0
        parts.append(f"{name} {np.median(off[on]):+.2f} ({on.sum()})" if on.sum() >= 10 else f"{name}    -  ")
    return "  ".join(parts)


def ideal_objective(obj: ContourObjective, truth, cam: str, by_image: dict, meshes: dict,
                    max_gap_s: float) -> ContourObjective:
    """``obj`` with each photo's edges replaced by the boundaries of the true raster's objects (normals
    from the blurred masks, as for hand masks: the staircase's axis-aligned normals fail the orientation test
    along slanted outlines, and a fit on them does not move at all)."""
    images = []
    for im in obj.images:
        _, _, rr = frame_raster(truth, cam, by_image[im.image], meshes)
        pts, nrm = zip(*[smooth_boundary_points(rr.ids == k) for k in np.unique(rr.ids) if k >= 0], strict=True)
        em = edge_map(np.concatenate(pts), np.concatenate(nrm), rr.ids.shape)
        images.append(replace(im, terms=(replace(im.terms[0], edges=em),)))
    return ContourObjective(obj.camera, images, obj.objects, max_gap_s=max_gap_s)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("session", type=Path)
    ap.add_argument("--cameras", default="", help="comma-separated (default: all)")
    ap.add_argument("--frames", type=int, default=4, help="recording frames per camera for the edge offsets")
    ap.add_argument("--no-fits", action="store_true", help="only the edge offsets")
    ap.add_argument("--start", type=Path, help="start the fits from this calibration (default: the truth)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    sd = args.session
    session = load_session(sd)
    truth = read_calibration(sd / "truth" / "calibration.json")
    lines = [json.loads(x) for x in (sd / "truth" / "image_poses.jsonl").read_text().splitlines() if x.strip()]
    by_image = {x["image"]: x for x in lines}
    meshes = {o.name: read_ply(o.mesh) for o in session.objects}
    classes = {o.name: o.object_class for o in session.objects}
    cams = [c for c in args.cameras.split(",") if c] or sorted(truth.cameras)
    traj = None
    fits = []
    for cam in cams:
        frames = [x for x in lines if x["camera"] == cam and "/frames/" in "/" + x["image"]]
        pick = [frames[int(i)] for i in np.unique(np.linspace(0, len(frames) - 1, args.frames).round())]
        start = read_calibration(args.start) if args.start else truth
        offs = edge_offsets(sd, truth, cam, pick, meshes, start)
        print(f"=== {cam}: photo edges against the PLY's exact outline at the truth, median px per side "
              f"(+ outside), {len(pick)} frames")
        for n in sorted(offs):
            for enc in ("srgb", "linear", "object"):
                o = offs[n][enc]
                if len(o) < 20:
                    continue
                print(f"  {n:<14} {classes.get(n, ''):<18} {enc:<6} all {np.median(o):+.2f} ({len(o)})  "
                      + side_line(o, offs[n][enc + '_out']))
        if args.no_fits:
            continue
        if traj is None:
            traj, _ = without_glitches(session, load_session_trajectories(session), GlitchLimits.of_session(session))
        plain = build_contour_objective(session, start, cam, traj, "photos", object_edges=False)
        obj = build_contour_objective(session, start, cam, traj, "photos")
        tc = not (session.images(cam, "frames") and all(r.mocap_frame is not None
                                                         for r in session.images(cam, "frames")))
        row = [cam]
        ideal = ideal_objective(plain, truth, cam, by_image, meshes, session.mocap.max_gap_s)
        fine = ContourObjective(ideal.camera, [replace(im, fine_outline=True) for im in ideal.images], ideal.objects,
                                max_gap_s=session.mocap.max_gap_s)
        for o in (plain, obj, ideal, fine):
            tuned, _ = tune_camera_contour(o, start, cam, evidence="photos", tune_clock=tc, min_gain_sigmas=0.0,
                                             min_holdout_sigmas=0.0, holdout_tolerance_px=1e9)
            row.append(camera_errors(session, truth, tuned, cam, frames)["reproj_px"])
        fits.append(row)
    if fits:
        print(f"=== fits from {args.start or 'the TRUE camera'}, guards off: vertex reprojection error px where "
              "each ends")
        print(f"{'camera':<8} {'plain edges':>12} {'object edges':>13} {'ideal edges':>12} "
              f"{'ideal, fine outline':>20}")
        for cam, a, b, c, d in fits:
            print(f"{cam:<8} {a:12.3f} {b:13.3f} {c:12.3f} {d:20.3f}")
        means = [np.mean([r[k] for r in fits]) for k in (1, 2, 3, 4)]
        print(f"{'mean':<8} {means[0]:12.3f} {means[1]:13.3f} {means[2]:12.3f} {means[3]:20.3f}")
    return 0


if __name__ == "__main__":
    import _results

    sys.exit(_results.run(main, section=lambda argv: "photo_floor-" + Path(argv[0]).resolve().parent.name))
