"""What the QA adds to ``multilog annotate`` (issue 14's goal: at most 25 % on the demo).

Runs ``multilog annotate`` on a session twice, as the user would, each into an empty temporary folder:
with ``--no-qa`` and with the QA (the default), the same options otherwise (the Cycles renderer with its
default render processes, ``--occluders detect``, the QA with its default ``--qa-workers``). For each run:
the wall time and the CPU time (user + system of the annotate process and every process it started, from
``getrusage(RUSAGE_CHILDREN)``), and for the QA run the QA pass's own CPU time as annotate logs it (``QA:
... s CPU``, its worker processes included). Printed: both runs, what the QA adds in wall and in CPU time
(the difference between the runs, as a share of the run without QA), and the QA pass's CPU time as a
share of the run without QA. The QA's camera passes run in as many processes as annotate chooses (its
default ``--qa-workers``: one per CPU where Blender is not loaded in annotate's process), printed too.

On a shared machine wall times read high and vary with the load; the CPU times vary less (but rise with
contention too): run it on an idle machine, or compare CPU. ``--repeat N`` runs the pair N times
(alternating) and reports the medians.

Usage: ``python benchmarks/qa_cost.py [--session /work/demo5/session] [--calibration
/work/demo5/tuned.json] [--repeat 1] [--renderer blender|numpy] [--json] [--no-record]``. The last line
is JSON; the run is recorded in benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QA_LINE = re.compile(r"QA: \d+ instances scored, \d+ flagged, ([0-9.]+) s CPU \((\d+) processes\)")


def run_annotate(session: str, calibration: str, out: Path, qa: bool, renderer: str) -> dict:
    """One ``annotate`` run: ``{"wall_s", "cpu_s", "qa_cpu_s"}`` (the last None without QA)."""
    cmd = [sys.executable, "-m", "multilog_bpy.cli", "annotate", session, "--calibration", calibration,
           "--out", str(out), "--no-progress", "--renderer", renderer] + ([] if qa else ["--no-qa"])
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"annotate failed ({proc.returncode}): {' '.join(cmd)}\n{proc.stderr[-3000:]}")
    m = QA_LINE.search(proc.stderr + proc.stdout)
    if qa and m is None:
        sys.exit("annotate printed no 'QA: ... s CPU' line (logging level?)")
    return {"wall_s": wall, "cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime),
            "qa_cpu_s": float(m.group(1)) if qa and m else None, "qa_processes": int(m.group(2)) if qa and m else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--session", default="/work/demo5/session")
    ap.add_argument("--calibration", default=None, help="default: tuned.json beside the session folder")
    ap.add_argument("--renderer", default="blender", choices=("blender", "numpy"))
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args()
    cal = args.calibration or str(Path(args.session).resolve().parent / "tuned.json")
    runs: dict[str, list[dict]] = {"no_qa": [], "qa": []}
    with tempfile.TemporaryDirectory(prefix="qa_cost_") as tmp:
        for k in range(args.repeat):
            for name in ("no_qa", "qa"):
                out = Path(tmp) / f"{name}_{k}"
                runs[name].append(run_annotate(args.session, cal, out, name == "qa", args.renderer))
                if not args.json:
                    r = runs[name][-1]
                    print(f"annotate {'with' if name == 'qa' else 'without'} QA, run {k + 1}: {r['wall_s']:.1f} s "
                          f"wall, {r['cpu_s']:.1f} s CPU" + (f" (QA pass {r['qa_cpu_s']:.1f} s CPU in "
                                                             f"{r['qa_processes']} processes)"
                                                             if r["qa_cpu_s"] is not None else ""))

    def med(name, key):
        return statistics.median(r[key] for r in runs[name])

    res = {"session": args.session, "calibration": cal, "renderer": args.renderer, "repeat": args.repeat,
           "cpus": len(os.sched_getaffinity(0)), "load_1min": os.getloadavg()[0],
           "no_qa_wall_s": med("no_qa", "wall_s"), "no_qa_cpu_s": med("no_qa", "cpu_s"),
           "qa_wall_s": med("qa", "wall_s"), "qa_cpu_s": med("qa", "cpu_s"), "qa_pass_cpu_s": med("qa", "qa_cpu_s")}
    res["qa_adds_wall_pct"] = 100 * (res["qa_wall_s"] - res["no_qa_wall_s"]) / res["no_qa_wall_s"]
    res["qa_adds_cpu_pct"] = 100 * (res["qa_cpu_s"] - res["no_qa_cpu_s"]) / res["no_qa_cpu_s"]
    res["qa_pass_cpu_pct"] = 100 * res["qa_pass_cpu_s"] / res["no_qa_cpu_s"]
    res["goal_pct"] = 25.0
    if not args.json:
        print(f"QA adds {res['qa_adds_wall_pct']:.1f} % wall, {res['qa_adds_cpu_pct']:.1f} % CPU to annotate "
              f"(the QA pass alone: {res['qa_pass_cpu_s']:.1f} s CPU = {res['qa_pass_cpu_pct']:.1f} % of annotate "
              f"without QA; goal <= 25 %; {res['cpus']} CPUs, load {res['load_1min']:.1f})")
    print(json.dumps(res))


if __name__ == "__main__":
    import _results

    sys.exit(_results.run(main))
