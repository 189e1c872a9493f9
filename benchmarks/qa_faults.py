"""QA against injected faults (issue 14's goals) on a copy of the demo session.

The copy (``multilog_bpy.synth.faults.write_faulty_session``: images linked, never the source written)
carries four faults, placed in the demo's frame window (frames at ~89-93 s of the take; a session whose
frames start elsewhere gets them moved by the same whole number of seconds):

* ``offset``: klt_1 (standing still) off by 15 mm / 1 deg for 3 s (longer than ``max_glitch_s``: the
  mocap check sees two jumps, not one excursion, and drops only the instants next to them);
* ``flip``: robot_1 (moving) turned 180 deg for 1 s, as in a marker swap;
* ``clock``: cam03's frame time stamps 80 ms late;
* ``marker_frame``: pallet_1's marker frame 30 mm off for the whole take.

Every instance the annotation plans (``annotate``'s planning: the same poses, the same drops before
rendering; no pixels) is compared with the truth (``truth/calibration.json``, ``truth/image_poses.jsonl``):
its **true projected error** is the mean over the mesh's vertices of the distance between where the
annotation puts a vertex (estimated calibration, planned pose, the raw image's distortion) and where the
photo shows it (true camera, true pose), in px. Printed: per fault, the instances with a true error >= 2 px
and how many of them are dropped (mocap glitch) or flagged; the clean instances (< 2 px) dropped or
flagged; every glitch instant (the flipped body's instances inside the flip) and whether each is dropped or
flagged; and the goals (>= 95 % of the >= 2 px instances caught, <= 2 % of the clean ones, every glitch
instant).

Caught: dropped as a mocap glitch or flagged by the QA (``dataset/qa.py``: ``misaligned``, ``no_evidence``,
``pose_jump``; the same planning and QA pass as ``annotate``, no rendering).

Usage: ``python benchmarks/qa_faults.py [--session /work/baseline/demo/session]
[--calibration /work/baseline/demo/tuned.json] [--json]``. The last line is JSON. Recorded in
benchmarks/RESULTS.md, one section per session (:func:`results_section`: ``qa_faults`` for the baseline,
``qa_faults-demo5`` for ``/work/demo5/session``).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from multilog_bpy.calibration import read_calibration  # noqa: E402
from multilog_bpy.dataset.annotate import AnnotateOptions, SessionInput  # noqa: E402
from multilog_bpy.dataset.annotate.planning import collect_models, plan_session  # noqa: E402
from multilog_bpy.dataset.annotate.qa_pass import run_qa  # noqa: E402
from multilog_bpy.session import load_session  # noqa: E402
from multilog_bpy.synth.faults import Fault, write_faulty_session  # noqa: E402
from multilog_bpy.transforms import transform_points  # noqa: E402

FAULTS = [Fault("offset", "klt_1", 89.6, 92.6, offset_mm=15.0, offset_deg=1.0),
          Fault("flip", "robot_1", 90.6, 91.6),
          Fault("clock", "cam03", clock_s=0.08),
          Fault("marker_frame", "pallet_1", offset_mm=30.0)]
ERROR_PX = 2.0
PERIOD_S = 1.0 / 120.0
"""The demo's mocap period: an instant this close to a fault's window is interpolated from a faulty sample."""


def projected_error_px(cam_est, T_est, cam_true, T_true, vertices_mm) -> float:
    """Mean vertex distance (px) between the annotation's projection and the photo's."""
    uv_e, _ = cam_est.project(transform_points(T_est, vertices_mm))
    uv_t, _ = cam_true.project(transform_points(T_true, vertices_mm))
    return float(np.linalg.norm(uv_e - uv_t, axis=1).mean())


def _truth_rows(session_root: Path) -> dict:
    rows = {}
    for line in (session_root / "truth" / "image_poses.jsonl").read_text().splitlines():
        r = json.loads(line)
        rows[r["image"]] = r
    return rows


def _touches(f: Fault, t: float) -> bool:
    """The pose fault ``f`` changes the pose sampled at ``t`` (inside its window, or interpolated from it)."""
    return f.t_start_s - PERIOD_S < t < f.t_end_s + PERIOD_S


def shifted_faults(shift_s: float) -> list:
    """FAULTS with their windows moved by ``shift_s`` (mocap clock)."""
    return [Fault(f.kind, f.target, f.t_start_s + shift_s, f.t_end_s + shift_s, f.offset_mm, f.offset_deg,
                  f.clock_s) for f in FAULTS]


def frame_window_shift_s(session, calibration) -> float:
    """How far (whole seconds) the session's frames start after the demo's 89 s, where FAULTS sit: the
    faults go into the session's own frame window (the demo of issue 13 has a 620 s take, its frames at
    ~616 s)."""
    from multilog_bpy.mocap import load_session_trajectories
    from multilog_bpy.mocap.sync import export_frame_times_s, records_t_mocap_s

    times = export_frame_times_s(load_session_trajectories(session))
    t0 = min(float(np.nanmin(records_t_mocap_s(session.images(c.name, "frames"), calibration[c.name], times,
                                               session.camera_dir(c.name) / "timestamps.csv")))
             for c in session.cameras)
    return float(round(t0 - 89.0))


def _cause(body: str, camera: str, t: float) -> str:
    """The fault that touches this instance (the annotation's instant ``t``), '' for none."""
    for f in FAULTS:
        if (f.kind == "clock" and f.target == camera) or (f.kind != "clock" and f.target == body and _touches(f, t)):
            return f.kind
    return ""


DEFAULT_SESSION = "/work/baseline/demo/session"


def results_section(argv: list[str]) -> str:
    """The RESULTS.md section of a run: ``qa_faults`` on the default session, else ``qa_faults-<name of the
    session folder's parent>`` (``/work/demo5/session``: ``qa_faults-demo5``), so that the held-out
    session's run keeps its own section beside the baseline's."""
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--session", default=DEFAULT_SESSION)
    session = Path(ap.parse_known_args(argv)[0].session).resolve()
    if session == Path(DEFAULT_SESSION).resolve():
        return "qa_faults"
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", session.parent.name if session.name == "session" else session.name)
    return f"qa_faults-{name}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--session", default=DEFAULT_SESSION)
    ap.add_argument("--calibration", default="/work/baseline/demo/tuned.json")
    ap.add_argument("--json", action="store_true", help="(the last line is JSON anyway)")
    ap.add_argument("--misaligned-px", type=float, default=2.0, help="the QA's misaligned limit (px)")
    ap.add_argument("--rows", help="write one JSON line per instance here (scores, true error, cause)")
    args = ap.parse_args()
    src = Path(args.session)
    truth_cal = read_calibration(src / "truth" / "calibration.json")
    truth = _truth_rows(src)
    cal = read_calibration(args.calibration)
    global FAULTS
    shift = frame_window_shift_s(load_session(src), cal)
    FAULTS = shifted_faults(shift)
    print(f"faults placed {shift:+.0f} s from the demo's window: " + "; ".join(
        f"{f.kind} {f.target}" + (f" {f.t_start_s:.1f}-{f.t_end_s:.1f} s" if np.isfinite(f.t_start_s) else "")
        for f in FAULTS))
    with tempfile.TemporaryDirectory(prefix="qa_faults_") as tmp:
        root = write_faulty_session(src, Path(tmp) / "faulty", FAULTS)
        session = load_session(root)
        inp = SessionInput(session, cal, calibration_path=args.calibration)
        meshes, _ = collect_models([inp])
        t0, c0 = time.perf_counter(), time.process_time()
        options = AnnotateOptions(progress=False, qa_misaligned_px=args.misaligned_px)
        plan = plan_session(0, inp, 1, options, meshes, direct_raw=False)
        plan_s, plan_cpu = time.perf_counter() - t0, time.process_time() - c0
        t0 = time.perf_counter()
        qa_cpu = run_qa([inp], plan.jobs, options)
        qa_s = time.perf_counter() - t0
    rows = []
    counts: dict = defaultdict(lambda: [0, 0])           # (cause, faulty?) -> [instances, caught]
    glitch_instants = glitch_caught = 0
    flip = next(f for f in FAULTS if f.kind == "flip")
    for job in plan.jobs:
        row = truth[job.record.path]
        cm = plan.models[job.record.camera]
        tc = truth_cal[job.record.camera]
        dropped = {d["object"]: d["reason"] for d in job.drops}
        for o in session.objects:
            T_true = tc.T_cam_mocap @ np.asarray(row["T_mocap_obj"][o.name])
            v = meshes[o.obj_id].vertices_mm
            if (transform_points(T_true, v)[:, 2] <= 1.0).any():
                continue
            uv, _ = tc.camera.project(transform_points(T_true, v))
            inside = ((uv >= 0) & (uv < [tc.camera.width, tc.camera.height])).all(1)
            if not inside.any():
                continue                                  # the photo does not show it: no instance
            why = dropped.get(o.name)
            if why is not None and "mocap glitch" not in why:
                continue                                  # dropped for another reason (no pose, outside)
            entry = job.qa.get(o.name, {})
            caught = why is not None or bool(entry.get("flags"))
            if why is not None:
                err = np.inf
            else:
                err = projected_error_px(cm.raw, job.poses[o.name], tc.camera, T_true, v)
            cause = _cause(o.body, job.record.camera, job.t_mocap_s)
            rows.append({"image": job.record.path, "object": o.name, "cause": cause, "err_px": err,
                         "glitch": why is not None, **entry})
            c = counts[(cause, bool(err >= ERROR_PX))]
            c[0] += 1
            c[1] += int(caught)
            if o.body == flip.target and _touches(flip, job.t_mocap_s):   # the annotation's instant
                glitch_instants += 1
                glitch_caught += int(caught)
    print(f"faulty copy of {src}: {len(plan.jobs)} images planned in {plan_s:.1f} s wall, {plan_cpu:.1f} s CPU; "
          f"QA {qa_s:.1f} s wall, {qa_cpu:.1f} s CPU")
    if args.rows:
        Path(args.rows).write_text("\n".join(json.dumps(r, default=str) for r in rows) + "\n")
    print(f"{'fault':<14}{'instances':>10}{'>= 2 px':>9}{'caught':>8}{'< 2 px':>8}{'caught':>8}")
    faulty_n = faulty_c = clean_n = clean_c = 0
    for cause in ["", *[f.kind for f in FAULTS]]:
        bad, good = counts[(cause, True)], counts[(cause, False)]
        faulty_n, faulty_c = faulty_n + bad[0], faulty_c + bad[1]
        clean_n, clean_c = clean_n + good[0], clean_c + good[1]
        print(f"{cause or 'none':<14}{bad[0] + good[0]:>10}{bad[0]:>9}{bad[1]:>8}{good[0]:>8}{good[1]:>8}")
    res = {"instances_ge_2px": faulty_n, "caught_ge_2px": faulty_c,
           "caught_ge_2px_pct": round(100.0 * faulty_c / max(faulty_n, 1), 1),
           "clean": clean_n, "clean_flagged_pct": round(100.0 * clean_c / max(clean_n, 1), 2),
           "glitch_instants": glitch_instants, "glitch_instants_caught": glitch_caught,
           "qa_cpu_s": round(qa_cpu, 1), "qa_wall_s": round(qa_s, 1)}
    print(f"goal >= 95 % of the >= 2 px instances caught: {res['caught_ge_2px_pct']} % "
          f"({faulty_c} of {faulty_n}: mocap-glitch drops and QA flags)")
    print(f"goal <= 2 % of the clean instances flagged: {res['clean_flagged_pct']} % ({clean_c} of {clean_n})")
    print(f"goal every glitch instant dropped or flagged: {glitch_caught} of {glitch_instants}")
    print(json.dumps(res, sort_keys=True))
    return 0


if __name__ == "__main__":
    import _results

    sys.exit(_results.run(main, section=results_section))
