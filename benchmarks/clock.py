"""Issue 13 goals of the clock estimator on cheap simulated board views (no rendering).

A demo-like rig: ``--cameras`` cameras whose clocks count epoch seconds, offsets drawn over +-10 s around the
epoch origin, drifts over +-50 ppm, a take of ``--minutes`` (>= 10), the board waved and held in turns
(``--moving``), ``--views`` board captures per camera spread over the take, PnP-like rotation noise
``--noise-deg`` per view, each view read from a random start corner. One camera is hardware-triggered
(its images name mocap frames). Prints per camera the clock error over its images (max |estimated - true
instant|, goal <= 2 ms), the board pose error that error causes at the captures (what the joint solve would
see on top of the mocap's own noise), the estimate's sigmas and the time taken (goal: <= 10 s for the rig).

    python benchmarks/clock.py [--cameras 8] [--views 30] [--minutes 12] [--moving mixed] [--seeds 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from multilog_bpy.calib.clock import estimate_clock
from multilog_bpy.calib.clock_sim import board_motion, clock_views, true_t_cam
from multilog_bpy.mocap.sync import export_frame_times_s, image_t_mocap_s, records_t_mocap_s
from multilog_bpy.session import CameraSpec, ImageRecord
from multilog_bpy.transforms import pose_error

EPOCH = 1_765_890_000.0


def run(seed: int, args) -> dict:
    rng = np.random.default_rng(seed)
    dur = args.minutes * 60.0
    traj = board_motion(dur, moving=args.moving, seed=seed)
    worst, total_s, total_cpu, rows = 0.0, 0.0, 0.0, []
    for c in range(args.cameras - 1):
        off = -EPOCH + rng.uniform(-10, 10)
        ppm = rng.uniform(-50, 50)
        tm = np.sort(rng.uniform(5.0, dur - 5.0, args.views))
        v = clock_views(traj, tm, offset_s=off, drift_ppm=ppm, ref_s=EPOCH, noise_deg=args.noise_deg,
                        seed=seed * 100 + c)
        # the camera's recording frames: every 0.2 s over the whole take (the error is taken over them too)
        t_frames_m = np.arange(5.0, dur - 5.0, 0.2)
        v_frames_cam = true_t_cam(t_frames_m, off, ppm, EPOCH)
        t0, c0 = time.perf_counter(), time.process_time()
        e = estimate_clock(v.t_cam_s, v.R_cam_board, traj, name=f"cam{c:02d}")
        dt = time.perf_counter() - t0
        total_s += dt
        total_cpu += time.process_time() - c0
        err_views = image_t_mocap_s(v.t_cam_s, e.offset_s, e.drift_ppm, e.ref_s) - tm
        err_frames = image_t_mocap_s(v_frames_cam, e.offset_s, e.drift_ppm, e.ref_s) - t_frames_m
        err = max(np.abs(err_views).max(), np.abs(err_frames).max())
        worst = max(worst, err)
        # board pose error the clock error causes at the captures
        a = traj.sample(tm).T_mocap_body
        b = traj.sample(tm + err_views).T_mocap_body
        pe = np.array([pose_error(x, y) for x, y in zip(a, b, strict=True)])
        rows.append((f"cam{c:02d}", ppm, err * 1e3, e.sigma_offset_s * 1e3, e.drift_ppm - ppm, e.sigma_drift_ppm,
                     pe[:, 0].max(), pe[:, 1].max(), dt))
    # the hardware-triggered camera: its images name export frames; the instant is that frame's time
    frames = export_frame_times_s({"board": traj})
    k = np.sort(rng.choice(frames.size, args.views, replace=False))
    recs = [ImageRecord("hw", f"cameras/hw/board/{i:04d}.png", "board", float("nan"), int(f)) for i, f in enumerate(k)]
    hw_err = float(np.abs(records_t_mocap_s(recs, CameraSpec("hw"), frames) - traj.t_mocap_s[k]).max())
    rows.append(("hw (mocap_frame)", 0.0, hw_err * 1e3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    print(f"seed {seed}: {args.cameras} cameras, {args.views} captures each over {args.minutes:.0f} min, board "
          f"{args.moving}, PnP noise {args.noise_deg} deg")
    print(f"  {'camera':<17} {'drift':>7} {'clock err':>10} {'sig off':>8} {'drift err':>10} {'sig drift':>9} "
          f"{'pose mm':>8} {'pose deg':>9} {'time':>6}")
    for r in rows:
        print(f"  {r[0]:<17} {r[1]:>+7.1f} {r[2]:>8.3f}ms {r[3]:>6.3f}ms {r[4]:>+8.2f}pp {r[5]:>9.2f} {r[6]:>8.3f} "
              f"{r[7]:>9.4f} {r[8]:>5.2f}s")
    print(f"  worst clock error {worst * 1e3:.3f} ms (goal <= 2 ms); hardware-triggered error {hw_err:.1f} s "
          f"(goal 0); clock search for the rig {total_s:.1f} s wall, {total_cpu:.1f} s CPU (goal <= 10 s)")
    return {"worst_ms": worst * 1e3, "time_s": total_s, "cpu_s": total_cpu, "hw": hw_err}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--views", type=int, default=30)
    ap.add_argument("--minutes", type=float, default=12.0)
    ap.add_argument("--moving", choices=("mixed", "waved"), default="mixed")
    ap.add_argument("--noise-deg", type=float, default=0.05)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    res = [run(s, args) for s in range(args.seeds)]
    print(f"over {len(res)} seeds: worst clock error {max(r['worst_ms'] for r in res):.3f} ms, clock search "
          f"{max(r['time_s'] for r in res):.1f} s wall / {max(r['cpu_s'] for r in res):.1f} s CPU per rig at most, "
          f"hardware-triggered max error {max(r['hw'] for r in res):.1f} s")
    return 0


if __name__ == "__main__":
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _results

    sys.exit(_results.run(main))
