"""Untracked occluders (issue 15 goals): visible masks against the studio's true visible masks.

    .venv/bin/python benchmarks/occluders.py SESSION [--renderer numpy|blender] [--out DIR]

SESSION is a ``multilog synth`` folder (its ``truth/visib/``: the true visible masks with props and movers
counted). The session is annotated twice with its true calibration (``truth/calibration.json``; raw
images, so that the masks lie on the truth's pixels), ``--occluders detect`` and ``--occluders ignore``;
per instance the IoU of ``mask_visib`` with the true visible mask. Goals (demo studio):

* instances whose true visib_fract the untracked occluders lower by >= 0.1: mean IoU >= 0.90 (the value
  without detection beside it), >= 90 % flagged ``untracked_occluder``;
* instances with no untracked occluder: mean IoU no lower than without detection (-0.002 at most), <= 2 %
  flagged;
* cost: annotate's time with detection <= 1.3 x without (CPU seconds of the process and wall seconds).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from multilog_bpy.calibration import read_calibration
from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput, annotate
from multilog_bpy.dataset.annotate.occluding import QA_FILE
from multilog_bpy.session import load_session


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _renderer(kind: str, inputs: list):
    from multilog_bpy.dataset.annotate import annotation_objects

    objects = annotation_objects(inputs)
    if kind == "numpy":
        from multilog_bpy.dataset.raster import RasterBackend

        return RasterBackend(objects, with_depth=False)
    from multilog_bpy.blender.annotate_hook import blender_backend

    return blender_backend(objects, depth=False)


def run_annotate(session_dir: Path, out: Path, occluders: str, renderer: str) -> tuple[float, float]:
    """Annotate; returns (wall s, CPU s of this process)."""
    session = load_session(session_dir)
    calib = read_calibration(session_dir / "truth/calibration.json")
    inp = SessionInput(session, calib)
    opts = AnnotateOptions(layout="camera", image_model="raw", depth="none", occluders=occluders, progress=False)
    backend = _renderer(renderer, [inp])
    t0, c0 = time.perf_counter(), _cpu_s()
    try:
        annotate([inp], out, backend, opts, overwrite=True)
    finally:
        backend.close()
    return time.perf_counter() - t0, _cpu_s() - c0


def _truth(session_dir: Path) -> dict:
    """(camera, image path) -> the frame's truth line."""
    out = {}
    for line in (session_dir / "truth/image_poses.jsonl").read_text().splitlines():
        d = json.loads(line)
        if "visib" in d:
            out[(d["camera"], d["image"])] = d
    return out


def score(session_dir: Path, dataset: Path) -> list[dict]:
    """Per written instance: IoU of mask_visib with the true visible mask, the truth's categories, the flag."""
    names = [o.name for o in load_session(session_dir).objects]
    truth = _truth(session_dir)
    flagged = set()
    qa = dataset / QA_FILE
    if qa.is_file():
        for r in json.loads(qa.read_text())["instances"]:
            if r["flags"]:
                flagged.add((r["scene_id"], r["im_id"], r["gt_id"]))
    rows = []
    for sdir in sorted((dataset / "train").iterdir()):
        src = json.loads((sdir / "scene_source.json").read_text())
        sid = int(sdir.name)
        for im, s in src.items():
            t = truth.get((s["camera"], s["image"]))
            if t is None:
                continue
            label = cv2.imread(str(session_dir / t["visib"]["mask"]), cv2.IMREAD_UNCHANGED)
            for gt_id, name in enumerate(s["instances"]):
                m = cv2.imread(str(sdir / "mask_visib" / f"{int(im):06d}_{gt_id:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
                want = label == names.index(name) + 1
                union = (m | want).sum()
                st = t["visib"]["objects"].get(name)
                lowered = (st["px_visib_tracked"] - st["px_visib"]) / st["px_amodal"] if st else 0.0
                rows.append({"iou": float((m & want).sum() / union) if union else 1.0, "lowered": lowered,
                             "untracked": bool(st and st["occluders"]),
                             "flagged": (sid, int(im), gt_id) in flagged})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("session", type=Path)
    ap.add_argument("--renderer", choices=["numpy", "blender"], default="numpy")
    ap.add_argument("--out", type=Path, help="folder for the two datasets (default: a temporary one)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="multilog_occ_") as tmp:
        base = args.out or Path(tmp)
        res = {}
        for mode in ("ignore", "detect"):
            wall, cpu = run_annotate(args.session, base / mode, mode, args.renderer)
            res[mode] = (wall, cpu, score(args.session, base / mode))
    rows_d, rows_i = res["detect"][2], res["ignore"][2]
    assert len(rows_d) == len(rows_i)
    print(f"session {args.session} ({len(rows_d)} instances), renderer {args.renderer}, truth calibration, raw images")
    hit = [i for i, r in enumerate(rows_d) if r["lowered"] >= 0.1]
    clean = [i for i, r in enumerate(rows_d) if not r["untracked"]]
    some = [i for i, r in enumerate(rows_d) if r["untracked"] and r["lowered"] < 0.1]
    for title, idx in (("lowered >= 0.1 by untracked occluders", hit), ("with no untracked occluder", clean),
                       ("untracked occluder, lowered < 0.1", some)):
        if not idx:
            print(f"{title}: none")
            continue
        iou_d = np.mean([rows_d[i]["iou"] for i in idx])
        iou_i = np.mean([rows_i[i]["iou"] for i in idx])
        fl = np.mean([rows_d[i]["flagged"] for i in idx])
        print(f"{title}: {len(idx)} instances, mean IoU {iou_d:.4f} with detection, {iou_i:.4f} without "
              f"({iou_d - iou_i:+.4f}); flagged {100 * fl:.1f} %")
    (wi, ci, _), (wd, cd, _) = res["ignore"], res["detect"]
    print(f"annotate: {wi:.1f} s wall / {ci:.1f} s CPU without detection, {wd:.1f} s / {cd:.1f} s with "
          f"(x {wd / wi:.2f} wall, x {cd / ci:.2f} CPU; CPU of this process, render workers not counted)")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _results

    sys.exit(_results.run(main))
