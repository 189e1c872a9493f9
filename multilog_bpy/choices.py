"""Option choices shared by the CLI (argparse, ``multilog_bpy/commands/``) and the add-on's properties.

Each :class:`Choices` is defined once here: its values (argparse ``choices``, the core's validation), its
default and, for the add-on's ``EnumProperty``, a label and a description per value. No bpy here.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Choices:
    """One option's allowed values: ``items`` are ``(value, label, description)``; ``default`` is a value."""

    name: str
    items: tuple[tuple[str, str, str], ...]
    default: str

    @property
    def values(self) -> tuple[str, ...]:
        return tuple(v for v, _, _ in self.items)

    def help(self) -> str:
        """``value: description`` for each value (argparse help), the default marked."""
        return "; ".join(f"{v}: {d}" + (" (default)" if v == self.default else "") for v, _, d in self.items)


LAYOUT = Choices("layout", (
    ("snap", "Snap", "one scene per snap (simultaneous capture), im_id = camera index, the paper's"),
    ("camera", "Camera", "one scene per camera, im_id = frame index"),
    ("multisensor", "Multi-sensor", "one scene per session, im_id = snap, one sensor per camera "
     "(rgb_<cam>/, scene_gt_<cam>.json; BOP's IPD / XYZ-IBD)")), "snap")
DEPTH = Choices("depth", (
    ("real", "Real", "the renderer's Z pass"),
    ("mock", "Mock", "visible masks at a fixed distance, the paper's"),
    ("none", "None", "no depth images")), "real")
IMAGE_MODEL = Choices("image_model", (
    ("undistorted", "Undistorted", "undistort the photos"),
    ("raw", "Raw", "keep the photos, warp the masks onto them")), "undistorted")
RGB_FORMAT = Choices("rgb_format", (
    ("auto", "Auto", "JPEG sources stay JPEG, others PNG"),
    ("png", "PNG", "PNG"),
    ("jpg", "JPEG", "JPEG")), "auto")
RENDERER = Choices("renderer", (
    ("blender", "Blender", "Cycles ID/Z passes"),
    ("numpy", "numpy", "the CPU rasteriser (no bpy)")), "blender")
ENGINE = Choices("engine", (
    ("local", "Local", "this machine: the render processes of --render-workers"),
    ("ray", "Ray", "a Ray cluster (--ray-address; pip install 'multilog-bpy[ray]'); the same dataset bytes")),
    "local")
PIXEL_CONVENTION = Choices("pixel_convention", (
    ("opencv", "OpenCV", "masks and depth sample pixel i at x = i in cam_K (the true projection)"),
    ("toolkit", "bop_toolkit", "masks and depth sample pixel i at x = i + 0.5, as bop_toolkit's GL renderer "
     "draws them (half a pixel up-left of the projection; undistorted images only)")), "opencv")
OCCLUDERS = Choices("occluders", (
    ("detect", "Detect", "remove from mask_visib the pixels the photo shows hidden by something untracked "
     "(people, vehicles; the instance is flagged untracked_occluder)"),
    ("ignore", "Ignore", "visible masks as the tracked objects alone give them")), "detect")
TUNE_METHOD = Choices("tune_method", (
    ("contour", "Contour", "Gauss-Newton on contour-to-edge distances: masks or photos, fast"),
    ("optimize", "Optimize", "continuous coarse-to-fine search of the masks' IoU"),
    ("grid", "Grid", "the paper's grid search of the masks' IoU")), "contour")
TUNE_EVIDENCE = Choices("tune_evidence", (
    ("auto", "Auto", "the hand masks where the camera has masks/, its photos otherwise"),
    ("masks", "Masks", "the hand-drawn masks (masks/<camera>/)"),
    ("photos", "Photos", "the recording's own frames: edges against a background model, no hand work"),
    ("both", "Both", "masks and photos together")), "auto")
