"""Orchestration of ``multilog annotate``: sessions + calibrations -> a BOP/COCO dataset folder.

The core decides everything except the pixels: which images, at which instant (the image's own, by
the clock model ``mocap.sync.records_t_mocap_s``: offset, drift, or a hardware-triggered image's mocap
frame), the relative poses
``T_cam_obj = inv(T_mocap_cam) @ T_mocap_marker(t) @ T_marker_model``, the layout (scene and image ids),
the filters and their reasons, provenance and statistics. The pixels come from a
:class:`~multilog_bpy.dataset.types.RenderBackend` (``render_many(jobs)`` yields ``(key, ImageRender)`` in
job order, lazily; it is called from the calling thread only, as Blender is single-threaded).

Each job's camera is the pinhole output model (``image_model = 'undistorted'``). With
``image_model = 'raw'`` it is the raw camera (with distortion) when the backend ``accepts_distorted`` (the
Blender renderer warps exactly itself), else a pinhole covering the whole raw image whose masks and depth
the core warps onto the raw image (nearest neighbour; the amodal count and box of a truncated object are
then approximate). The backend's ``name`` enters the dataset's fingerprint (so that a folder is not resumed
with another renderer). Decoding, undistorting, encoding and writing run on a small thread pool with a
bounded number of images in flight.

Resumable and exact: every finished image leaves a record ``DATASET/.multilog/records/<scene>/<im>.json``
written after its files; a rerun skips images whose record and files exist, and the scene JSON files,
statistics and reports are rebuilt from the records, written only when their bytes change. The
annotation time of an image is measured once and kept in its record, so reruns reproduce it.

Modules: :mod:`.options` (what is asked and answered), :mod:`.planning` (images, poses, ids, drops
before rendering), :mod:`.resume` (fingerprint, records), :mod:`.writing` (one image's files and record),
:mod:`.assembly` (scene files, COCO, reports, statistics), :mod:`.run` (``annotate`` itself),
:mod:`.ray_engine` (``annotate_ray``: the same dataset on a Ray cluster, ``docs/scale-out.md``; imports ray
lazily).
"""

from .options import (
                      DATASET_FORMAT,
                      DEPTH_MODES,
                      IMAGE_MODELS,
                      LAYOUTS,
                      RECORD_VERSION,
                      RGB_FORMATS,
                      AnnotateOptions,
                      AnnotateResult,
                      Progress,
                      SessionInput,
)
from .planning import annotation_objects, session_inputs
from .run import annotate

__all__ = ["DATASET_FORMAT", "DEPTH_MODES", "IMAGE_MODELS", "LAYOUTS", "RECORD_VERSION", "RGB_FORMATS",
           "AnnotateOptions", "AnnotateResult", "Progress", "SessionInput", "annotate", "annotation_objects",
           "session_inputs"]
