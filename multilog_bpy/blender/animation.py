"""Keyframed mocap poses (Blender 5.0 layered actions) and the scene-frame <-> ``t_mocap_s`` mapping.

Frame mapping (stored on the scene as custom properties ``multilog_t0_mocap_s`` and ``multilog_rate_hz``)::

    frame = FRAME_START + (t_mocap_s - t0_mocap_s) * rate_hz        t_mocap_s = t0 + (frame - FRAME_START) / rate

``t0_mocap_s`` is the first mocap sample of the session, ``rate_hz`` the mocap rate; the scene's
``fps / fps_base`` equals ``rate_hz`` so that playback runs in real time. Samples of a uniformly sampled
export land on integer frames; others on sub-frames (Blender keys fractional frames fine).

The F-curves (LINEAR between the mocap samples, quaternions sign-aligned) are for viewing and scrubbing only:
annotations always use ``Trajectory.sample`` at each image's exact instant (``dataset.annotate``).
Invalid (lost-tracking) samples get no key; the object's ``hide_viewport``/``hide_render`` are keyed True
while tracking is lost (CONSTANT), so a lost object disappears instead of gliding.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..transforms import quat_wxyz_from_T
from .units import MM_PER_M

FRAME_START = 1


def frame_from_t_mocap(t_mocap_s, t0_mocap_s: float, rate_hz: float):
    """Scene frame (float) of ``t_mocap_s`` (scalar or array, s)."""
    return FRAME_START + (np.asarray(t_mocap_s, dtype=np.float64) - t0_mocap_s) * rate_hz


def t_mocap_from_frame(frame, t0_mocap_s: float, rate_hz: float):
    """``t_mocap_s`` (s) of scene frame ``frame`` (scalar or array, may be fractional)."""
    return t0_mocap_s + (np.asarray(frame, dtype=np.float64) - FRAME_START) / rate_hz


def fps_for_rate(rate_hz: float) -> tuple[int, float]:
    """(fps, fps_base) with ``fps / fps_base == rate_hz`` (fps an integer >= 1)."""
    fps = max(1, int(round(rate_hz)))
    return fps, fps / rate_hz


def set_scene_timing(scene: bpy.types.Scene, t0_mocap_s: float, rate_hz: float, t_end_mocap_s: float) -> None:
    """Scene fps = mocap rate, frame range covering ``[t0, t_end]``, mapping stored as custom props."""
    fps, base = fps_for_rate(rate_hz)
    scene.render.fps = fps
    scene.render.fps_base = base
    scene.frame_start = FRAME_START
    scene.frame_end = max(FRAME_START, int(np.ceil(frame_from_t_mocap(t_end_mocap_s, t0_mocap_s, rate_hz) - 1e-6)))
    scene["multilog_t0_mocap_s"] = float(t0_mocap_s)
    scene["multilog_rate_hz"] = float(rate_hz)
    scene["multilog_frame_mapping"] = "t_mocap_s = multilog_t0_mocap_s + (frame - 1) / multilog_rate_hz"


def _channelbag(id_block, name: str):
    """A new layered action for ``id_block`` with one keyframe strip; returns its channelbag."""
    action = bpy.data.actions.new(name)
    slot = action.slots.new(id_type=id_block.id_type if hasattr(id_block, "id_type") else "OBJECT",
                            name=id_block.name)
    layer = action.layers.new("mocap")
    strip = layer.strips.new(type="KEYFRAME")
    ad = id_block.animation_data or id_block.animation_data_create()
    ad.action = action
    ad.action_slot = slot
    return strip.channelbag(slot, ensure=True)


def _fcurve(bag, data_path: str, index: int, frames: np.ndarray, values: np.ndarray, interpolation: str,
            group: str):
    fc = bag.fcurves.new(data_path, index=index)
    try:
        fc.group = bag.groups.get(group) or bag.groups.new(group)
    except (AttributeError, TypeError):  # pragma: no cover - grouping is cosmetic
        pass
    n = len(frames)
    fc.keyframe_points.add(n)
    co = np.empty(2 * n, dtype=np.float32)
    co[0::2] = frames
    co[1::2] = values
    fc.keyframe_points.foreach_set("co", co)
    enum = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items
    fc.keyframe_points.foreach_set("interpolation", np.full(n, enum[interpolation].value, dtype=np.int32))
    fc.update()
    return fc


def keyframe_trajectory(obj: bpy.types.Object, t_mocap_s: np.ndarray, T_world_obj_mm: np.ndarray,
                        valid: np.ndarray, t0_mocap_s: float, rate_hz: float) -> int:
    """Key ``obj``'s pose at every valid sample.

    Args:
        obj: the Blender object (its rotation mode becomes QUATERNION).
        t_mocap_s: (N,) float64 s.
        T_world_obj_mm: (N, 4, 4) float64 mm, the object's model frame in the world (mocap) frame.
        valid: (N,) bool.
    Returns:
        the number of keyed samples.
    """
    t = np.asarray(t_mocap_s, dtype=np.float64)
    v = np.asarray(valid, dtype=bool)
    obj.rotation_mode = "QUATERNION"
    bag = _channelbag(obj, f"{obj.name}_mocap")
    if not v.any():
        return 0
    frames = frame_from_t_mocap(t[v], t0_mocap_s, rate_hz)
    T = np.asarray(T_world_obj_mm, dtype=np.float64)[v]
    loc_m = T[:, :3, 3] / MM_PER_M
    q = quat_wxyz_from_T(T)
    # sign continuity, so that the F-curves interpolate the short way
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    for k in range(3):
        _fcurve(bag, "location", k, frames, loc_m[:, k], "LINEAR", "Object Transforms")
    for k in range(4):
        _fcurve(bag, "rotation_quaternion", k, frames, q[:, k], "LINEAR", "Object Transforms")
    if not v.all():
        # visibility: hidden from the first invalid sample of each lost stretch to the next valid one
        all_frames = frame_from_t_mocap(t, t0_mocap_s, rate_hz)
        change = np.flatnonzero(np.diff(v.astype(np.int8)) != 0) + 1
        idx = np.concatenate([[0], change])
        hidden = (~v[idx]).astype(np.float32)
        for path in ("hide_viewport", "hide_render"):
            _fcurve(bag, path, 0, all_frames[idx], hidden, "CONSTANT", "Visibility")
    return int(v.sum())


def key_constant_alpha_windows(camera_data: bpy.types.Camera, bg_index: int, frame_on: float,
                               frame_off: float | None) -> None:
    """Show background image ``bg_index`` of ``camera_data`` from ``frame_on`` until ``frame_off``
    (alpha 1, else 0; CONSTANT interpolation) by keying ``background_images[i].alpha``."""
    ad = camera_data.animation_data
    if ad is None or ad.action is None:
        bag = _channelbag(camera_data, f"{camera_data.name}_backgrounds")
    else:
        bag = ad.action.layers[0].strips[0].channelbag(ad.action_slot, ensure=True)
    frames = [frame_on - 0.5, frame_on] + ([] if frame_off is None else [frame_off])
    values = [0.0, 1.0] + ([] if frame_off is None else [0.0])
    _fcurve(bag, f"background_images[{bg_index}].alpha", 0, np.array(frames), np.array(values), "CONSTANT",
            "Backgrounds")
