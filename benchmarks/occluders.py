"""Untracked occluders (issue 15 goals): visible masks against the studio's true visible masks.

    .venv/bin/python benchmarks/occluders.py SESSION [--renderer numpy|blender] [--out DIR]

SESSION is a ``multilog synth`` folder (its ``truth/visib/``: the true visible masks with props and movers
counted). The session is annotated twice with its true calibration (``truth/calibration.json``; raw
images, so that the masks lie on the truth's pixels), ``--occluders detect`` and ``--occluders ignore``;
per instance the IoU of ``mask_visib`` with the true visible mask. Goals (demo studio):

* instances whose true visib_fract the untracked occluders lower by >= 0.1: mean IoU >= 0.90 (the value
  without detection beside it), >= 90 % flagged ``untracked_occluder``; printed also apart for those with
  at least / fewer than MIN_TRUE_PX true visible pixels, beside the perfect removal's IoU (the truly
  hidden pixels taken exactly out of the rendered mask: the ceiling that pose and render errors leave);
* instances with no untracked occluder: mean IoU no lower than without detection (-0.002 at most), <= 2 %
  flagged;
* cost: annotate's time with detection <= 1.3 x without (CPU seconds of the process and wall seconds).

Printed for all cameras, and apart for the held-out cameras (cam05-cam08: the detection's constants were
tuned looking at cam01-cam04 only) and the others. An instance that the detection drops (too few visible
pixels left, ``min_px_visib``) counts as an empty mask.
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
from multilog_bpy.dataset.annotate.writing import OCCLUDED_AFTER
from multilog_bpy.session import load_session


def _cpu_s() -> float:
    """CPU seconds of this process and of its ended children (annotate forks its QA passes where no other
    thread runs: with this process alone, the run that could fork looked half as costly)."""
    return sum(r.ru_utime + r.ru_stime for r in map(resource.getrusage, (resource.RUSAGE_SELF,
                                                                             resource.RUSAGE_CHILDREN)))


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
    """Per instance, sorted by (camera, image, object): IoU of mask_visib with the true visible mask (1 when both
    are empty), the truth's categories, the flag, ``px_true`` (true visible pixels) and ``ceiling``: the IoU
    that removing exactly the truly hidden pixels from this mask would reach (``|mask & true| / |true|``, 1
    when the true mask is empty; on the ``ignore`` run: the perfect removal's). An instance dropped because
    the occluders left too few visible pixels (``min_px_visib`` after the removal) is scored as an empty
    mask, flagged, ``dropped`` True."""
    names = [o.name for o in load_session(session_dir).objects]
    truth = _truth(session_dir)
    flagged = set()
    qa = dataset / QA_FILE
    if qa.is_file():
        for r in json.loads(qa.read_text())["instances"]:
            if r["flags"]:
                flagged.add((r["scene_id"], r["im_id"], r["gt_id"]))
    todo = []  # (camera, image, object, mask_visib or None: dropped, flagged)
    for sdir in sorted((dataset / "train").iterdir()):
        src = json.loads((sdir / "scene_source.json").read_text())
        sid = int(sdir.name)
        for im, s in src.items():
            for gt_id, name in enumerate(s["instances"]):
                todo.append((s["camera"], s["image"], name, sdir / "mask_visib" / f"{int(im):06d}_{gt_id:06d}.png",
                             (sid, int(im), gt_id) in flagged))
    for d in json.loads((dataset / "report.json").read_text())["drops"]:
        if d["object"] and d["reason"].endswith(OCCLUDED_AFTER):
            todo.append((d["camera"], d["image"], d["object"], None, True))
    rows = []
    for camera, image, name, mask_path, flag in sorted(todo, key=lambda t: t[:3]):
        t = truth.get((camera, image))
        if t is None:
            continue
        label = cv2.imread(str(session_dir / t["visib"]["mask"]), cv2.IMREAD_UNCHANGED)
        want = label == names.index(name) + 1
        m = np.zeros_like(want) if mask_path is None else cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE) > 0
        union = (m | want).sum()
        st = t["visib"]["objects"].get(name)
        lowered = (st["px_visib_tracked"] - st["px_visib"]) / st["px_amodal"] if st else 0.0
        n_true = int(want.sum())
        rows.append({"camera": camera, "image": image, "object": name,
                     "iou": float((m & want).sum() / union) if union else 1.0, "lowered": lowered,
                     "px_true": n_true, "ceiling": float((m & want).sum() / n_true) if n_true else 1.0,
                     "untracked": bool(st and st["occluders"]), "flagged": flag, "dropped": mask_path is None})
    return rows


MIN_TRUE_PX = 20
"""Hidden instances are also reported apart by their true visible pixels: under this, any mask but an exact
match scores about 0 (an empty true mask scores 1 only against an empty one)."""
HOLDOUT = ("cam05", "cam06", "cam07", "cam08")
"""Cameras not looked at while the detection's constants were tuned (on cam01-cam04)."""


def _report(title: str, rows_d: list, rows_i: list) -> None:
    hit = [i for i, r in enumerate(rows_d) if r["lowered"] >= 0.1]
    clean = [i for i, r in enumerate(rows_d) if not r["untracked"]]
    some = [i for i, r in enumerate(rows_d) if r["untracked"] and r["lowered"] < 0.1]
    print(f"{title}:")
    for what, idx in (("lowered >= 0.1 by untracked occluders", hit), ("with no untracked occluder", clean),
                      ("untracked occluder, lowered < 0.1", some)):
        if not idx:
            print(f"  {what}: none")
            continue
        iou_d = np.mean([rows_d[i]["iou"] for i in idx])
        iou_i = np.mean([rows_i[i]["iou"] for i in idx])
        fl = np.mean([rows_d[i]["flagged"] for i in idx])
        dropped = sum(rows_d[i]["dropped"] for i in idx)
        print(f"  {what}: {len(idx)} instances, mean IoU {iou_d:.4f} with detection, {iou_i:.4f} without "
              f"({iou_d - iou_i:+.4f}); flagged {100 * fl:.1f} %" + (f" ({dropped} dropped)" if dropped else ""))
        if idx is hit:
            for sub, keep in ((f">= {MIN_TRUE_PX} true visible px", True), (f"< {MIN_TRUE_PX}", False)):
                js = [i for i in idx if (rows_d[i]["px_true"] >= MIN_TRUE_PX) == keep]
                if js:
                    print(f"    {sub}: {len(js)}, mean IoU {np.mean([rows_d[i]['iou'] for i in js]):.4f} "
                          f"({np.mean([rows_i[i]['iou'] for i in js]):.4f} without); perfect removal "
                          f"{np.mean([rows_i[i]['ceiling'] for i in js]):.4f}")
            print(f"    perfect removal, all of them: {np.mean([rows_i[i]['ceiling'] for i in idx]):.4f}")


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
    assert [r["object"] for r in rows_d] == [r["object"] for r in rows_i]
    print(f"session {args.session} ({len(rows_d)} instances), renderer {args.renderer}, truth calibration, raw images")
    _report("all cameras", rows_d, rows_i)
    for title, keep in ((f"held out ({', '.join(HOLDOUT)})", True), ("tuned on (the others)", False)):
        idx = [i for i, r in enumerate(rows_d) if (r["camera"] in HOLDOUT) == keep]
        if idx and len(idx) < len(rows_d):
            _report(title, [rows_d[i] for i in idx], [rows_i[i] for i in idx])
    (wi, ci, _), (wd, cd, _) = res["ignore"], res["detect"]
    print(f"annotate: {wi:.1f} s wall / {ci:.1f} s CPU without detection, {wd:.1f} s / {cd:.1f} s with "
          f"(x {wd / wi:.2f} wall, x {cd / ci:.2f} CPU; CPU of this process and its ended children)")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _results

    sys.exit(_results.run(main))
