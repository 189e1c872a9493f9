"""``multilog intrinsics IMAGE_DIR --pattern COLSxROWS [--square-mm S] [--bayer PATTERN] [--json] [--out FILE]
[--no-cache] [--cache-dir DIR]``."""

from __future__ import annotations

import re
from pathlib import Path

from ..calib.detection_cache import add_cache_arguments, cache_from_arguments
from ..errors import InputError
from ..session import BAYER_NAMES


def parse_pattern(text: str) -> tuple[int, int]:
    """'9x6' -> (9, 6) inner corners (cols, rows)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 2 or int(m.group(2)) < 2:
        raise InputError(f"--pattern must be COLSxROWS inner corners (each >= 2), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def register(sub) -> None:
    p = sub.add_parser("intrinsics", help="intrinsic calibration (Zhang) from a folder of checkerboard images")
    p.add_argument("image_dir", help="folder of board images (png, jpg, ...)")
    p.add_argument("--pattern", required=True, help="inner corners COLSxROWS, e.g. 9x6")
    p.add_argument("--square-mm", type=float, default=1.0, help="square size (mm); does not change K")
    p.add_argument("--detector", choices=("auto", "classic", "sb"), default="auto",
                   help="corner detector: classic (findChessboardCorners + cornerSubPix), sb, auto = classic then sb")
    p.add_argument("--dist-model", default="auto", choices=("auto", "k1k2", "k1k2p1p2", "k1k2p1p2k3", "rational"),
                   help="distortion model: auto (default) = the simplest within 1 %% of the best leave-one-view-out "
                        "RMS; or forced (k1k2p1p2k3 is OpenCV's default)")
    p.add_argument("--bayer", type=str.upper, choices=BAYER_NAMES, metavar="PATTERN",
                   help="the images are raw Bayer mosaics of this pattern (RGGB, BGGR, GRBG, GBRG): demosaiced "
                        "before detection, as calibrate reads a camera with session.toml's bayer")
    p.add_argument("--name", default="camera", help="camera name used in messages")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--out", help="also write the JSON to this file")
    add_cache_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..calib.intrinsics import intrinsics_from_images, list_images
    from ..dataset.outdir import require_writable
    from ..fileio import dumps_json, write_json

    cols, rows = parse_pattern(args.pattern)
    if args.out:
        require_writable(args.out, what="intrinsics file")        # before the solve, not after it
    paths = list_images(args.image_dir)
    if not paths:
        raise InputError("no images (png, jpg, bmp, tif) in the folder", args.image_dir)
    res = intrinsics_from_images(paths, cols, rows, args.square_mm, name=args.name, detector=args.detector,
                                 dist_model=args.dist_model, bayer=args.bayer,
                                 cache=cache_from_arguments(args))
    d = res.to_json_dict()
    if args.out:
        write_json(args.out, d)
    if args.json:
        print(dumps_json(d), end="")
        return 0
    c = res.camera
    print(f"{args.name}: {c.width}x{c.height}, {res.n_views} views used, {len(res.dropped)} dropped, "
          f"RMS {res.rms_px:.4f} px, corner coverage {100 * res.coverage:.0f} %")
    s = res.std_intrinsics
    print(f"  fx {c.fx:.3f} +- {s[0]:.3f}  fy {c.fy:.3f} +- {s[1]:.3f}  cx {c.cx:.3f} +- {s[2]:.3f}  "
          f"cy {c.cy:.3f} +- {s[3]:.3f} px")
    print("  dist (k1, k2, p1, p2, k3...) " + ", ".join(f"{v:.5f}" for v in c.dist))
    if res.model_loo_rms_px:
        print(f"  distortion model {res.dist_model}: the simplest within 1 % of the best leave-one-view-out RMS ("
              + ", ".join(f"{m} {v:.4f}" for m, v in res.model_loo_rms_px.items()) + " px)")
    else:
        print(f"  distortion model {res.dist_model} (forced)")
    for v, r in zip(res.views, res.per_view_rms_px, strict=True):
        print(f"  {Path(v).name}: {r:.4f} px")
    for v, why in res.dropped:
        print(f"  dropped {Path(v).name}: {why}")
    return 0
