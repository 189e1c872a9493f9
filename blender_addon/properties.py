"""The add-on's settings, stored on the scene (``scene.multilog``) so that a saved .blend keeps them."""

import bpy
from bpy.props import (
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from multilog_bpy.choices import IMAGE_MODEL, LAYOUT, TUNE_EVIDENCE, TUNE_METHOD, Choices


def _enum(choices: Choices, name: str):
    """An EnumProperty of ``choices`` (values, labels, descriptions and default from multilog_bpy.choices)."""
    return EnumProperty(name=name, items=[(v, label, d[:1].upper() + d[1:]) for v, label, d in choices.items],
                        default=choices.default)


class MULTILOG_PG_camera(bpy.types.PropertyGroup):
    """One session camera in the panel's list."""

    name: StringProperty(name="Camera")
    iou: FloatProperty(name="IoU", default=-1.0, description="Mean IoU of its hand masks (-1: not computed)")
    n_masks: IntProperty(name="Masks", default=0)
    contour_px: FloatProperty(name="Contour px", default=-1.0,
                              description="Robust RMS contour-to-edge distance of its evidence (px; -1: not computed)")
    evidence: StringProperty(name="Evidence", default="", description="The evidence the readout used")


class MULTILOG_PG_settings(bpy.types.PropertyGroup):
    session_path: StringProperty(name="Session", subtype="DIR_PATH",
                                 description="Session folder (with session.toml)")
    calibration_path: StringProperty(name="Calibration", subtype="FILE_PATH",
                                     description="calibration.json (multilog calibrate)")
    tuned_path: StringProperty(
        name="Save as", subtype="FILE_PATH",
        description="Where Save writes the tuned calibration (default: <calibration>_tuned.json)")
    dataset_path: StringProperty(name="Dataset", subtype="DIR_PATH", description="Output dataset folder")
    cameras: CollectionProperty(type=MULTILOG_PG_camera)
    camera_index: IntProperty(name="Camera", default=0)
    step_mm: FloatProperty(name="Step", default=5.0, min=0.01, soft_max=100.0, unit="NONE",
                           description="Translation step (mm, in the camera frame)")
    step_deg: FloatProperty(name="Step", default=0.05, min=0.001, soft_max=2.0,
                            description="Rotation step (degrees, about the camera axes)")
    step_ms: FloatProperty(name="Step", default=5.0, min=0.1, soft_max=100.0,
                           description="Clock offset step (milliseconds)")
    tune_method: _enum(TUNE_METHOD, "Method")
    tune_evidence: _enum(TUNE_EVIDENCE, "Evidence")
    image_model: _enum(IMAGE_MODEL, "Images")
    layout: _enum(LAYOUT, "Layout")
    status: StringProperty(name="Status", default="")
    progress: FloatProperty(name="Progress", default=0.0, min=0.0, max=100.0, subtype="PERCENTAGE")


_classes = (MULTILOG_PG_camera, MULTILOG_PG_settings)
_register, _unregister = bpy.utils.register_classes_factory(_classes)


def register():
    _register()
    bpy.types.Scene.multilog = PointerProperty(type=MULTILOG_PG_settings)


def unregister():
    del bpy.types.Scene.multilog
    _unregister()
