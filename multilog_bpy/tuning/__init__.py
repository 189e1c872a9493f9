"""Camera tuning against hand-drawn masks: a fast CPU silhouette rasteriser (:mod:`.silhouette`), the IoU
objective of one camera (:mod:`.objective`), grid and continuous searches (:mod:`.search`) and the session
glue (:mod:`.tune`). See docs/tuning.md. Pure numpy/OpenCV: no bpy.
"""

from .objective import CameraObjective, MaskObservation, TrackedObject, read_mask, split_holdout
from .search import SearchResult, apply_correction, camera_change, correction_T, grid_search, optimize
from .silhouette import Projector, SilhouetteMesh, prepare_mesh, rasterize_triangles, render_silhouette
from .tune import CameraTuningReport, TuningReport, build_camera_objective, tune_camera, tune_session

__all__ = ["CameraObjective", "MaskObservation", "TrackedObject", "read_mask", "split_holdout",
           "SearchResult", "apply_correction", "camera_change", "correction_T", "grid_search", "optimize",
           "Projector", "SilhouetteMesh", "prepare_mesh", "rasterize_triangles", "render_silhouette",
           "CameraTuningReport", "TuningReport", "build_camera_objective", "tune_camera", "tune_session"]
