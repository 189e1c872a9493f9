"""Image evidence from the recording itself, no hand work (no bpy): a camera's background model
(:mod:`.background`), edges as sub-pixel points with a nearest-point lookup (:mod:`.edges`), a mesh's
occluding contour as 3D points (:mod:`.contours`) and scores of a silhouette against a photo
(:mod:`.scores`). See docs/evidence.md.
"""

from .background import BackgroundModel, build_background, difference, foreground
from .contours import ContourMesh, outline_band, visible_on_outline
from .edges import EdgeMap, boundary_points, edge_map, image_edges, mask_edges, to_grey
from .scores import (
    ChamferScore,
    ForegroundAgreement,
    cauchy_cost,
    chamfer,
    contour_of,
    foreground_agreement,
    robust_weights,
    signed_residuals,
)

__all__ = ["BackgroundModel", "build_background", "difference", "foreground",
           "ContourMesh", "outline_band", "visible_on_outline",
           "EdgeMap", "boundary_points", "edge_map", "image_edges", "mask_edges", "to_grey",
           "ChamferScore", "ForegroundAgreement", "cauchy_cost", "chamfer", "contour_of", "foreground_agreement",
           "robust_weights", "signed_residuals"]
