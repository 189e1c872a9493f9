"""Benchmark: dataset writing overlapped with rendering.

Makes the synthetic scenario of the dataset tests at ``--scale`` x 320x240 px, then annotates it
(1) with an instant renderer (cached renders: pure core + writing time), (2) with a renderer that takes
``--render-s`` seconds per image (as Cycles does), for several writer thread counts. Prints images/s and
the overlap: (render time + write time) / wall time (2.0 = writing fully hidden behind rendering), and a
rerun over the finished dataset (nothing rendered, nothing rewritten).

    .venv/bin/python benchmarks/dataset_write_throughput.py [--frames 10] [--scale 4] [--render-s 0.2] [--blender]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_dataset_kit import make_scenario  # noqa: E402

from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10, help="frames per camera (3 cameras)")
    ap.add_argument("--scale", type=int, default=4, help="image size = scale x 320x240")
    ap.add_argument("--render-s", type=float, default=0.2, help="simulated render time per image")
    ap.add_argument("--workers", default="1,2,4")
    ap.add_argument("--blender", action="store_true", help="also time the Blender renderer end to end")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        sc = make_scenario(tmp / "s", n_frames=args.frames, scale=args.scale)
        print(f"scenario: 3 cameras x {args.frames} frames, {320 * args.scale}x{240 * args.scale} px "
              f"({time.perf_counter() - t0:.1f} s to make)")
        inp = [SessionInput(sc.session, sc.calibration)]
        raster = sc.backend()
        cache = {}

        class Cached:
            """The rasteriser's renders, made once (``delay_s`` simulates the render time)."""

            name, accepts_distorted = raster.name, raster.accepts_distorted

            def __init__(self, delay_s: float = 0.0):
                self.delay_s = delay_s

            def render_many(self, jobs):
                for job in jobs:
                    key = (job.camera.name, tuple(sorted((k, v.tobytes()) for k, v in job.T_cam_obj.items())))
                    if key not in cache:
                        cache[key] = raster.render(job.camera, job.T_cam_obj)
                    if self.delay_s:
                        time.sleep(self.delay_s)
                    yield job.key, cache[key]

            def close(self):
                return None

        cached = Cached()

        annotate(inp, tmp / "warm", cached, AnnotateOptions(progress=False))       # fill the cache
        n = 3 * args.frames
        t0 = time.perf_counter()
        annotate(inp, tmp / "w0", cached, AnnotateOptions(progress=False, workers=1, max_pending=1))
        t_write = time.perf_counter() - t0
        print(f"core + writing only (1 worker): {t_write:.2f} s, {n / t_write:.1f} images/s, "
              f"{1000 * t_write / n:.1f} ms/image")

        slow = Cached(args.render_s)

        for w in (int(x) for x in args.workers.split(",")):
            t0 = time.perf_counter()
            last = tmp / f"w{w}"
            annotate(inp, last, slow, AnnotateOptions(progress=False, workers=w, max_pending=2 * w))
            wall = time.perf_counter() - t0
            serial = n * args.render_s + t_write
            print(f"render {args.render_s:.2f} s/image, {w} writer thread(s): {wall:.2f} s wall, "
                  f"{n / wall:.2f} images/s; serial would be {serial:.2f} s; overlap {serial / wall:.2f}")
        if args.blender:
            from multilog_bpy.blender.annotate_hook import blender_backend
            from multilog_bpy.dataset.annotate import annotation_objects

            backend = blender_backend(annotation_objects(inp))
            try:
                t0 = time.perf_counter()
                annotate(inp, tmp / "blender", backend, AnnotateOptions(progress=False, workers=2))
                wall = time.perf_counter() - t0
            finally:
                backend.close()
            print(f"Blender Cycles renderer, 2 writer threads: {wall:.2f} s wall, {n / wall:.2f} images/s")
        t0 = time.perf_counter()
        res = annotate(inp, last, slow, AnnotateOptions(progress=False, workers=w, max_pending=2 * w))
        print(f"rerun over the finished dataset: {time.perf_counter() - t0:.2f} s, rendered {res.rendered_now}, "
              f"skipped {res.skipped_done}")


if __name__ == "__main__":
    import _results

    sys.exit(_results.run(main))
