"""Issue 13's goal over seeds: the table of ``benchmarks/clock_joint.py --json`` files (one per seed).

Per seed and run (``joint``, and ``one-pass`` / ``rotations`` where the file has them, each against ``known``):
both readings of the goal (the worst per-camera difference, estimated - known, centre mm / rotation deg; the
difference of the summary figures, median and worst over cameras), the clock errors over the recording, each
against its reported 1-sigma bound, and the clock search's cost (calibrate CPU, estimated - known). Then over
all seeds: how many meet each reading, the clocks within 2 ms, the coverage of the bounds (error / bound within
1, 2, 3), and each camera's centre difference against its ``spread`` (the 1-sigma the clock's uncertainty alone
gives it, ``sqrt(sigma^2 - sigma_known^2)`` of the solve's own centre sigmas).

    python benchmarks/clock_joint_seeds.py FILE.json [FILE.json ...]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path

from clock_joint import CLOCK_GOAL_S, GOAL_DEG, GOAL_MM, _spread


def seed_rows(d: dict) -> list[dict]:
    """Per estimated-clock run of one ``clock_joint --json`` file: the goal's readings, clocks and cost."""
    res, known = d["results"], d["results"]["known"]
    k, ks = known["cameras"], known["summary"]
    rows = []
    for label in [lb for lb in res if "/" not in lb and lb != "known"]:
        e, sm = res[label]["cameras"], res[label]["summary"]
        cams = sorted(set(e) & set(k))
        dmm = {n: e[n]["center_mm"] - k[n]["center_mm"] for n in cams}
        ddeg = {n: e[n]["rotation_deg"] - k[n]["rotation_deg"] for n in cams}
        summ = {f: sm[f] - ks[f] for f in ("median_center_mm", "median_rotation_deg", "max_center_mm",
                                           "max_rotation_deg")}
        bound = {n: b for n, b in d["bound_s"].get(label, {}).items() if b}
        sig = d.get("sigma_model", {})  # (files of before its spread column have none)
        spread = {n: _spread(sig[label][n][0], sig["known"][n][0])
                  for n in cams if n in sig.get(label, {}) and n in sig.get("known", {})}
        cpu = d.get("cpu_s", {})
        rows.append({
            "seed": d["seed"], "run": label, "dmm": dmm, "ddeg": ddeg, "summary": summ, "spread": spread,
            "worst_mm": max(dmm.values()), "worst_deg": max(ddeg.values()),
            "clock_ms": {n: e[n]["clock_s"] * 1e3 for n in bound},
            "ratio": {n: e[n]["clock_s"] / bound[n] for n in bound},
            "cost_s": cpu[label] - cpu["known"] if label in cpu and "known" in cpu else float("nan"),
            "per_camera_met": max(dmm.values()) <= GOAL_MM and max(ddeg.values()) <= GOAL_DEG,
            "summary_met": max(summ["median_center_mm"], summ["max_center_mm"]) <= GOAL_MM
            and max(summ["median_rotation_deg"], summ["max_rotation_deg"]) <= GOAL_DEG})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+", help="clock_joint.py --json files (one per seed)")
    args = ap.parse_args()
    rows = [r for f in args.files for r in seed_rows(json.loads(Path(f).read_text()))]
    print(f"goal: per camera centre <= +{GOAL_MM} mm, rotation <= +{GOAL_DEG} deg (estimated - known clocks); "
          f"every clock <= {CLOCK_GOAL_S * 1e3:.0f} ms over the recording")
    for r in rows:
        s = r["summary"]
        print(f"seed {r['seed']} {r['run']}: worst camera {r['worst_mm']:+.3f} mm, {r['worst_deg']:+.4f} deg "
              f"({'met' if r['per_camera_met'] else 'NOT met'}); summary median {s['median_center_mm']:+.3f} mm "
              f"{s['median_rotation_deg']:+.4f} deg, worst {s['max_center_mm']:+.3f} mm {s['max_rotation_deg']:+.4f} "
              f"deg ({'met' if r['summary_met'] else 'NOT met'}); cost {r['cost_s']:+.1f} s CPU")
        print("    centre diff / spread mm: " + ", ".join(
            f"{n} {v:+.3f}/{r['spread'].get(n, math.nan):.3f}" for n, v in sorted(r["dmm"].items())))
        print("    clock ms (error / bound): " + ", ".join(
            f"{n} {r['clock_ms'][n]:.2f} ({r['ratio'][n]:.2f})" for n in sorted(r["clock_ms"])) or "-")
    for run in dict.fromkeys(r["run"] for r in rows):
        rs = [r for r in rows if r["run"] == run]
        ratios = [x for r in rs for x in r["ratio"].values()]
        clocks = [x for r in rs for x in r["clock_ms"].values()]
        z = [r["dmm"][n] / r["spread"][n] for r in rs for n in r["dmm"] if r["spread"].get(n, 0) > 0]
        diffs = [x for r in rs for x in r["dmm"].values()]
        costs = [r["cost_s"] for r in rs if math.isfinite(r["cost_s"])]
        print(f"\n{run} over {len(rs)} seeds: per-camera reading met in {sum(r['per_camera_met'] for r in rs)}, "
              f"summary reading met in {sum(r['summary_met'] for r in rs)}")
        rms = math.sqrt(statistics.fmean(x * x for x in diffs))
        print("  worst camera per seed: " + ", ".join(f"{r['worst_mm']:+.3f} mm" for r in rs)
              + f"; centre diffs over {len(diffs)} cameras: RMS {rms:.3f} mm, max |diff| {max(map(abs, diffs)):.3f} mm")
        if z:
            zr = math.sqrt(statistics.fmean(x * x for x in z))
            print(f"  centre diff / spread over {len(z)} cameras: RMS {zr:.2f} (1 if the clock's uncertainty explains "
                  f"the differences), max |.| {max(map(abs, z)):.2f}")
        if clocks:
            print(f"  clocks <= {CLOCK_GOAL_S * 1e3:.0f} ms: {sum(c <= CLOCK_GOAL_S * 1e3 for c in clocks)} of "
                  f"{len(clocks)} (max {max(clocks):.2f} ms); error / 1-sigma bound within 1: "
                  f"{sum(x <= 1 for x in ratios)}, 2: {sum(x <= 2 for x in ratios)}, 3: {sum(x <= 3 for x in ratios)}"
                  f" of {len(ratios)} (a Gaussian: 68 / 95 / 99.7 %), max {max(ratios):.2f}")
        if costs:
            print(f"  clock search cost (calibrate CPU, estimated - known): median {statistics.median(costs):+.1f} s, "
                  f"max {max(costs):+.1f} s")
    return 0


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import _results

    sys.exit(_results.run(main))
