"""What ``annotate`` is asked for and what it answers: options, inputs, result, progress."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from ...calibration import Calibration
from ...choices import DEPTH, IMAGE_MODEL, LAYOUT, OCCLUDERS, PIXEL_CONVENTION, RGB_FORMAT
from ...errors import InputError
from ...session import Session

DATASET_FORMAT = "multilog-dataset/1"
RECORD_VERSION = 2
LAYOUTS = LAYOUT.values
DEPTH_MODES = DEPTH.values
IMAGE_MODELS = IMAGE_MODEL.values
RGB_FORMATS = RGB_FORMAT.values
GLITCH_KEYS = ("max_speed_mm_s", "max_angular_rate_deg_s", "max_accel_mm_s2", "max_glitch_s")


@dataclass(frozen=True)
class AnnotateOptions:
    """What ``annotate`` makes. Everything but ``workers``, ``qa_workers``, ``max_pending`` and ``progress`` is
    part of the dataset's fingerprint: a rerun with other values into the same folder is refused.

    Attributes:
        layout: 'snap' (one scene per snap, im_id = camera index in the rig), 'camera' (one scene per
            camera, im_id = frame index in time order) or 'multisensor' (one scene per session, im_id = snap
            index, one BOP sensor per camera: ``rgb_<cam>/``, ``scene_gt_<cam>.json``, ...).
        depth: 'real' (the renderer's Z pass), 'mock' (the paper's: the union of visible masks at
            ``mock_depth_mm``) or 'none' (no depth images; px_count_valid = 0).
        image_model: 'undistorted' (images resampled to the pinhole ``Camera.pinhole(alpha)``) or 'raw'
            (the photos as taken; masks warped onto them; ``scene_camera`` holds the BOP24 ``cam_model``
            block, the raw K and its OpenCV distortion, instead of ``cam_K``).
        alpha: ``Camera.pinhole`` alpha of the undistorted model (0: no black border).
        pixel_convention: 'opencv' (masks, depth and boxes sample pixel i at x = i in ``cam_K``: the true
            projection) or 'toolkit' (at x = i + 0.5, as bop_toolkit's GL renderer draws them, for mixing
            with toolkit-rendered BOP data; ``cam_K`` is unchanged, so the annotations sit half a pixel up
            and left of the projection; undistorted images only). ``docs/dataset-format.md``.
        split: BOP split folder name.
        depth_scale: mm per depth unit (BOP ``depth_scale``); 1.0 stores up to 65.5 m.
        mock_depth_mm: the fixed distance of mock depth.
        min_px_visib: instances with fewer visible pixels are dropped (after the outside-image filter, and again
            after the untracked occluders' pixels are removed).
        keep_empty: keep images left without any instance (else dropped, with their reason).
        rgb_format: 'auto' (JPEG sources stay JPEG, others PNG), 'png' or 'jpg'.
        jpeg_quality: quality of re-encoded JPEGs.
        snap_tolerance_s: passed to ``group_snaps`` (None: its default).
        max_gap_s: longest mocap gap to interpolate across (None: the session's ``mocap.max_gap_s``).
        max_speed_mm_s, max_angular_rate_deg_s, max_accel_mm_s2, max_glitch_s: the mocap glitch limits
            (``mocap.glitches``; None: the session's ``mocap.*`` keys); an instance at a glitch instant is
            dropped before rendering with the glitch as its reason.
        qa: score every planned instance against its photo (``dataset.qa``; ``scene_qa.json``).
        qa_drop: drop the instances the QA flags (before rendering; reasons in report.json).
        qa_misaligned_px, qa_pose_jump_px: the QA's ``misaligned`` and ``pose_jump`` limits (px).
        dataset_name: COCO supercategory / description.
        occluders: 'detect' (pixels of a visible mask that the photo shows hidden by something untracked
            are removed, the instance flagged; :mod:`multilog_bpy.dataset.occluders`) or 'ignore'.
        workers: writer threads. max_pending: images in flight (bounded queue). progress: tqdm bar.
        qa_workers: processes the QA's camera passes run in (0, the default: one per CPU of this process, at
            most 8; the same scores for any number); more than one only in a process without bpy loaded,
            not connected to Ray and running no other Python thread (``qa_pass.qa_processes``; in
            ``annotate``'s command with render workers, not with ``--render-workers 1``, which renders with
            Blender in that process).
    """

    layout: str = LAYOUT.default
    depth: str = DEPTH.default
    image_model: str = IMAGE_MODEL.default
    alpha: float = 0.0
    pixel_convention: str = PIXEL_CONVENTION.default
    split: str = "train"
    depth_scale: float = 1.0
    mock_depth_mm: float = 1000.0
    min_px_visib: int = 1
    keep_empty: bool = False
    rgb_format: str = RGB_FORMAT.default
    jpeg_quality: int = 95
    snap_tolerance_s: float | None = None
    max_gap_s: float | None = None
    max_speed_mm_s: float | None = None
    max_angular_rate_deg_s: float | None = None
    max_accel_mm_s2: float | None = None
    max_glitch_s: float | None = None
    qa: bool = True
    qa_drop: bool = False
    qa_misaligned_px: float = 2.0
    qa_pose_jump_px: float = 2.0
    dataset_name: str = "multilog"
    occluders: str = OCCLUDERS.default
    workers: int = 2
    qa_workers: int = 0
    max_pending: int = 6
    progress: bool = True

    def __post_init__(self):
        for choices in (LAYOUT, DEPTH, IMAGE_MODEL, RGB_FORMAT, PIXEL_CONVENTION, OCCLUDERS):
            value = getattr(self, choices.name)
            if value not in choices.values:
                raise InputError(f"option {choices.name}={value!r} is not one of {', '.join(choices.values)}")
        if self.pixel_convention == "toolkit" and self.image_model != "undistorted":
            raise InputError("pixel_convention='toolkit' needs image_model='undistorted' (bop_toolkit renders "
                             "pinhole cameras only)")
        if not self.depth_scale > 0 or not self.mock_depth_mm > 0:
            raise InputError("depth_scale and mock_depth_mm must be > 0")
        for key in GLITCH_KEYS:
            value = getattr(self, key)
            if value is not None and not value > 0:
                raise InputError(f"option {key}={value!r} must be > 0 (inf switches the test off)")
        if not self.qa_misaligned_px > 0 or not self.qa_pose_jump_px > 0:
            raise InputError("qa_misaligned_px and qa_pose_jump_px must be > 0")
        if self.qa_drop and not self.qa:
            raise InputError("qa_drop needs qa (drop what the QA flags)")
        if self.workers < 1 or self.max_pending < 1:
            raise InputError("workers and max_pending must be >= 1")
        if self.qa_workers < 0:
            raise InputError("qa_workers must be >= 0 (0: one per CPU)")
        problem = split_problem(self.split)
        if problem:
            raise InputError(f"option split={self.split!r} {problem}")

    def glitch_overrides(self) -> dict:
        """The glitch limits given here (``GlitchLimits.of_session(session, **overrides)``)."""
        return {k: getattr(self, k) for k in GLITCH_KEYS}

    def fingerprint_dict(self) -> dict:
        d = asdict(self)
        for k in ("workers", "qa_workers", "max_pending", "progress"):
            d.pop(k)
        for k in GLITCH_KEYS:                      # inf (a test switched off) is no JSON number
            if d[k] is not None and not math.isfinite(d[k]):
                d[k] = str(d[k])
        return d


RESERVED_TOP_LEVEL = ("models", "models_eval", "calibration")
"""Folders annotate writes beside the split folder: a split of that name would be written over them."""


def split_problem(split: object) -> str | None:
    """Why ``split`` cannot name the BOP split folder (a single non-empty path segment, not hidden, not one
    of :data:`RESERVED_TOP_LEVEL`), or None when it can. A split of ``""``, ``"."`` or ``"../x"`` would make
    ``--overwrite`` delete the dataset folder itself or a folder outside it."""
    if not isinstance(split, str) or not split:
        return "must be a non-empty folder name"
    if "/" in split or "\\" in split or split != split.strip() or "\x00" in split:
        return "must be one folder name (no '/', '\\', surrounding spaces)"
    if split.startswith("."):
        return "must not start with '.' (hidden folders, '.', '..' and .multilog are not splits)"
    if split in RESERVED_TOP_LEVEL:
        return f"names a folder annotate writes itself ({', '.join(RESERVED_TOP_LEVEL)})"
    return None


@dataclass(frozen=True, eq=False)
class SessionInput:
    """One session to annotate: the session, its calibration, and optionally its trajectories (body ->
    ``Trajectory``; None = ``mocap.load_session_trajectories(session)``)."""

    session: Session
    calibration: Calibration
    trajectories: dict | None = None
    calibration_path: str | None = None


@dataclass(frozen=True)
class AnnotateResult:
    """What happened: the dataset folder, counts, and how many images were rendered in this run."""

    out_dir: Path
    images_written: int
    images_dropped: int
    instances: int
    instances_dropped: int
    rendered_now: int
    skipped_done: int
    scenes: int


@dataclass(frozen=True)
class Progress:
    """A progress report: ``done`` of ``total`` images finished (written, dropped or found done)."""

    done: int
    total: int
    stage: str = "annotate"

    def to_dict(self) -> dict:
        return {"stage": self.stage, "done": self.done, "total": self.total}


ProgressFn = Callable[[Progress], None]
"""Called from the annotating thread after each finished image (and once at the start)."""
