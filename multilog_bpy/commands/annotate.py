"""``multilog annotate SESSION [SESSION ...] --calibration CAL [...] --out DATASET [options]``."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("annotate", help="render annotations and write a BOP + COCO dataset")
    p.add_argument("sessions", nargs="+", help="session folder(s); several make one dataset (scene ids unique)")
    p.add_argument("--calibration", action="append", default=None,
                   help="calibration JSON; once for all sessions, or once per session in order "
                        "(default: calibration.json beside each session.toml)")
    p.add_argument("--out", required=True, help="dataset folder (an unfinished run there is resumed)")
    p.add_argument("--layout", choices=("snap", "camera"), default="snap",
                   help="snap: one scene per snap, im_id = camera index (default, the paper's); "
                        "camera: one scene per camera, im_id = frame index")
    p.add_argument("--depth", choices=("real", "mock", "none"), default="real",
                   help="real: rendered Z (default); mock: masks at a fixed distance (the paper's); none")
    p.add_argument("--image-model", choices=("undistorted", "raw"), default="undistorted",
                   help="undistorted images (default) or the raw photos with masks warped onto them")
    p.add_argument("--alpha", type=float, default=0.0, help="undistortion alpha (0: no black border)")
    p.add_argument("--split", default="train", help="BOP split folder (default train)")
    p.add_argument("--depth-scale", type=float, default=1.0, help="mm per depth unit (default 1.0)")
    p.add_argument("--mock-depth-mm", type=float, default=1000.0, help="distance of mock depth (mm)")
    p.add_argument("--min-px-visib", type=int, default=1, help="drop instances with fewer visible pixels")
    p.add_argument("--keep-empty", action="store_true", help="keep images left without any instance")
    p.add_argument("--rgb-format", choices=("auto", "png", "jpg"), default="auto")
    p.add_argument("--workers", type=int, default=2, help="writer threads (default 2)")
    p.add_argument("--render-workers", type=int, default=0,
                   help="Blender render processes, each pinned to its share of the cores (default 0: one per "
                        "core, at most 8, with pip bpy; 1 inside a Blender binary); same output for any N")
    p.add_argument("--renderer", choices=("blender", "numpy"), default="blender",
                   help="blender: Cycles ID/Z passes (default); numpy: the CPU rasteriser (no bpy)")
    p.add_argument("--overwrite", action="store_true",
                   help="accept a dataset folder made with other options (its records are discarded)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..dataset.annotate import AnnotateOptions, annotate, annotation_objects, session_inputs
    from ..dataset.outdir import prepare_dataset_dir

    options = AnnotateOptions(layout=args.layout, depth=args.depth, image_model=args.image_model, alpha=args.alpha,
                              split=args.split, depth_scale=args.depth_scale, mock_depth_mm=args.mock_depth_mm,
                              min_px_visib=args.min_px_visib, keep_empty=args.keep_empty,
                              rgb_format=args.rgb_format, workers=args.workers, progress=not args.no_progress)
    prepare_dataset_dir(args.out, overwrite=args.overwrite)       # before any work: a file, unwritable, foreign
    inputs = session_inputs(args.sessions, args.calibration)
    objects = annotation_objects(inputs)
    if args.renderer == "numpy":
        from ..dataset.raster import RasterObject, make_render_fn

        render_fn = make_render_fn({n: RasterObject(n, i, m) for n, i, m in objects}, with_depth=args.depth == "real")
        close = (lambda: None)
    else:
        from ..blender.annotate_hook import blender_render_fn
        from ..blender.workers import default_render_workers

        n = args.render_workers if args.render_workers > 0 else default_render_workers()
        render_fn, close = blender_render_fn(objects, depth=args.depth == "real", render_workers=n)
    try:
        res = annotate(inputs, args.out, render_fn, options, overwrite=args.overwrite)
    finally:
        close()
    print(f"dataset: {res.out_dir} ({res.scenes} scenes, {res.images_written} images, {res.instances} instances; "
          f"dropped {res.images_dropped} images, {res.instances_dropped} instances, reasons in "
          f"{Path(res.out_dir) / 'report.json'}; rendered {res.rendered_now}, already done {res.skipped_done})")
    return 0
