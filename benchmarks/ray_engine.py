"""The Ray engine (issue #17): its overhead against the local engine, the shard planner at 10^7 images,
and the merge of 10^5 shard records.

1. ``overhead``: the same annotation (the test kit's synthetic three-camera scenario, ``--frames`` snaps,
   images ``--scale`` x 320 x 240) by the local engine and by the Ray engine on a local Ray with as many
   CPUs as the local engine has render processes (``--renderer numpy``: one, the in-process rasteriser;
   ``--renderer blender``: ``--render-workers`` Cycles processes locally, as many Ray CPUs), side by side
   in one run; images/s of each from the call to its return (planning, rendering, writing, assembly; Ray's
   own start-up is not counted, its workers' start is), the ratio, and whether the datasets are identical.
2. ``planner``: :func:`~multilog_bpy.dataset.annotate.ray_engine.plan_shards` over a synthetic manifest of
   ``--manifest`` images (8 sessions), shard size 64, and the shards' record paths: seconds, then the peak
   traced memory (tracemalloc) of a second pass (on top of the manifest's 4 bytes an image).
3. ``merge``: ``--shards`` shard records (one image each, 100 scenes) written, then merged
   (:func:`~multilog_bpy.dataset.annotate.ray_engine.merge_shards`: read, checked, in order) and assembled
   into the scene files and COCO (:func:`~multilog_bpy.dataset.annotate.assembly.write_scenes`) with the
   collector paused as the driver does: seconds, wall and CPU, and the peak RSS.

The last stdout line is JSON. Usage: ``python benchmarks/ray_engine.py [--renderer numpy] [--frames 12]``;
with Cycles at a small size (a few dozen images, ~3 min here with the merge):
``python benchmarks/ray_engine.py --renderer blender --render-workers 2 --frames 8 --scale 1``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))   # the synthetic scenario of the test kit


def _tmp() -> Path:
    return Path(tempfile.mkdtemp(prefix="multilog_raybench_", dir="/dev/shm" if os.path.isdir("/dev/shm") else None))


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_file() and not rel.startswith(".multilog/") and not rel.startswith("stats."):
            h.update(rel.encode() + p.read_bytes())
    return h.hexdigest()


def overhead(args) -> dict:
    import ray
    from test_dataset_kit import make_scenario

    from multilog_bpy.commands.annotate import backend_spec
    from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate, annotation_objects
    from multilog_bpy.dataset.annotate.ray_engine import RayOptions, annotate_ray

    tmp = _tmp()
    try:
        sc = make_scenario(tmp / "s", n_frames=args.frames, scale=args.scale)
        inp = [SessionInput(sc.session, sc.calibration)]
        objects = annotation_objects(inp)
        opts = AnnotateOptions(progress=False)
        n_proc = 1 if args.renderer == "numpy" else args.render_workers
        if args.renderer == "numpy":
            backend = sc.backend()
        else:
            import bpy  # noqa: F401

            from multilog_bpy.blender.annotate_hook import blender_backend
            backend = blender_backend(objects, render_workers=n_proc)
        t = time.perf_counter()
        res = annotate(inp, tmp / "local", backend, opts)
        local_s = time.perf_counter() - t
        backend.close()
        ray.init(address="local", num_cpus=n_proc, include_dashboard=False, logging_level="WARNING",
                 log_to_driver=False)
        try:
            spec = backend_spec(args.renderer, objects, True)
            t = time.perf_counter()
            annotate_ray(inp, tmp / "ray", spec, opts, RayOptions(shard_size=args.shard_size))
            ray_s = time.perf_counter() - t
        finally:
            ray.shutdown()
        n = res.rendered_now + res.skipped_done
        return {"renderer": args.renderer, "render_processes": n_proc, "images": n,
                "local_images_per_s": round(n / local_s, 2), "ray_images_per_s": round(n / ray_s, 2),
                "ray_vs_local": round(local_s / ray_s, 3),
                "identical": _digest(tmp / "local") == _digest(tmp / "ray")}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def planner(n: int, shard_size: int = 64) -> dict:
    from multilog_bpy.dataset.annotate.ray_engine import plan_shards, shard_path

    sessions = np.repeat(np.arange(8, dtype=np.int32), n // 8)

    def plan():
        shards = plan_shards(sessions, shard_size)
        return shards, [shard_path(Path("/data/ds"), a, b) for a, b in shards]

    t = time.perf_counter()
    shards, paths = plan()
    sec = time.perf_counter() - t
    del shards, paths
    tracemalloc.start()           # a second pass for the memory: tracing slows Python's allocations
    shards, paths = plan()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert sum(b - a for a, b in shards) == n and len(paths) == len(shards)
    return {"manifest_images": n, "shards": len(shards), "planner_s": round(sec, 2),
            "planner_peak_mb": round(peak / 2 ** 20, 1)}


def merge(n_shards: int) -> dict:
    from multilog_bpy.dataset import bop
    from multilog_bpy.dataset.annotate import AnnotateOptions
    from multilog_bpy.dataset.annotate.assembly import write_scenes
    from multilog_bpy.dataset.annotate.ray_engine import (
        gc_paused,
        merge_shards,
        pack_shard,
        shard_path,
    )
    from multilog_bpy.fileio import atomic_write_bytes

    tmp = _tmp()
    try:
        opts = AnnotateOptions(progress=False)
        template = _one_record(tmp)
        jobs = []
        t = time.perf_counter()
        for i in range(n_shards):
            rec = dict(template)  # a shallow copy: written at once, the shared parts never changed
            rec["scene_id"], rec["im_id"] = 1 + i // 1000, i % 1000
            rgb = bop.rgb_name(rec["im_id"], "png")
            rec["files"] = [rgb]
            f = bop.scene_dir(tmp / "ds", opts.split, rec["scene_id"]) / rgb
            f.parent.mkdir(parents=True, exist_ok=True)
            f.touch()
            key = [rec["scene_id"], "", rec["im_id"]]
            jobs.append(_Key(*key))
            atomic_write_bytes(shard_path(tmp / "ds", i, i + 1), pack_shard([key], [rec]))
        make_s = time.perf_counter() - t
        t, c = time.perf_counter(), time.process_time()
        with gc_paused():  # as the driver merges (ray_engine.annotate_ray)
            records = merge_shards([(i, i + 1) for i in range(n_shards)], jobs, tmp / "ds", opts.split)
            read_s, read_cpu = time.perf_counter() - t, time.process_time() - c
            scenes = write_scenes(tmp / "ds", opts, records, {1: "box", 2: "pallet", 3: "klt"})
        merge_s, merge_cpu = time.perf_counter() - t, time.process_time() - c
        return {"shard_records": n_shards, "scenes": len(scenes), "write_records_s": round(make_s, 1),
                "merge_read_s": round(read_s, 1), "merge_total_s": round(merge_s, 1),
                "merge_read_cpu_s": round(read_cpu, 1), "merge_total_cpu_s": round(merge_cpu, 1),
                "merge_peak_rss_mb": round(_peak_rss_mb())}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class _Key:
    """What ``merge_shards`` reads of a job: its scene, sensor and image ids."""

    def __init__(self, scene_id: int, sensor: str, im_id: int):
        self.scene_id, self.sensor, self.im_id = scene_id, sensor or None, im_id


def _one_record(tmp: Path) -> dict:
    """A real image record (with instances) of the synthetic scenario, annotated here."""
    from test_dataset_kit import make_scenario

    from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate

    sc = make_scenario(tmp / "one", n_frames=1)
    annotate([SessionInput(sc.session, sc.calibration)], tmp / "one_ds", sc.backend(), AnnotateOptions(progress=False))
    recs = [json.loads(p.read_text()) for p in sorted((tmp / "one_ds" / ".multilog" / "records").rglob("*.json"))]
    return max(recs, key=lambda r: len(r["gt"]))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--renderer", choices=("numpy", "blender"), default="numpy")
    p.add_argument("--render-workers", type=int, default=2, help="blender: render processes = Ray CPUs")
    p.add_argument("--frames", type=int, default=12, help="snaps of the scenario (3 images each)")
    p.add_argument("--scale", type=int, default=2, help="image size factor (1: 320 x 240)")
    p.add_argument("--shard-size", type=int, default=8)
    p.add_argument("--manifest", type=int, default=10 ** 7)
    p.add_argument("--shards", type=int, default=10 ** 5)
    args = p.parse_args()
    res = {"cpu_count": os.cpu_count(), "load_avg_1min_start": os.getloadavg()[0]}
    res.update(overhead(args))
    print(f"overhead: {res}", file=sys.stderr)
    res.update(planner(args.manifest))
    print(f"planner: {res}", file=sys.stderr)
    res.update(merge(args.shards))
    res["load_avg_1min_end"] = os.getloadavg()[0]
    print(json.dumps(res, sort_keys=True))
    return 0


if __name__ == "__main__":
    import _results

    sys.exit(_results.run(main))
