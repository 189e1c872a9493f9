"""Annotation render throughput: our region renderer versus the naive full-frame way, and memory over a
long run (issue #6's benchmark; benchmarks/dataset_write_throughput.py measures the dataset writer alone).

A generated demo-size scene: one 1296 x 1024 camera (f = 1100 px) 3.5 m up and 3.5 m back from a
3.2 m x 2.4 m floor area, four objects (pallet, cardboard box, small load carrier, mobile robot from
``multilog_bpy.synth.meshes``) at random floor poses per image (boxes overlap at times, objects leave the
image at times).

Measured, in one run:

1. ``images_per_s``: our renderer (``render_jobs``, ``--workers`` processes) for visible + amodal masks +
   depth, *including* encoding the masks and depth as PNG with the dataset writer's encoders, from the
   renderer's crops (``dataset.bop.encode_mask`` / ``encode_depth``, in a writer thread pool that overlaps
   the renders) and writing the files (to /dev/shm), as ``multilog annotate`` does;
   ``render_only_images_per_s`` without writing.
2. ``baseline_images_per_s``: the naive way, same workers: one full-frame render with every object plus
   one full-frame render per object alone (``Renderer.render_naive``), without writing.
3. ``rss_growth_mb``: one Renderer in this process renders a long sequence (at least ``--long-renders``
   Cycles renders); RSS at image 100 versus at the last image.
4. ``write_cpu_ms_per_image``: the writing of ``images_per_s`` alone, CPU time per image on the long run's
   first 50 renders (while no worker renders).

The last stdout line is JSON: ``{"images_per_s", "baseline_images_per_s", "ratio", "rss_growth_mb", ...}``.
Usage: ``python benchmarks/annotate_throughput.py --json [--workers 2] [--images 200]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from multilog_bpy.camera import Camera  # noqa: E402
from multilog_bpy.transforms import T_from_euler, invert_T, look_at  # noqa: E402


def demo_objects():
    from multilog_bpy.dataset.types import RenderObject
    from multilog_bpy.synth.meshes import cardboard_box, mobile_robot, pallet, small_load_carrier

    return [RenderObject("pallet_1", 1, pallet()), RenderObject("box_1", 2, cardboard_box()),
            RenderObject("klt_1", 3, small_load_carrier()), RenderObject("robot_1", 4, mobile_robot())]


def demo_camera() -> tuple[Camera, np.ndarray]:
    """The camera and its T_cam_world: 3.5 m up, 3.5 m back, looking at the floor centre."""
    cam = Camera("cam0", 1296, 1024, np.array([[1100.0, 0, 647.5], [0, 1100.0, 511.5], [0, 0, 1]]))
    return cam, invert_T(look_at([0.0, -3500.0, 3500.0], [0.0, 0.0, 0.0]))


def demo_jobs(n: int, seed: int = 0):
    from multilog_bpy.dataset.types import RenderJob

    cam, T_cam_world = demo_camera()
    objs = demo_objects()
    rng = np.random.default_rng(seed)
    heights = {o.name: -o.mesh.bounds_mm[0][2] for o in objs}
    jobs = []
    for i in range(n):
        poses = {}
        for o in objs:
            xy = rng.uniform([-1600, -1200], [1600, 1200])
            poses[o.name] = T_cam_world @ T_from_euler("xyz", [0.0, 0.0, rng.uniform(0, 360)],
                                                     [xy[0], xy[1], heights[o.name]])
        jobs.append(RenderJob(key=i, camera=cam, T_cam_obj=poses))
    return objs, jobs


def write_pngs(out: Path, i: int, r) -> None:
    """What the dataset writer encodes per image (``dataset.annotate.writing.finish_image``, with its encoders
    ``multilog_bpy.dataset.bop``): both masks of every instance, from their crops, and the depth PNG, from
    the depth's row band."""
    from multilog_bpy.dataset import bop

    def put(name: str, data: bytes) -> None:
        path = out / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)

    for k, inst in enumerate(r.instances):
        for visib, mask in ((False, inst.mask_crop), (True, inst.visib_crop)):
            put(bop.mask_name(i, k, visib), bop.encode_mask(mask))
    band = r.depth_band()
    if band is not None:
        depth, _ = bop.depth_to_uint16(band[1], 0.1)
        put(bop.depth_name(i), bop.encode_depth(depth, band[0], r.height))


def run_throughput(n: int, workers: int, write: bool, method: str = "regions") -> float:
    """Images per second from the first result to the last (process start-up is not throughput)."""
    from multilog_bpy.blender.workers import render_jobs

    objs, jobs = demo_jobs(n + workers, seed=1)
    tmp = Path(tempfile.mkdtemp(prefix="multilog_bench_", dir="/dev/shm" if os.path.isdir("/dev/shm") else None))
    t_start, n_done = None, 0
    try:
        with ThreadPoolExecutor(max_workers=2) as pool:
            futures = []
            for key, r in render_jobs(objs, jobs, workers=workers, progress=False, method=method):
                if t_start is None:
                    t_start = time.perf_counter()
                    continue
                n_done += 1
                if write:
                    futures.append(pool.submit(write_pngs, tmp, key, r))
                    if len(futures) > 8:
                        futures.pop(0).result()
            for f in futures:
                f.result()
        return n_done / (time.perf_counter() - t_start)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def run_long(min_renders: int, threads: int) -> dict:
    from multilog_bpy.blender.render import Renderer

    objs, jobs = demo_jobs(20000, seed=2)
    r = Renderer(objs, threads=threads)
    rss_100, i = None, 0
    kept = []  # the first renders, for the writer's own cost below
    t0 = time.perf_counter()
    try:
        while (r.n_renders < min_renders or i < 200) and i < len(jobs):
            res = r.render(jobs[i].camera, jobs[i].T_cam_obj)
            if len(kept) < 50:
                kept.append(res)
            i += 1
            if i == 100:
                rss_100 = rss_mb()
        elapsed = time.perf_counter() - t0
        end = rss_mb()
    finally:
        r.close()
    return {"long_images": i, "long_renders": r.n_renders, "rss_at_100_mb": round(rss_100, 1),
            "rss_at_end_mb": round(end, 1), "rss_growth_mb": round(end - rss_100, 1),
            "long_images_per_s_one_process": round(i / elapsed, 2),
            "mean_rendered_px_per_image": int(r.n_pixels / i), "renders_per_image": round(r.n_renders / i, 2),
            "write_cpu_ms_per_image": writer_cpu_ms(kept)}


def writer_cpu_ms(renders) -> float:
    """CPU time of :func:`write_pngs` per image (the writer alone, on an otherwise idle core): the best of
    three passes over ``renders``, on this thread's clock (the process clock also counts Blender's idle
    pool threads)."""
    tmp = Path(tempfile.mkdtemp(prefix="multilog_bench_", dir="/dev/shm" if os.path.isdir("/dev/shm") else None))
    try:
        best = float("inf")
        for _ in range(3):
            t = time.thread_time()
            for k, res in enumerate(renders):
                write_pngs(tmp, k, res)
            best = min(best, (time.thread_time() - t) / len(renders))
        return round(1000 * best, 2)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def cycles_reference_ms_in_child() -> float:
    """:func:`cycles_reference_ms` in a process of its own: this process stays free of a bpy session of its
    own, as the consumer of ``multilog annotate --render-workers N`` is (a rendering parent measured up to
    ~10 % slower throughput afterwards)."""
    import multiprocessing as mp

    from multilog_bpy.blender.workers import _child_sys_path

    with _child_sys_path(), mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(cycles_reference_ms)


def cycles_reference_ms() -> float:
    """Median time of an empty 300 x 300 Cycles render on one thread: a gauge of how busy the machine is
    (about 15 ms on an idle core of the 2-core development machine)."""
    from multilog_bpy.blender.render import Renderer

    r = Renderer([], threads=1)
    try:
        cam = Camera("ref", 300, 300, np.array([[300.0, 0, 149.5], [0, 300.0, 149.5], [0, 0, 1]]))
        r._render_pinhole_region(cam, (0, 0, 300, 300))  # warm-up
        ts = []
        for _ in range(9):
            t = time.perf_counter()
            r._render_pinhole_region(cam, (0, 0, 300, 300))
            ts.append(time.perf_counter() - t)
        return float(np.median(ts) * 1000)
    finally:
        r.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", action="store_true", help="(the JSON summary is always the last line)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--images", type=int, default=200, help="images of each throughput run")
    p.add_argument("--baseline-images", type=int, default=12)
    p.add_argument("--long-renders", type=int, default=2000)
    p.add_argument("--long-threads", type=int, default=1, help="Cycles threads of the long run")
    args = p.parse_args()
    res = {"workers": args.workers, "cpu_count": os.cpu_count(), "width": 1296, "height": 1024, "objects": 4,
           "load_avg_1min_start": os.getloadavg()[0]}
    ref0 = cycles_reference_ms_in_child()
    ips = run_throughput(args.images, args.workers, write=True)
    print(f"ours (render + PNG writing): {ips:.2f} images/s", file=sys.stderr)
    ips_render = run_throughput(args.images, args.workers, write=False)
    print(f"ours (render only): {ips_render:.2f} images/s", file=sys.stderr)
    base = run_throughput(args.baseline_images, args.workers, write=False, method="naive")
    print(f"naive full-frame (render only): {base:.3f} images/s", file=sys.stderr)
    long = run_long(args.long_renders, threads=args.long_threads)
    print(f"long run: {long}", file=sys.stderr)
    ref1 = cycles_reference_ms()
    print(f"empty 300x300 render: {ref0:.1f} ms before, {ref1:.1f} ms after (idle core: ~15 ms)", file=sys.stderr)
    res.update({"cycles_ref_ms_start": round(ref0, 1), "cycles_ref_ms_end": round(ref1, 1),
                "load_avg_1min_end": os.getloadavg()[0]})
    res.update({"images_per_s": round(ips, 2), "render_only_images_per_s": round(ips_render, 2),
                "baseline_images_per_s": round(base, 3), "ratio": round(ips / base, 1), **long})
    print(json.dumps(res, sort_keys=True))
    return 0


if __name__ == "__main__":
    import _results

    sys.exit(_results.run(main))
