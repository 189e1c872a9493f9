"""Paper PnP versus joint solve on a simulated rig shaped like the demo studio (plain data, no images).

8 cameras 1296x1024, fx ~700, k1 -0.25, on a 5 m ring at 4 m height; a 5x8 board of 120 mm squares shown
3-8 m from each camera, 20 views per camera; corner noise 0.15 px; the session's board offset 10 mm /
1 deg off. Optionally the intrinsics the solver gets are perturbed (principal point by --c-error-px,
focal by --f-error-px) to show what imperfect Zhang intrinsics cost.

    .venv/bin/python benchmarks/calib_joint.py [--seeds 3] [--c-error-px 0.5] [--refine-intrinsics]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from multilog_bpy.calib.intrinsics import calibrate_intrinsics
from multilog_bpy.calib.joint import solve_joint
from multilog_bpy.calib.localize import orient_views, solve_paper
from multilog_bpy.calib.simulate import simulate_rig
from multilog_bpy.transforms import pose_error


def run(seed: int, args) -> dict:
    rig = simulate_rig(n_cameras=8, n_views=args.views, radius_mm=5000, height_mm=4000, cols=5, rows=8,
                       square_mm=120, noise_px=args.noise_px, width=1296, height=1024, f_px=700,
                       dist=(-0.25, 0.08, 0.0, 0.0, 0.0), distance_mm=(3000, 8000), seed=seed)
    rng = np.random.default_rng(100 + seed)
    cams, free = {}, {}
    if args.zhang:
        close = simulate_rig(n_cameras=8, n_views=args.zhang, radius_mm=5000, height_mm=4000, cols=5, rows=8,
                             square_mm=120, noise_px=args.noise_px, width=1296, height=1024, f_px=700,
                             dist=(-0.25, 0.08, 0.0, 0.0, 0.0), distance_mm=(1200, 2500), seed=1000 + seed)
        for n in rig.cameras:
            free[n] = [v.corners_px for v in close.views[n]]
            # Zhang on close-ups + board views (corner order is irrelevant for Zhang up to a proper pose)
            allc = free[n] + [v.corners_px for v in rig.views[n]]
            cams[n] = calibrate_intrinsics(allc, rig.grid_corner0_mm, (1296, 1024), name=n).camera
    for n, c in rig.cameras.items():
        if args.zhang:
            continue
        K = c.K.copy()
        d = rng.normal(size=2)
        K[:2, 2] += args.c_error_px * d / np.linalg.norm(d)
        K[0, 0] += args.f_error_px
        K[1, 1] += args.f_error_px
        cams[n] = c.with_(K=K)
    t0 = time.perf_counter()
    oriented, paper = {}, {}
    for n, c in cams.items():
        oriented[n], _ = orient_views(c, rig.views[n], rig.T_marker_corner0_nominal, rig.grid_corner0_mm,
                                      rig.cols, rig.rows, name=n)
        paper[n] = solve_paper(c, oriented[n], rig.T_marker_corner0_nominal, rig.grid_corner0_mm)
    t1 = time.perf_counter()
    j = solve_joint(cams, oriented, {n: r.T_mocap_cam for n, r in paper.items()}, rig.T_marker_corner0_nominal,
                    rig.grid_corner0_mm, refine_intrinsics=args.refine_intrinsics, free_views=free or None)
    t2 = time.perf_counter()
    pe = np.array([pose_error(paper[n].T_mocap_cam, rig.T_mocap_cam[n]) for n in cams])
    je = np.array([pose_error(j.cameras[n].T_mocap_cam, rig.T_mocap_cam[n]) for n in cams])
    sig = np.array([[j.cameras[n].sigma_center_mm, j.cameras[n].sigma_rotation_deg] for n in cams])
    bt, br = pose_error(j.T_marker_corner0, rig.T_marker_corner0_true)
    ce = np.array([[max(abs(cams[n].fx - rig.cameras[n].fx), abs(cams[n].fy - rig.cameras[n].fy)),
                    np.hypot(cams[n].cx - rig.cameras[n].cx, cams[n].cy - rig.cameras[n].cy),
                    max(abs(j.cameras[n].camera.fx - rig.cameras[n].fx),
                        abs(j.cameras[n].camera.fy - rig.cameras[n].fy)),
                    np.hypot(j.cameras[n].camera.cx - rig.cameras[n].cx, j.cameras[n].camera.cy - rig.cameras[n].cy)]
                   for n in cams])
    print(f"     K errors median: start f {np.median(ce[:, 0]):.2f} c {np.median(ce[:, 1]):.2f} px; "
          f"after joint f {np.median(ce[:, 2]):.2f} c {np.median(ce[:, 3]):.2f} px")
    return {"paper": pe, "joint": je, "sigma": sig, "board": (bt, br), "t_paper": t1 - t0, "t_joint": t2 - t1}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--noise-px", type=float, default=0.15)
    ap.add_argument("--c-error-px", type=float, default=0.0)
    ap.add_argument("--f-error-px", type=float, default=0.0)
    ap.add_argument("--refine-intrinsics", action="store_true")
    ap.add_argument("--zhang", type=int, default=0, help="intrinsics by Zhang from this many close-ups + the "
                    "board views (then also free views of the joint when refining)")
    args = ap.parse_args()
    print(f"8 cameras x {args.views} views, noise {args.noise_px} px, intrinsics error c {args.c_error_px} px, "
          f"f {args.f_error_px} px, Zhang close-ups {args.zhang}, refine intrinsics {args.refine_intrinsics}")
    print(f"{'seed':>4} {'method':<6} {'med mm':>8} {'max mm':>8} {'med deg':>8} {'max deg':>8} "
          f"{'board mm':>9} {'board deg':>9} {'time s':>7}")
    for seed in range(args.seeds):
        r = run(seed, args)
        for m in ("paper", "joint"):
            e = r[m]
            b = ("10.000", "1.0000") if m == "paper" else (f"{r['board'][0]:.3f}", f"{r['board'][1]:.4f}")
            t = r["t_paper"] if m == "paper" else r["t_joint"]
            print(f"{seed:>4} {m:<6} {np.median(e[:, 0]):8.3f} {e[:, 0].max():8.3f} {np.median(e[:, 1]):8.4f} "
                  f"{e[:, 1].max():8.4f} {b[0]:>9} {b[1]:>9} {t:7.2f}")
        print(f"{'':>4} {'sigma':<6} {np.median(r['sigma'][:, 0]):8.3f} {r['sigma'][:, 0].max():8.3f} "
              f"{np.median(r['sigma'][:, 1]):8.4f} {r['sigma'][:, 1].max():8.4f}")


if __name__ == "__main__":
    import sys

    import _results

    sys.exit(_results.run(main))
