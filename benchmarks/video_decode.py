"""Decoding cost of a camera recording in annotate (issue 16 goal: a 1296 x 1024 H.264 recording costs
<= 5 ms a frame on one core).

    python benchmarks/video_decode.py [--frames 120] [--codec libx264] [--json]

Encodes ``--frames`` textured 1296 x 1024 frames moving by a few pixels a frame (a camera watching a scene:
mostly P/B frames, as real recordings) at 30 fps with PyAV (``videoio.write_video``, CRF 18), then decodes
them with ``videoio.iter_video_frames(threads=1)`` into BGR uint8 arrays (what annotate receives) and prints
the per-frame wall time and process CPU time. The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _results  # noqa: E402

from multilog_bpy.videoio import iter_video_frames, write_video  # noqa: E402

W, H = 1296, 1024


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--codec", default="libx264", choices=("libx264", "libx265", "mjpeg"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((H, W + 4 * args.frames, 3)) * 255).astype(np.uint8), (9, 9), 0)
    frames = [base[:, 4 * k:4 * k + W] for k in range(args.frames)]
    with tempfile.TemporaryDirectory() as tmp:
        suffix = {"libx264": ".mp4", "libx265": ".mkv", "mjpeg": ".avi"}[args.codec]
        path = write_video(Path(tmp) / f"cam{suffix}", frames, np.arange(args.frames) / 30.0, codec=args.codec)
        size_mb = path.stat().st_size / 1e6
        best_wall = best_cpu = float("inf")
        for _ in range(3):
            w0, c0 = time.perf_counter(), time.process_time()
            n = sum(1 for _ in iter_video_frames(path, threads=1))
            best_wall = min(best_wall, (time.perf_counter() - w0) / n * 1e3)
            best_cpu = min(best_cpu, (time.process_time() - c0) / n * 1e3)
    out = {"codec": args.codec, "width": W, "height": H, "frames": n, "file_mb": round(size_mb, 2),
           "ms_per_frame_wall": round(best_wall, 2), "ms_per_frame_cpu": round(best_cpu, 2), "goal_ms": 5.0}
    print(f"{args.codec} {W}x{H}, {n} frames, {size_mb:.1f} MB: {best_wall:.2f} ms/frame wall, "
          f"{best_cpu:.2f} ms/frame CPU (one decoder thread; best of 3; goal <= 5 ms)")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(_results.run(main))
