"""How long the README's first command takes: ``scripts/demo.py`` (``make demo``) from an empty output folder
and an empty board detection cache, as a newcomer runs it; then the same command again (everything reused
but the calibrations, whose board detections now come from the cache).

    python benchmarks/demo_time.py [--size quick] [--out /tmp/demo_time] [--no-rerun]

Prints every step's wall and CPU time (CPU: this process and its children; on a shared machine wall time
reads high, CPU time does not), the totals and the load average at the start and the end. Issue 14's goal:
<= 5 min end to end on 2 idle cores.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STEP = re.compile(r"^--- (.+): ok in ([\d.]+) s \(CPU ([\d.]+) s\)$", re.MULTILINE)
TOTAL = re.compile(r"^Demo finished in (\d+) s \(CPU (\d+) s\)\.$", re.MULTILINE)


def _run(out: Path, size: str, cache: Path) -> str:
    env = dict(os.environ, MULTILOG_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "demo.py"), "--out", str(out), "--size", size],
                       env=env, capture_output=True, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stdout[-4000:] + p.stderr[-4000:])
        raise SystemExit(f"scripts/demo.py failed with exit {p.returncode}")
    return p.stdout


def _table(title: str, text: str) -> None:
    print(f"{title}:")
    print(f"  {'step':<28} {'wall s':>7} {'CPU s':>7}")
    for name, wall, cpu in STEP.findall(text):
        print(f"  {name:<28} {float(wall):>7.1f} {float(cpu):>7.1f}")
    m = TOTAL.search(text)
    print(f"  {'total':<28} {int(m.group(1)):>7d} {int(m.group(2)):>7d}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="quick")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: a new temporary one, removed)")
    ap.add_argument("--no-rerun", action="store_true", help="only the first run")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="demo_time_"))
    out = args.out or tmp / "demo"
    if out.exists():
        shutil.rmtree(out)
    try:
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        first = _run(out, args.size, tmp / "cache")
        wall = time.perf_counter() - t0
        print(f"size {args.size}, {os.cpu_count()} cores, load average at the start {load0[0]:.1f} "
              f"(1 min), at the end {os.getloadavg()[0]:.1f}; wall {wall:.0f} s with the interpreter's start")
        _table("from an empty folder and an empty detection cache", first)
        if not args.no_rerun:
            for f in ("calibration.json", "calibration_paper.json"):
                (out / f).unlink()
            _table("again, calibrations redone (detections from the cache, the rest reused)",
                   _run(out, args.size, tmp / "cache"))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _results

    sys.exit(_results.run(main))
