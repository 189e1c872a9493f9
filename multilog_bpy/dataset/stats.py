"""Dataset statistics: ``stats.json`` and ``stats.md`` (the paper's Table 1, per scenario = session).

Computed from the per-image records, so a rerun reproduces them exactly (annotation times are measured
once, when an image is made, and kept in its record).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from ..fileio import dumps_json
from .bop import write_text_if_changed


def compute_stats(records: list[dict], session_names: list[str], obj_classes: dict[int, str]) -> dict:
    """Per session and in total: frames (images written), instances, annotation time (s and min, over
    every image considered), instances per class and per camera, frames per camera, and where the records
    hold QA scores (issue 14) ``qa``: instances scored and flagged, flags by kind, flagged per camera."""

    def block(recs):
        kept = [r for r in recs if r["kept"]]
        per_class = Counter()
        per_cam_inst = Counter()
        per_cam_frames = Counter(r["camera"] for r in kept)
        for r in kept:
            for g in r["gt"]:
                per_class[obj_classes.get(g["obj_id"], str(g["obj_id"]))] += 1
            per_cam_inst[r["camera"]] += len(r["gt"])
        t = sum(r["annotation_time_s"] for r in recs)
        qa = [(r["camera"], e) for r in kept for e in r.get("qa", [])]
        qa_block = {"instances_scored": sum(1 for _, e in qa if e.get("edge_px") is not None),
                    "instances_flagged": sum(1 for _, e in qa if e.get("flags")),
                    "flags": dict(sorted(Counter(f for _, e in qa for f in e.get("flags", [])).items())),
                    "flagged_per_camera": dict(sorted(Counter(c for c, e in qa if e.get("flags")).items()))}
        return {"frames": len(kept), "instances": sum(len(r["gt"]) for r in kept),
                **({"qa": qa_block} if any("qa" in r for r in kept) else {}),
                "scenes": len({r["scene_id"] for r in kept}),
                "annotation_time_s": round(t, 3), "annotation_time_min": round(t / 60.0, 3),
                "instances_per_class": dict(sorted(per_class.items())),
                "per_camera": {c: {"frames": per_cam_frames[c], "instances": per_cam_inst[c]}
                               for c in sorted(set(per_cam_frames) | set(per_cam_inst))}}

    return {"sessions": {s: block([r for r in records if r["session"] == s]) for s in session_names},
            "total": block(records), "session_order": list(session_names)}


def stats_markdown(stats: dict) -> str:
    """Markdown tables: Table 1 (per scenario), instances per class, per camera."""
    names = stats["session_order"]
    cols = names + (["total"] if len(names) > 1 else [])
    get = lambda c: stats["total"] if c == "total" else stats["sessions"][c]  # noqa: E731
    lines = ["# Dataset statistics", "", "| Sequence | " + " | ".join(cols) + " |",
             "|---:|" + "---:|" * len(cols)]
    for label, key, fmt in (("Number of instances", "instances", "{:,}"), ("Number of frames", "frames", "{:,}"),
                            ("Annotation time [min]", "annotation_time_min", "{:.1f}")):
        lines.append(f"| {label} | " + " | ".join(fmt.format(get(c)[key]) for c in cols) + " |")
    classes = sorted({k for c in cols for k in get(c)["instances_per_class"]})
    lines += ["", "## Instances per class", "", "| Class | " + " | ".join(cols) + " |",
              "|---|" + "---:|" * len(cols)]
    for k in classes:
        lines.append(f"| {k} | " + " | ".join(str(get(c)["instances_per_class"].get(k, 0)) for c in cols) + " |")
    if any("qa" in get(c) for c in cols):
        lines += ["", "## QA (scene_qa.json)", "", "| | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
        for label, key in (("Instances scored", "instances_scored"), ("Instances flagged", "instances_flagged")):
            lines.append(f"| {label} | " + " | ".join(str(get(c).get("qa", {}).get(key, 0)) for c in cols) + " |")
        for flag in sorted({f for c in cols for f in get(c).get("qa", {}).get("flags", {})}):
            lines.append(f"| {flag} | " + " | ".join(str(get(c).get("qa", {}).get("flags", {}).get(flag, 0))
                                                    for c in cols) + " |")
    lines += ["", "## Per camera", "", "| Session | Camera | Frames | Instances |", "|---|---|---:|---:|"]
    for s in names:
        for cam, v in stats["sessions"][s]["per_camera"].items():
            lines.append(f"| {s} | {cam} | {v['frames']} | {v['instances']} |")
    return "\n".join(lines) + "\n"


def write_stats(out_dir: Path, stats: dict) -> None:
    write_text_if_changed(Path(out_dir) / "stats.json", dumps_json(stats))
    write_text_if_changed(Path(out_dir) / "stats.md", stats_markdown(stats))
