"""The motion-based clock estimator on real data: a Vicon stream and a camera's own target-based pose stream
of one hand-held rig, on two clocks (``/work/shared/data/vicon-ros-poses``, see its README).

The camera stream plays the board views, the Vicon stream the mocap. The coarse offset, with no prior,
comes from :func:`~multilog_bpy.calib.clock.estimate_clock` (rotation angles of pose pairs) on the camera
stream taken 1 in 5; the fine one from :func:`~multilog_bpy.calib.clock.estimate_clock_motion` (every
orientation against the Vicon stream interpolated at its instant, through the unknown hand-eye and world
rotations; the whole angular-velocity vector, robust, whitened). Prints (``t_vicon = t_cam + offset``):

- the offset on the whole streams, on each stream subsampled (1/2, 1/3, 1/5 of the camera's at two
  starts, 1/2 and 1/4 of the Vicon's) and on halves of the camera stream, and their spreads (goal:
  within 2 ms), and from coarse answers 30 ms off (the fine fit's basin);
- the offset in 5 s windows: how much the stamps' own latency varies along the recording (what bounds the
  halves' agreement), and the whole-stream 1-sigma that scatter implies;
- the aligned rotation rates (camera vs Vicon mapped by the hand-eye rotation, over the same camera sample
  intervals): RMS difference at the estimate and at offsets around it, against what the streams' noise
  alone gives (the orientation residual's per-axis noise, sqrt 2 / dt over an interval).

    python benchmarks/clock_real.py [DATA_DIR] [--no-record]
"""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from multilog_bpy.calib.clock import estimate_clock, estimate_clock_motion
from multilog_bpy.mocap.trajectory import trajectory_from_arrays

DATA = Path("/work/shared/data/vicon-ros-poses/prime_sense_1")


def read_stream(path: Path, body: str):
    """``stamp, x, y, z, qx, qy, qz, qw`` (s, m) -> Trajectory (mm)."""
    a = np.loadtxt(path, delimiter=",")
    a = a[np.argsort(a[:, 0], kind="stable")]
    keep = np.concatenate([[True], np.diff(a[:, 0]) > 0])
    a = a[keep]
    return trajectory_from_arrays(body, a[:, 0], a[:, 4:8], a[:, 1:4] * 1000.0, source=str(path))


def body_rates(t: np.ndarray, R: np.ndarray, lag: int = 1) -> np.ndarray:
    """Body-frame rotation rate vectors (deg/s) from sample i to i + lag, (N-lag, 3)."""
    return np.degrees(Rotation.from_matrix(np.einsum("nba,nbc->nac", R[:-lag], R[lag:])).as_rotvec()) \
        / (t[lag:] - t[:-lag])[:, None]


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0]) if argv else DATA
    cam = read_stream(next(root.glob("*camera*.csv")), "camera")
    vic = read_stream(next(root.glob("*vicon*.csv")), "rig")
    tc, Rc = cam.t_mocap_s, cam.T_mocap_body[:, :3, :3]
    n = tc.size
    mid = 0.5 * (tc[0] + tc[-1])
    print(f"camera stream: {n} poses over {tc[-1] - tc[0]:.1f} s; vicon: {len(vic)} poses over "
          f"{vic.duration_s:.1f} s")
    c0, w0 = _cpu(), time.perf_counter()
    coarse = estimate_clock(tc[::5], Rc[::5], vic, readings=1, name="camera", max_gap_s=0.1, solve_drift=False)
    print(f"coarse (no prior, rotation angles, camera 1/5): {coarse.offset_s * 1e3:+.1f} ms "
          f"(margin {coarse.margin:.0f}); {_cpu() - c0:.1f} s CPU, {time.perf_counter() - w0:.1f} s wall")

    def run(label, idx, traj=vic, off0=coarse.offset_s, quiet=False):
        c = _cpu()
        e = estimate_clock_motion(tc[idx], Rc[idx], traj, off0, max_gap_s=0.1)
        at_mid = e.offset_s + e.drift_ppm * 1e-6 * (mid - e.ref_s)  # the whole stream's middle instant
        if not quiet:
            print(f"{label:<26} offset {at_mid * 1e3:+8.2f} ms (1-sigma {e.sigma_offset_s * 1e3:.2f}) drift "
                  f"{e.drift_ppm:+6.1f} ppm{'' if e.drift_solved else ' (kept)'}  rms {e.rms_deg:.3f} deg  "
                  f"{e.n_used}/{e.n} poses  {_cpu() - c:.1f} s CPU")
        return at_mid, e

    full, best = run("all", np.arange(n))
    for d in (-30e-3, 30e-3):
        run(f"all, coarse {d * 1e3:+.0f} ms off", np.arange(n), off0=coarse.offset_s + d)
    subs = {"all": full}
    for k in (2, 3, 5):
        for s in range(2):
            subs[f"camera 1/{k} (start {s})"], _ = run(f"camera 1/{k} (start {s})", np.arange(s, n, k))
    for k in (2, 4):
        vsub = trajectory_from_arrays("rig", vic.t_mocap_s[::k], Rotation.from_matrix(
            vic.T_mocap_body[::k, :3, :3]).as_quat(), vic.T_mocap_body[::k, :3, 3])
        subs[f"vicon 1/{k}"], _ = run(f"vicon 1/{k}", np.arange(n), vsub)
    halves = {h: run(f"camera {h} half", idx)[0]
              for h, idx in (("first", np.arange(n // 2)), ("second", np.arange(n // 2, n)))}
    v = np.array(list(subs.values())) * 1e3
    h = np.array(list(halves.values())) * 1e3
    print(f"spread (max - min) under subsampling: {v.max() - v.min():.2f} ms over {v.size} runs (goal <= 2 ms)")
    print(f"halves: {h[0]:+.2f} and {h[1]:+.2f} ms, differ by {abs(h[1] - h[0]):.2f} ms (goal <= 2 ms)")

    win = []
    for a in np.arange(0.0, tc[-1] - tc[0], 5.0):
        idx = np.flatnonzero((tc - tc[0] >= a) & (tc - tc[0] < a + 5.0))
        if idx.size >= 40:
            _, e = run("", idx, quiet=True)
            win.append((a, e.offset_s * 1e3, e.sigma_offset_s * 1e3))
    wv = np.array([w[1] for w in win])
    print("offset in 5 s windows (ms): " + ", ".join(f"{a:.0f}s {o:+.1f}+-{s:.1f}" for a, o, s in win))
    print(f"  scatter {wv.std(ddof=1):.1f} ms (their own 1-sigma: median {np.median([w[2] for w in win]):.1f} ms); "
          f"whole-stream 1-sigma implied by it: {wv.std(ddof=1) / np.sqrt(wv.size):.2f} ms")

    # aligned rotation rates over the camera's own sample intervals (1 frame, and 6 frames: ~0.2 s)
    def rate_rms(off_s, lag):
        a = vic.sample(tc + off_s + best.drift_ppm * 1e-6 * (tc - best.ref_s))
        Rv = np.where(a.valid[:, None, None], a.T_mocap_body[:, :3, :3], np.eye(3))
        dtl = tc[lag:] - tc[:-lag]
        ok = a.valid[:-lag] & a.valid[lag:] & (dtl > 0.02 * lag) & (dtl < 0.05 * lag)  # no dropped frames
        wc = body_rates(tc, Rc, lag)
        wv = body_rates(tc, Rv, lag) @ best.R_b_a  # in the camera body: r_cam = R_b_a^T r_vicon
        d = np.linalg.norm(wc[ok] - wv[ok], axis=1)
        return (float(np.sqrt(np.mean(d ** 2))), float(np.sqrt(np.mean(np.sum(wc[ok] ** 2, 1)))), int(ok.sum()),
                float(np.median(dtl[ok])))

    for lag in (1, 6):
        _, _, m, dt = rate_rms(best.offset_s, lag)
        # noise alone: the orientation residual (rms_deg: 3-D, per pose, inliers), differenced over an interval
        noise = best.rms_deg * np.sqrt(2.0) / dt
        print(f"rotation rate vectors over {lag} frame(s) (~{dt * 1e3:.0f} ms, {m} intervals), camera vs Vicon "
              f"(hand-eye rotation applied); the streams' noise alone gives {noise:.1f} deg/s RMS "
              f"({best.rms_deg:.2f} deg per pose x sqrt 2 / dt):")
        for d_ms in (-50, -10, -2, 0, 2, 10, 50):
            r, w, _, _ = rate_rms(best.offset_s + d_ms * 1e-3, lag)
            print(f"  offset {d_ms:+4d} ms from the estimate: RMS |difference| {r:6.2f} deg/s (RMS rate {w:.1f})")
    print(f"estimate: t_vicon = t_cam {best.offset_s * 1e3:+.2f} ms (1-sigma {best.sigma_offset_s * 1e3:.2f} ms "
          f"from the fit, {wv.std(ddof=1) / np.sqrt(wv.size):.2f} ms from the windows' scatter), drift "
          f"{best.drift_ppm:+.1f} ppm{'' if best.drift_solved else ' (not observable over the stream: kept at 0)'}; "
          f"hand-eye rotation {np.degrees(np.linalg.norm(Rotation.from_matrix(best.R_b_a).as_rotvec())):.1f} deg")
    print(f"total {_cpu() - c0:.1f} s CPU, {time.perf_counter() - w0:.1f} s wall")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _results

    sys.exit(_results.run(main))
