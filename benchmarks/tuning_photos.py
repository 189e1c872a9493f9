"""Issue 14's tuning goals on a synthetic session with ``truth/`` (the demo studio): tune with no hand masks.

    .venv/bin/python benchmarks/tuning_photos.py SESSION CALIBRATION_PAPER.json [--mask-tuned TUNED.json]
                     [--evidence photos,masks] [--workers 2] [--work DIR]

For each evidence it runs ``multilog tune`` (``--method contour``) from the given calibration, as a child
process timed by wall clock (``--workers N``), then once more with ``--workers 1`` for its CPU time (the
child's user + system time: with workers, the cameras run in processes of a ``forkserver`` that is no child of
ours, and their CPU time would be lost; the same result is checked); for ``photos`` on a copy of the session
with ``masks/`` removed (hard links, the original is not touched). On 2 idle cores the 8 cameras take about
CPU / 2 with ``--workers 2``. Then, per camera, the mean reprojection error of the objects' vertices against
the true camera (``benchmarks/tuning_accuracy.py``'s measure) and the goals: every camera <= 0.5 px, and not
more than 0.1 px above the mask-tuned result (``--mask-tuned``: a calibration tuned with masks from the same
start, e.g. by the IoU search ``--method optimize``); the whole tune <= 60 s on 2 cores.

The material, from the repository alone (D any folder; the mask reference is the slow part, ~25 min on 2 cores):

    multilog synth scenes/demo_warehouse.toml --out D/session --size demo --seed 0
    multilog calibrate D/session --out D/calibration_paper.json --method paper
    multilog tune D/session --calibration D/calibration_paper.json --out D/mask_optimize_from_paper.json \
        --method optimize --evidence masks --workers 2
    .venv/bin/python benchmarks/tuning_photos.py D/session D/calibration_paper.json \
        --mask-tuned D/mask_optimize_from_paper.json --evidence photos

The reference is the masks' IoU search from the same paper calibration; a calibration tuned from the joint
one (``multilog calibrate D/session --out D/calibration.json``, then tune) is no reference for this goal. A
second, held-out studio: the same with ``--seed 1``. The figures docs/tuning.md quotes for the "baseline
demo" and "demo5" were measured in session 11 on sessions of an older demo size that today's ``synth`` no
longer makes; RESULTS.md's ``tuning_photos`` section holds the latest run and its command.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from multilog_bpy.calibration import read_calibration
from multilog_bpy.session import load_session

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tuning_accuracy import camera_errors  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def copy_without_masks(src: Path, dst: Path) -> Path:
    """``src`` as hard links under ``dst``, without ``masks/``."""
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst, copy_function=os.link, ignore=lambda d, names: ["masks"] if Path(d) == src else [])
    return dst


def run_tune(session: Path, calibration: Path, out: Path, evidence: str, workers: int) -> tuple[float, float]:
    """(wall s, CPU s of the child and its workers) of one ``multilog tune``."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "multilog_bpy.cli", "-q", "tune", str(session), "--calibration",
                           str(calibration), "--out", str(out), "--method", "contour", "--evidence", evidence,
                           "--workers", str(workers)], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        raise SystemExit(f"tune failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    if workers > 1:
        print(proc.stdout.strip())
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def errors(session_dir: Path, calibration_path: Path) -> dict:
    session = load_session(session_dir)
    truth = read_calibration(session_dir / "truth" / "calibration.json")
    lines = [json.loads(x) for x in (session_dir / "truth" / "image_poses.jsonl").read_text().splitlines() if x.strip()]
    cal = read_calibration(calibration_path)
    out = {}
    for name in sorted(cal.cameras):
        poses = [x for x in lines if x["camera"] == name and "/frames/" in "/" + x["image"]]
        out[name] = camera_errors(session, truth, cal, name, poses or [x for x in lines if x["camera"] == name])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("session", type=Path)
    ap.add_argument("calibration", type=Path, help="the starting calibration (the paper method's)")
    ap.add_argument("--mask-tuned", type=Path, help="a mask-tuned calibration to compare with")
    ap.add_argument("--evidence", default="photos,masks", help="comma-separated (default photos,masks)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--work", type=Path, default=Path("benchmark_tuning_photos"))
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    start = errors(args.session, args.calibration)
    ref = errors(args.session, args.mask_tuned) if args.mask_tuned else None
    failed = False
    for ev in [e.strip() for e in args.evidence.split(",") if e.strip()]:
        sess = copy_without_masks(args.session, args.work / "session_no_masks") if ev == "photos" else args.session
        out = args.work / f"tuned_{ev}.json"
        print(f"=== tune --evidence {ev} ({'masks/ removed' if ev == 'photos' else 'with masks'}), "
              f"--workers {args.workers}, {os.cpu_count()} cores here")
        wall, cpu = run_tune(sess, args.calibration, out, ev, args.workers)
        got = errors(args.session, out)
        if args.workers > 1:  # the CPU time of the same tune in one process
            one = args.work / f"tuned_{ev}_workers1.json"
            _, cpu = run_tune(sess, args.calibration, one, ev, 1)
            same = errors(args.session, one)
            if any(abs(same[n]["reproj_px"] - got[n]["reproj_px"]) > 1e-9 for n in got):
                raise SystemExit(f"--workers 1 and --workers {args.workers} tuned differently ({ev})")
        print(f"{'camera':<8} {'start px':>9} {'tuned px':>9}" + (f" {'mask-tuned':>10} {'excess':>7}" if ref else "")
              + "  goal")
        for name in sorted(got):
            e = got[name]["reproj_px"]
            ok = e <= 0.5
            line = f"{name:<8} {start[name]['reproj_px']:9.3f} {e:9.3f}"
            if ref:
                excess = e - ref[name]["reproj_px"]
                ok &= excess <= 0.1
                line += f" {ref[name]['reproj_px']:10.3f} {excess:+7.3f}"
            print(line + ("  ok" if ok else "  MISSED"))
            failed |= not ok
        mean = float(np.mean([g["reproj_px"] for g in got.values()]))
        print(f"mean tuned reprojection error {mean:.3f} px; tune wall {wall:.1f} s with --workers {args.workers}, "
              f"CPU {cpu:.1f} s (--workers 1) (goal <= 60 s on 2 cores: {'ok' if wall <= 60 else 'MISSED'} by wall "
              f"here, the machine may be shared; {'ok' if cpu / 2 <= 60 else 'MISSED'} by CPU / 2)")
    print("goals: " + ("all met" if not failed else "some MISSED (see above)"))
    return 0


if __name__ == "__main__":
    import _results

    sys.exit(_results.run(main))
