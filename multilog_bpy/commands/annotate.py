"""``multilog annotate SESSION [SESSION ...] --calibration CAL [...] --out DATASET [options]``."""

from __future__ import annotations

import json
from pathlib import Path

from ..choices import DEPTH, ENGINE, IMAGE_MODEL, LAYOUT, OCCLUDERS, PIXEL_CONVENTION, RENDERER, RGB_FORMAT


def register(sub) -> None:
    p = sub.add_parser("annotate", help="render annotations and write a BOP + COCO dataset")
    p.add_argument("sessions", nargs="+", help="session folder(s); several make one dataset (scene ids unique)")
    p.add_argument("--calibration", action="append", default=None,
                   help="calibration JSON; once for all sessions, or once per session in order "
                        "(default: calibration.json beside each session.toml)")
    p.add_argument("--out", required=True, help="dataset folder (an unfinished run there is resumed)")
    p.add_argument("--layout", choices=LAYOUT.values, default=LAYOUT.default, help=LAYOUT.help())
    p.add_argument("--depth", choices=DEPTH.values, default=DEPTH.default, help=DEPTH.help())
    p.add_argument("--image-model", choices=IMAGE_MODEL.values, default=IMAGE_MODEL.default,
                   help=IMAGE_MODEL.help())
    p.add_argument("--alpha", type=float, default=0.0, help="undistortion alpha (0: no black border)")
    p.add_argument("--pixel-convention", choices=PIXEL_CONVENTION.values, default=PIXEL_CONVENTION.default,
                   help=PIXEL_CONVENTION.help())
    p.add_argument("--occluders", choices=OCCLUDERS.values, default=OCCLUDERS.default, help=OCCLUDERS.help())
    p.add_argument("--split", default="train", help="BOP split folder (default train)")
    p.add_argument("--depth-scale", type=float, default=1.0, help="mm per depth unit (default 1.0)")
    p.add_argument("--mock-depth-mm", type=float, default=1000.0, help="distance of mock depth (mm)")
    p.add_argument("--min-px-visib", type=int, default=1, help="drop instances with fewer visible pixels")
    p.add_argument("--keep-empty", action="store_true", help="keep images left without any instance")
    p.add_argument("--rgb-format", choices=RGB_FORMAT.values, default=RGB_FORMAT.default, help=RGB_FORMAT.help())
    p.add_argument("--workers", type=int, default=2, help="writer threads (default 2)")
    p.add_argument("--render-workers", type=int, default=0,
                   help="(--engine local) Blender render processes, each pinned to its share of the cores (default "
                        "0: one per core, at most 8, with pip bpy; 1 inside a Blender binary); same output for any N")
    p.add_argument("--renderer", choices=RENDERER.values, default=RENDERER.default, help=RENDERER.help())
    p.add_argument("--overwrite", action="store_true",
                   help="accept a dataset folder made with other options (its records are discarded)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--progress-json", action="store_true",
                   help="print progress as JSON lines on stdout ({\"stage\", \"done\", \"total\"}; what the "
                        "add-on reads)")
    add_glitch_arguments(p)
    q = p.add_argument_group("QA: every instance scored against its photo (docs/dataset-format.md \"QA\")")
    q.add_argument("--no-qa", action="store_true", help="no QA scores (no scene_qa.json)")
    q.add_argument("--qa-drop", action="store_true",
                   help="drop the instances the QA flags (before rendering; reasons in report.json)")
    q.add_argument("--qa-misaligned-px", type=float, default=2.0,
                   help="flag 'misaligned' when the pose that fits the photo's edges best moves the mesh's vertices "
                        "more than this on average (px; 2.0)")
    q.add_argument("--qa-pose-jump-px", type=float, default=2.0,
                   help="flag 'pose_jump' when the pose differs by this much from the frames before and after, "
                        "which agree (2.0)")
    q.add_argument("--qa-workers", type=int, default=0,
                   help="processes for the QA's camera passes (0: one per CPU, at most 8; same scores; default "
                        "0; one where this process has loaded Blender: --render-workers 1)")
    add_engine_arguments(p)
    g = p.add_argument_group("ray engine (docs/scale-out.md)")
    g.add_argument("--shard-size", type=int, default=64, help="images per shard (default 64)")
    g.add_argument("--max-retries", type=int, default=3, help="retries of a shard whose worker dies (default 3)")
    g.add_argument("--shards-per-process", type=int, default=20,
                   help="a worker process (its bpy) is replaced after this many shards (default 20)")
    g.add_argument("--cpus-per-shard", type=float, default=1.0,
                   help="CPUs a shard takes on its node (Cycles threads; default 1)")
    p.set_defaults(func=run)


def add_glitch_arguments(p) -> None:
    """The mocap glitch limits (annotate, session check; docs/mocap.md "Glitches"): default the session's."""
    g = p.add_argument_group("mocap glitches (default: the session's mocap.* keys, else the built-in limits)")
    g.add_argument("--max-speed-mm-s", type=float, default=None, help="fastest a tracked body moves (5000)")
    g.add_argument("--max-angular-rate-deg-s", type=float, default=None,
                   help="fastest a tracked body turns (720)")
    g.add_argument("--max-accel-mm-s2", type=float, default=None,
                   help="largest acceleration there and back of a step between two samples (200000)")
    g.add_argument("--max-glitch-s", type=float, default=None,
                   help="longest run between two jumps taken for a glitch (2.0)")


def glitch_overrides(args) -> dict:
    """The glitch limits given on the command line (None where not given)."""
    from ..dataset.annotate.options import GLITCH_KEYS

    return {k: getattr(args, k) for k in GLITCH_KEYS}


def add_engine_arguments(p) -> None:
    """``--engine`` and ``--ray-address`` (annotate, tune)."""
    p.add_argument("--engine", choices=ENGINE.values, default=ENGINE.default, help=ENGINE.help())
    p.add_argument("--ray-address", default=None,
                   help="Ray cluster address ('auto', HOST:6379, ray://HOST:10001); default: a running or new "
                        "local Ray")


def run(args) -> int:
    from ..dataset.annotate import AnnotateOptions, session_inputs
    from ..dataset.outdir import prepare_dataset_dir

    options = AnnotateOptions(layout=args.layout, depth=args.depth, image_model=args.image_model, alpha=args.alpha,
                              pixel_convention=args.pixel_convention, occluders=args.occluders,
                              split=args.split, depth_scale=args.depth_scale, mock_depth_mm=args.mock_depth_mm,
                              min_px_visib=args.min_px_visib, keep_empty=args.keep_empty,
                              rgb_format=args.rgb_format, workers=args.workers, progress=not args.no_progress,
                              qa=not args.no_qa, qa_drop=args.qa_drop, qa_misaligned_px=args.qa_misaligned_px,
                              qa_pose_jump_px=args.qa_pose_jump_px, qa_workers=args.qa_workers,
                              **glitch_overrides(args))
    if args.engine == "ray":
        from ..ray_support import import_ray

        import_ray()  # before any work: a clear error without ray
    prepare_dataset_dir(args.out, overwrite=args.overwrite)       # before any work: a file, unwritable, foreign
    inputs = session_inputs(args.sessions, args.calibration)
    if args.engine == "ray":
        res = _annotate_ray(args, inputs, options)
    else:
        res = _annotate_local(args, inputs, options)
    print(f"dataset: {res.out_dir} ({res.scenes} scenes, {res.images_written} images, {res.instances} instances; "
          f"dropped {res.images_dropped} images, {res.instances_dropped} instances, reasons in "
          f"{Path(res.out_dir) / 'report.json'}; rendered {res.rendered_now}, already done {res.skipped_done})")
    return 0


def _annotate_ray(args, inputs, options):
    from ..dataset.annotate import annotation_objects
    from ..dataset.annotate.ray_engine import RayOptions, annotate_ray

    spec = backend_spec(args.renderer, annotation_objects(inputs), args.depth == "real", args.cpus_per_shard)
    ray_options = RayOptions(address=args.ray_address, shard_size=args.shard_size, max_retries=args.max_retries,
                             shards_per_process=args.shards_per_process)
    return annotate_ray(inputs, args.out, spec, options, ray_options, overwrite=args.overwrite,
                        progress=_print_progress if args.progress_json else None)


def backend_spec(renderer: str, objects, depth: bool, cpus: float = 1.0):
    """The :class:`~multilog_bpy.dataset.annotate.ray_engine.BackendSpec` of ``--renderer`` (no bpy here)."""
    from ..dataset.annotate.ray_engine import BackendSpec, LazyFactory

    if renderer == "numpy":
        return BackendSpec("numpy-raster", False, LazyFactory("multilog_bpy.dataset.raster", "RasterBackend",
                                                              (objects,), {"with_depth": depth}), cpus)
    from ..blender.workers import BACKEND_NAME

    factory = LazyFactory("multilog_bpy.blender.annotate_hook", "CyclesBackend", (objects,),
                          {"depth": depth, "threads": max(1, int(cpus))}, ("bpy",))
    return BackendSpec(BACKEND_NAME, True, factory, cpus)


def _annotate_local(args, inputs, options):
    from ..dataset.annotate import annotate, annotation_objects

    renderer = _backend(args, annotation_objects(inputs))
    try:
        return annotate(inputs, args.out, renderer, options, overwrite=args.overwrite,
                        progress=_print_progress if args.progress_json else None)
    finally:
        renderer.close()


def _print_progress(p) -> None:
    print(PROGRESS_PREFIX + json.dumps(p.to_dict(), sort_keys=True), flush=True)


PROGRESS_PREFIX = "progress: "
"""Lines ``progress: {"done": ..., "stage": ..., "total": ...}`` on stdout (``--progress-json``)."""


def parse_progress(line: str) -> dict | None:
    """The progress dict of a ``--progress-json`` line, else None (what the add-on reads)."""
    if not line.startswith(PROGRESS_PREFIX):
        return None
    try:
        d = json.loads(line[len(PROGRESS_PREFIX):])
    except ValueError:
        return None
    return d if isinstance(d, dict) and {"done", "total"} <= set(d) else None


def _backend(args, objects):
    if args.renderer == "numpy":
        from ..dataset.raster import RasterBackend

        return RasterBackend(objects, with_depth=args.depth == "real")
    from ..blender.annotate_hook import blender_backend
    from ..blender.workers import default_render_workers

    n = args.render_workers if args.render_workers > 0 else default_render_workers()
    return blender_backend(objects, depth=args.depth == "real", render_workers=n)
