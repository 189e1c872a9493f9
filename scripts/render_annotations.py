"""Render a session's annotations (masks, amodal masks, depth, boxes) with Cycles.

Two ways to run it, one code path (``multilog_bpy.blender.render_session``):

    python scripts/render_annotations.py SESSION --calibration calibration.json --out OUT [--workers N]
    blender -b -P scripts/render_annotations.py -- SESSION --calibration calibration.json --out OUT

Inside a Blender binary, Blender's Python must find multilog_bpy's dependencies (numpy ships with Blender;
opencv-python-headless, scipy and tqdm do not): e.g. ``PYTHONPATH=.venv/lib/python3.11/site-packages``
(Blender 5.0 bundles Python 3.11). ``--workers`` > 1 needs pip bpy (the first form).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # running from a checkout without installing
    sys.path.insert(0, str(REPO))


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="render_annotations.py", description=__doc__.split("\n")[0])
    p.add_argument("session", help="session folder (with session.toml)")
    p.add_argument("--calibration", required=True, help="calibration.json")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--workers", type=int, default=1, help="render processes (default 1)")
    p.add_argument("--raw", action="store_true", help="annotate the raw (distorted) images instead of undistorted")
    p.add_argument("--alpha", type=float, default=0.0, help="undistortion alpha (cv2.getOptimalNewCameraMatrix)")
    p.add_argument("--kind", default="frames", help="images of this kind (frames, board, intrinsics)")
    p.add_argument("--camera", action="append", dest="cameras", help="only this camera (repeatable)")
    p.add_argument("--depth-scale", type=float, default=0.1, help="depth PNG unit in mm (default 0.1)")
    p.add_argument("-q", "--quiet", action="store_true")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    from multilog_bpy.blender.render_session import render_session
    from multilog_bpy.errors import MultilogError

    try:
        summary = render_session(args.session, args.calibration, args.out, workers=args.workers, raw=args.raw,
                                 alpha=args.alpha, kind=args.kind, cameras=args.cameras,
                                 depth_scale=args.depth_scale, progress=not args.quiet)
    except MultilogError as exc:
        print(f"render_annotations: error: {exc}", file=sys.stderr)
        return 2
    print(f"{summary['images']} images, {summary['instances']} instances, {summary['dropped']} dropped "
          f"(image, object) pairs -> {summary['out']}")
    return 0


if __name__ == "__main__":
    rc = main()
    if "bpy" in sys.modules and not getattr(sys.modules["bpy"].app, "module", True):
        # inside a Blender binary: sys.exit would only stop the script; quit Blender with the status
        import os

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sys.exit(rc)
