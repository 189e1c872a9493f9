"""The dataset writer's PNG encoders (``multilog_bpy.dataset.png``) on real renders of the demo scene.

Renders ``--images`` images of ``annotate_throughput``'s demo scene (one Renderer, Cycles, a few seconds),
then times, on this thread's clock, best of ``--passes`` passes:

1. masks: the run encoder of the crops (``bop.encode_mask(MaskCrop)``, what the writer uses) against zlib
   level 1 Z_RLE on the same rows as bytes (the encoder used before 2026-12-16); ms a mask and bytes a file;
2. depth: the band of the depth image (``ImageRender.depth_band`` -> ``bop.depth_to_uint16``, 0.1 mm)
   deflated with zlib level 1, default strategy (used) against Z_RLE; ms and KB an image.

The last stdout line is JSON. Usage: ``python benchmarks/png_encode.py [--images 60] [--passes 5]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import zlib
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from multilog_bpy.dataset import bop, png  # noqa: E402


def _mask_rows_zlib(crop, strategy: int) -> bytes:
    """The mask PNG with its band deflated by zlib from the rows' bytes (the encoder before the run
    encoder, with ``strategy``)."""
    r0, r1 = png.row_band(crop.data) if crop.data.size else (0, 0)
    band = np.zeros((r1 - r0, crop.width), np.uint8)
    band[:, crop.x:crop.x + crop.data.shape[1]] = crop.data[r0:r1].view(np.uint8) * np.uint8(255)
    row_bytes = 1 + crop.width
    y0 = crop.y + r0 if r1 > r0 else 0
    raw = np.zeros((r1 - r0, row_bytes), np.uint8)
    raw[:, 1:] = band
    segments = png._zero_rows(y0, row_bytes)
    adler = png._adler_zeros(1, y0 * row_bytes)
    if r1 > r0:
        segments.append(png._deflate_segment(raw, strategy))
        adler = zlib.adler32(raw, adler)
    rest = crop.height - (y0 + r1 - r0)
    segments += png._zero_rows(rest, row_bytes)
    return png._png(crop.width, crop.height, 8, segments, png._adler_zeros(adler, rest * row_bytes))


def _best(fn, items, passes: int) -> tuple[float, int]:
    best, size = float("inf"), 0
    for _ in range(passes):
        t = time.thread_time()
        size = sum(len(fn(x)) for x in items)
        best = min(best, time.thread_time() - t)
    return best, size


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--images", type=int, default=60)
    ap.add_argument("--passes", type=int, default=5)
    args = ap.parse_args()
    import annotate_throughput as at

    from multilog_bpy.blender.render import Renderer

    objs, jobs = at.demo_jobs(args.images, seed=1)
    with Renderer(objs, threads=1) as r:
        renders = [r.render(j.camera, j.T_cam_obj) for j in jobs]
    crops = [c for res in renders for inst in res.instances for c in (inst.mask_crop, inst.visib_crop)]
    # the same pixels both ways
    for c in crops[:20]:
        a, b = (cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_UNCHANGED)
                for d in (bop.encode_mask(c), _mask_rows_zlib(c, zlib.Z_RLE)))
        assert np.array_equal(a, b) and np.array_equal(a > 0, c.full())
    t_run, n_run = _best(bop.encode_mask, crops, args.passes)
    t_rle, n_rle = _best(lambda c: _mask_rows_zlib(c, zlib.Z_RLE), crops, args.passes)
    bands = []
    for res in renders:
        r0, b = res.depth_band()
        d16, _ = bop.depth_to_uint16(b, 0.1)
        raw = np.zeros((len(d16), 1 + 2 * d16.shape[1]), np.uint8)
        raw[:, 1:] = d16.astype(">u2").view(np.uint8)
        bands.append(raw)
    t_def, n_def = _best(lambda b: png._deflate_segment(b, zlib.Z_DEFAULT_STRATEGY), bands, args.passes)
    t_drle, n_drle = _best(lambda b: png._deflate_segment(b, zlib.Z_RLE), bands, args.passes)
    nm, ni = len(crops), len(bands)
    out = {"masks": nm, "images": ni,
           "mask_ms_runs": round(1000 * t_run / nm, 3), "mask_ms_zlib_rle": round(1000 * t_rle / nm, 3),
           "mask_bytes_runs": round(n_run / nm), "mask_bytes_zlib_rle": round(n_rle / nm),
           "depth_ms_default": round(1000 * t_def / ni, 2), "depth_ms_rle": round(1000 * t_drle / ni, 2),
           "depth_kb_default": round(n_def / ni / 1e3, 1), "depth_kb_rle": round(n_drle / ni / 1e3, 1),
           "depth_band_mb": round(float(np.mean([b.nbytes for b in bands])) / 1e6, 2)}
    print(f"masks: runs {out['mask_ms_runs']} ms / {out['mask_bytes_runs']} B, zlib Z_RLE "
          f"{out['mask_ms_zlib_rle']} ms / {out['mask_bytes_zlib_rle']} B a mask", file=sys.stderr)
    print(f"depth: default {out['depth_ms_default']} ms / {out['depth_kb_default']} KB, Z_RLE "
          f"{out['depth_ms_rle']} ms / {out['depth_kb_rle']} KB an image", file=sys.stderr)
    print(json.dumps(out, sort_keys=True))
    return 0


if __name__ == "__main__":
    import _results

    sys.exit(_results.run(main))
