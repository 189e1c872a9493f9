"""Benchmark: parse a 10-minute, 240 Hz Motive take with 10 rigid bodies (goal < 3 s) and sample 10,000
interpolated poses (goal < 50 ms). Prints the numbers.

    .venv/bin/python benchmarks/mocap_parse.py [--minutes 10] [--rate 240] [--bodies 10]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from multilog_bpy.mocap import Trajectory, read_mocap, write_motive_csv


def make_take(minutes: float, rate: float, n_bodies: int, seed: int = 0) -> dict[str, Trajectory]:
    rng = np.random.default_rng(seed)
    t = np.arange(int(minutes * 60 * rate)) / rate
    out = {}
    for b in range(n_bodies):
        w = rng.normal(size=3)
        R = Rotation.from_rotvec(np.outer(t, w))
        T = np.zeros((t.size, 4, 4))
        T[:, :3, :3] = R.as_matrix()
        T[:, :3, 3] = 1000 * np.sin(np.outer(t, rng.uniform(0.1, 1, 3)) + rng.uniform(0, 6, 3))
        T[:, 3, 3] = 1
        valid = rng.uniform(size=t.size) > 0.01  # 1 % lost tracking (blank cells)
        out[f"Body {b:02d}"] = Trajectory(f"Body {b:02d}", t, T, valid)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--bodies", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    take = make_take(args.minutes, args.rate, args.bodies)
    with tempfile.TemporaryDirectory() as tmp:
        for digits, what in ((7, "Motive's own precision (7 significant digits)"),
                             (12, "our writer's default (12 significant digits)")):
            path = Path(tmp) / f"take{digits}.csv"
            write_motive_csv(path, take, up_axis="y", units="m", rotation="quaternion",
                             significant_digits=digits)
            size_mb = path.stat().st_size / 1e6
            wall, cpu = [], []
            for _ in range(args.repeat):
                t0, c0 = time.perf_counter(), time.process_time()
                trajs = read_mocap(path)
                wall.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            n = len(next(iter(trajs.values())))
            err = max(np.nanmax(np.abs(trajs[k].T_mocap_marker - take[k].T_mocap_marker)) for k in take)
            print(f"motive parse, {what}: {n} frames x {len(trajs)} bodies, {size_mb:.0f} MB: "
                  f"wall best {min(wall):.2f} s / median {np.median(wall):.2f} s, "
                  f"CPU best {min(cpu):.2f} s (goal < 3 s); max |dT| {err:.1e} mm")
    tr = trajs["Body 00"]
    q = np.random.default_rng(1).uniform(tr.t_mocap_s[0], tr.t_mocap_s[-1], 10_000)
    t0 = time.perf_counter()
    tr.sample(q)  # first call also caches the quaternions of all valid samples
    t_first = time.perf_counter() - t0
    ts = []
    for _ in range(5):
        t0 = time.perf_counter()
        ps = tr.sample(q)
        ts.append(time.perf_counter() - t0)
    print(f"sample 10,000 poses: best {1000 * min(ts):.1f} ms, median {1000 * np.median(ts):.1f} ms "
          f"(goal < 50 ms); first call {1000 * t_first:.1f} ms; {int(ps.valid.sum())} valid")


if __name__ == "__main__":
    import sys

    import _results

    sys.exit(_results.run(main))
