"""The synthetic studio: a faithful recording (session folder + truth/) generated from a studio TOML.

Pure core (numpy / OpenCV): spec parsing (:mod:`.spec`), procedural meshes (:mod:`.meshes`), the camera rig
(:mod:`.rig`), motion and mocap (:mod:`.motion`), board photographs and the sensor model (:mod:`.board`),
hand-drawn masks (:mod:`.masks`), a distortion-aware rasteriser (:mod:`.raster`), the renderer's input
(:mod:`.scene`) and the writer (:mod:`.studio`). The Cycles renderer lives in
``multilog_bpy.blender.synth_render`` and is injected into :func:`generate`. See docs/synth.md.
"""

from .spec import StudioSpec, load_studio
from .studio import SynthResult, generate

__all__ = ["StudioSpec", "load_studio", "generate", "SynthResult"]
