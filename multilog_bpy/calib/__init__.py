"""Camera calibration: board detection, intrinsics (Zhang), localization in the mocap frame.

Modules:
    board       checkerboard detection, corner orderings (the 180-degree ambiguity), coverage
    intrinsics  Zhang calibration with outlier-view rejection, the intrinsics JSON
    localize    plain-data board views, the paper's one-PnP-per-camera solve, ordering by mocap consistency
    joint       joint robust least squares over all cameras and the board offset, with uncertainties
    evaluate    comparison of a calibration with the synthetic truth
    session     glue: ``calibrate_session(session, method=...)``

Everything here is pure numpy / scipy / OpenCV (no bpy). Lengths are mm, pixels follow OpenCV.
"""
