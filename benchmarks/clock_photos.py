"""Issue 13, point "from the recording frames": how much a camera's recording photos say about its clock.

For each camera of a rendered session (Cycles: the quick demo's ``session/`` from ``make demo``, or any
``multilog synth`` output with ``truth/``), the photo evidence's contour score
(``tuning.evidence_tune.build_contour_objective``, robust RMS px, lower is better) over clock offsets of
+-20 ms around the true one, the camera held at its true pose and at a calibration's pose (``--calibration``,
e.g. the demo's joint ``calibration.json``). A clock the photos could pin to 2 ms shows a clear minimum within
2 ms of 0; a flat curve (changes within the score's noise) pins nothing. Prints the curves, the parabola
minimum near the best grid point, and the calibration's clock error at the frames.

    python benchmarks/clock_photos.py SESSION [--calibration CAL.json] [--cameras cam01,cam03]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("session")
    ap.add_argument("--calibration", default=None, help="a calibration whose poses are tried too")
    ap.add_argument("--cameras", default=None, help="comma-separated (default: every camera with frames)")
    ap.add_argument("--range-ms", type=float, default=20.0)
    ap.add_argument("--step-ms", type=float, default=2.0)
    ap.add_argument("--moving-mm-s", type=float, default=0.0,
                    help="score only the objects moving faster than this at each frame (mm/s, from the mocap: "
                         "a still object's outline says nothing about the clock and dilutes the score; 0: all)")
    args = ap.parse_args()
    from multilog_bpy.calibration import read_calibration
    from multilog_bpy.mocap import load_session_trajectories
    from multilog_bpy.session import load_session
    from multilog_bpy.tuning.evidence_tune import build_contour_objective

    s = load_session(args.session)
    truth = read_calibration(Path(args.session) / "truth" / "calibration.json")
    est = read_calibration(args.calibration) if args.calibration else None
    trajs = load_session_trajectories(s)
    d = np.arange(-args.range_ms, args.range_ms + 1e-9, args.step_ms) * 1e-3
    names = args.cameras.split(",") if args.cameras else [c.name for c in s.cameras if s.images(c.name, "frames")]
    print(f"offsets tried (ms from the truth): {' '.join(f'{x * 1e3:+.0f}' for x in d)}")
    for n in names:
        t0, c0 = time.perf_counter(), time.process_time()
        obj = build_contour_objective(s, truth, n, trajs, "photos")
        ct = truth[n]
        if args.moving_mm_s > 0:
            obj = _moving_only(obj, s, trajs, ct.clock_offset_s, args.moving_mm_s)
        t_cam = [r.t_cam_s for r in s.images(n, "frames")]
        tt = ct.t_mocap_s(t_cam)
        line = f"{n}: {len(obj)} frames over {tt.max() - tt.min():.1f} s"
        if est is not None:
            err_ms = float(np.mean(est[n].t_mocap_s(t_cam) - tt)) * 1e3
            line += f"; the calibration's clock error at the frames {err_ms:+.2f} ms"
        print(line)
        poses = [("true pose", ct.T_mocap_cam)] + ([("calibration's pose", est[n].T_mocap_cam)] if est else [])
        for label, T in poses:
            sc = np.array([obj.score(T, ct.clock_offset_s + x).robust_rms_px for x in d])
            k = int(np.argmin(sc))
            xm = d[k]
            if 0 < k < len(d) - 1:
                den = sc[k - 1] - 2 * sc[k] + sc[k + 1]
                if den > 0:
                    xm = d[k] + 0.5 * (sc[k - 1] - sc[k + 1]) / den * (d[1] - d[0])
            print(f"  {label}: best {xm * 1e3:+.2f} ms; score range {sc.max() - sc.min():.4f} px; "
                  + " ".join(f"{v:.3f}" for v in sc))
        print(f"  ({time.perf_counter() - t0:.0f} s wall, {time.process_time() - c0:.0f} s CPU)")
    return 0


def _moving_only(obj, session, trajs, offset_s: float, min_mm_s: float):
    """``obj`` with each image's objects cut to those whose mocap speed at its instant (``t_cam_s +
    offset_s``; central difference over +-50 ms) exceeds ``min_mm_s``; images left with none are dropped."""
    import dataclasses

    from multilog_bpy.tuning.contour_fit import ContourObjective

    body = {o.name: o.body for o in session.objects}
    images = []
    for im in obj.images:
        t = im.t_exact_s if np.isfinite(im.t_exact_s) else im.t_cam_s + offset_s
        keep = []
        for o in im.objects:
            smp = trajs[body[o]].sample(np.array([t - 0.05, t + 0.05]), max_gap_s=0.2)
            if smp.valid.all() and np.linalg.norm(np.diff(smp.T_mocap_marker[:, :3, 3], axis=0)) / 0.1 > min_mm_s:
                keep.append(o)
        if keep:
            images.append(dataclasses.replace(im, objects=tuple(keep)))
    print(f"  moving objects (> {min_mm_s:.0f} mm/s): "
          + ", ".join(sorted({o for im in images for o in im.objects})) + f" in {len(images)} frames")
    return ContourObjective(obj.camera, images, obj.objects, max_gap_s=obj.max_gap_s)


if __name__ == "__main__":
    import sys

    import _results

    sys.exit(_results.run(main))
