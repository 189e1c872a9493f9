"""``multilog scene SESSION --calibration calibration.json --out scene.blend``."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("scene", help="build the Blender scene of a session (cameras, keyframed meshes, photos)")
    p.add_argument("session", help="session folder (with session.toml)")
    p.add_argument("--calibration", required=True, help="calibration.json")
    p.add_argument("--out", required=True, help="the .blend to write")
    p.add_argument("--alpha", type=float, default=0.0, help="undistortion alpha of the pinhole cameras")
    p.add_argument("--kind", default="frames", help="photos used as camera backgrounds (frames, board, all)")
    p.add_argument("--no-backgrounds", action="store_true", help="no photos as camera backgrounds")
    p.add_argument("--backgrounds-dir", help="where undistorted background JPEGs go "
                                             "(default: <out stem>_backgrounds/ beside the .blend)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..blender.scene import build_scene, save_blend
    from ..calibration import read_calibration
    from ..dataset.outdir import require_writable
    from ..mocap import load_session_trajectories
    from ..session_rules import require_valid_session

    require_writable(args.out, what=".blend file")
    session = require_valid_session(args.session, "scene")
    calibration = read_calibration(args.calibration)
    trajectories = load_session_trajectories(session)
    out = Path(args.out)
    bg = None
    if not args.no_backgrounds:
        bg = Path(args.backgrounds_dir) if args.backgrounds_dir else out.parent / f"{out.stem}_backgrounds"
    scene = build_scene(session, calibration, trajectories, alpha=args.alpha,
                        kind=None if args.kind == "all" else args.kind, background_dir=bg)
    save_blend(out)
    print(f"{out}: {len(scene.objects)} objects, frames {scene.frame_start}-{scene.frame_end} at "
          f"{scene['multilog_rate_hz']:g} Hz")
    return 0
