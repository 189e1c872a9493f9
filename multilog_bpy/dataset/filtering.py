"""What was dropped and why: ``DATASET/report.json``.

Drops are decided in :mod:`multilog_bpy.dataset.annotate`; each is a dict
``{"session", "camera", "image", "t_cam_s", "t_mocap_s", "object" (None for a whole image), "reason",
"scene_id", "im_id"}``. The reasons (the text starts with one of these):

* ``camera not in the calibration`` (image), ``in no snap`` (image), ``image file missing`` /
  ``image file unreadable`` / ``image is WxH, the calibration says ...`` (image);
* ``no mocap body ...``, ``no valid mocap pose: <why>`` (instance: lost tracking, gap, before start...);
* ``projection outside the image`` (instance; the paper's filter, also ``(behind the camera)``);
* ``N visible px < M`` (instance, below ``min_px_visib``; ``... after untracked occluders were removed`` when
  the occluder detection took the rest);
* ``no instance left`` (image, unless ``keep_empty``);
* ``mocap glitch of body ...`` (instance: a jump or flip beyond the session's limits; ``mocap.glitches``);
* ``qa <flags>: <why>`` (instance, with ``qa_drop``: flagged by the photo QA; ``dataset.qa``).
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

from ..fileio import dumps_json
from .bop import write_text_if_changed


def reason_key(reason: str) -> str:
    """The reason without its numbers, for counting: '12 visible px < 50' -> 'N visible px < M'."""
    if reason.startswith("no valid mocap pose"):
        detail = reason.split(":", 1)[1].strip() if ":" in reason else ""
        detail = re.sub(r"gap of .*", "gap", detail)
        return f"no valid mocap pose: {detail}" if detail else "no valid mocap pose"
    if "visible px <" in reason:
        return "N visible px < min_px_visib"
    if reason.startswith("image is "):
        return "image size differs from the calibration"
    if reason.startswith("no mocap body"):
        return "no mocap body"
    if reason.startswith("mocap glitch"):
        return "mocap glitch: " + ("flip" if ": flip" in reason else "jump")
    if reason.startswith("qa "):
        return reason.split(":", 1)[0]
    return reason


def _sort_key(d: dict):
    return (d["session"], d["camera"], d["t_cam_s"] is None, d["t_cam_s"] or 0.0,  # None: mocap_frame
            d["image"], d["object"] or "", d["reason"])


def summarize(records: list[dict], drops: list[dict]) -> dict:
    """Counts of images and instances written and dropped, by reason."""
    kept = [r for r in records if r["kept"]]
    img_drops = [d for d in drops if d["object"] is None]
    inst_drops = [d for d in drops if d["object"] is not None]
    return {"images_considered": len(records) + sum(1 for d in img_drops if d["scene_id"] is None),
            "images_written": len(kept), "images_dropped": len(img_drops),
            "instances_written": sum(len(r["gt"]) for r in kept), "instances_dropped": len(inst_drops),
            "image_drops_by_reason": dict(sorted(Counter(reason_key(d["reason"]) for d in img_drops).items())),
            "instance_drops_by_reason": dict(sorted(Counter(reason_key(d["reason"])
                                                            for d in inst_drops).items()))}


def write_report(out_dir: Path, records: list[dict], drops: list[dict], options) -> dict:
    """Write ``report.json``: ``{"summary": ..., "drops": [...], "options": ...}`` (deterministic)."""
    rep = {"summary": summarize(records, drops), "drops": sorted(drops, key=_sort_key),
           "options": options.fingerprint_dict()}
    write_text_if_changed(Path(out_dir) / "report.json", dumps_json(rep))
    return rep
