"""The motion-based clock estimator on real data: a Vicon stream and a camera's own target-based pose stream
of one hand-held rig, on two clocks (``/work/shared/data/vicon-ros-poses``, see its README).

The camera stream plays the board views (its rotations ``R_target_cam(t)``: the angle between two of them
is the angle between the rig's Vicon poses at the same instants, whatever the unknown hand-eye and target
transforms), the Vicon stream the mocap. Prints the offset (``t_vicon = t_cam + offset``; drift solved
where observable) on the whole streams, on each stream subsampled, and on halves of the camera stream, and
the spread of those offsets (goal: within 2 ms); then the aligned rotation rates of both streams, their
RMS difference at the estimate and at offsets around it, and the camera stream's own rotation noise.

    python benchmarks/clock_real.py [DATA_DIR]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from multilog_bpy.calib.clock import estimate_clock
from multilog_bpy.mocap.trajectory import trajectory_from_arrays

DATA = Path("/work/shared/data/vicon-ros-poses/prime_sense_1")


def read_stream(path: Path, body: str):
    """``stamp, x, y, z, qx, qy, qz, qw`` (s, m) -> Trajectory (mm)."""
    a = np.loadtxt(path, delimiter=",")
    a = a[np.argsort(a[:, 0], kind="stable")]
    keep = np.concatenate([[True], np.diff(a[:, 0]) > 0])
    a = a[keep]
    return trajectory_from_arrays(body, a[:, 0], a[:, 4:8], a[:, 1:4] * 1000.0, source=str(path))


def rates(t: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation rate (deg/s) between consecutive samples, at the interval midpoints."""
    tr = np.einsum("nab,nab->n", R[:-1], R[1:])
    ang = np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1)))
    return 0.5 * (t[1:] + t[:-1]), ang / np.diff(t)


def main(argv: list[str]) -> int:
    root = Path(argv[0]) if argv else DATA
    cam = read_stream(next(root.glob("*camera*.csv")), "camera")
    vic = read_stream(next(root.glob("*vicon*.csv")), "rig")
    tc, Rc = cam.t_mocap_s, cam.T_mocap_body[:, :3, :3]
    print(f"camera stream: {tc.size} poses over {tc[-1] - tc[0]:.1f} s; vicon: {len(vic)} poses over "
          f"{vic.duration_s:.1f} s")

    def run(label, idx, traj=vic):
        t0 = time.perf_counter()
        e = estimate_clock(tc[idx], Rc[idx], traj, readings=1, name=label, max_gap_s=0.1)
        dt = time.perf_counter() - t0
        # the instant of the middle of the whole camera stream, so that offsets of subsets compare
        mid = 0.5 * (tc[0] + tc[-1])
        at_mid = e.offset_s + e.drift_ppm * 1e-6 * (mid - e.ref_s)
        print(f"{label:<28} offset {at_mid * 1e3:+9.2f} ms (1-sigma {e.sigma_offset_s * 1e3:.2f}) drift "
              f"{e.drift_ppm:+7.1f} ppm{'' if e.drift_solved else ' (kept)'}  rms {e.rms_deg:.3f} deg  "
              f"{e.n_pairs} pairs  {dt:.1f} s")
        return at_mid, e

    n = tc.size
    results = {}
    results["all"], best = run("all", np.arange(n))
    for k in (2, 3, 5):
        for s in range(min(k, 2)):
            results[f"camera 1/{k} (start {s})"], _ = run(f"camera 1/{k} (start {s})", np.arange(s, n, k))
    results["camera first half"], _ = run("camera first half", np.arange(n // 2))
    results["camera second half"], _ = run("camera second half", np.arange(n // 2, n))
    for k in (2, 4):
        sub = trajectory_from_arrays("rig", vic.t_mocap_s[::k], _quat(vic.T_mocap_body[::k]),
                                     vic.T_mocap_body[::k, :3, 3])
        results[f"vicon 1/{k}"], _ = run(f"vicon 1/{k}", np.arange(n), sub)
    v = np.array(list(results.values())) * 1e3
    print(f"offsets at the stream's middle: spread (max - min) {v.max() - v.min():.2f} ms over {v.size} runs "
          f"(goal <= 2 ms)")

    # aligned rotation rates
    tm, wc = rates(tc, Rc)
    sel = np.diff(tc) > 0.02  # skip the few bursts of near-duplicate stamps

    def rate_rms(off_s):
        a = vic.sample(tc + off_s + best.drift_ppm * 1e-6 * (tc - best.ref_s))
        ok = a.valid[:-1] & a.valid[1:] & sel
        _, wv = rates(tc, np.where(a.valid[:, None, None], a.T_mocap_body[:, :3, :3], np.eye(3)))
        return float(np.sqrt(np.mean((wc[ok] - wv[ok]) ** 2))), float(np.sqrt(np.mean(wc[ok] ** 2)))

    base = best.offset_s
    print("rotation rates (camera vs Vicon, consecutive camera samples):")
    for d_ms in (-50, -10, -2, 0, 2, 10, 50):
        r, w = rate_rms(base + d_ms * 1e-3)
        print(f"  offset {d_ms:+4d} ms from the estimate: RMS difference {r:6.2f} deg/s (RMS rate {w:.1f} deg/s)")
    # the camera stream's own rotation noise: second differences of its rotation vector over still-ish parts
    from scipy.spatial.transform import Rotation

    inc = Rotation.from_matrix(np.einsum("nba,nbc->nac", Rc[:-1], Rc[1:])).as_rotvec()
    dd = np.degrees(np.linalg.norm(np.diff(inc, axis=0), axis=1))
    noise_deg = float(np.median(dd)) / np.sqrt(6.0) * 1.0
    dt = float(np.median(np.diff(tc)))
    print(f"camera rotation noise ~{noise_deg:.3f} deg per pose (median second difference / sqrt 6): a rate noise "
          f"of ~{noise_deg * np.sqrt(2) / dt:.2f} deg/s at {1 / dt:.0f} Hz")
    print(f"estimate: t_vicon = t_cam {best.offset_s * 1e3:+.2f} ms at the first camera pose, drift "
          f"{best.drift_ppm:+.1f} ppm; {best.evidence}")
    return 0


def _quat(T: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(T[:, :3, :3]).as_quat()


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
