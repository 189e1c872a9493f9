"""The session as a Blender scene: calibrated cameras, tracked meshes with keyframed mocap poses, the board,
and the recording's photos as camera backgrounds (``multilog scene``).

- World = the mocap frame (Z-up, mm in the core, metres in Blender).
- One camera per calibrated session camera, named as in the session, with the pinhole K of the undistorted
  images (``Camera.pinhole(alpha)``) at ``T_mocap_cam``. Scene resolution follows the first camera; the
  camera object carries its own (``multilog_resolution``) for ``blender.camera.use_camera``.
- One mesh object per object instance (named as the instance, ``pass_index`` = 1 + its position in the
  session), keyed along ``T_mocap_marker @ T_marker_model``; the board as a checker plane keyed along
  ``T_mocap_marker @ T_marker_corner0`` (calibration's offset). Collections: Cameras, Objects, Board.
- Scene fps = mocap rate; frame <-> ``t_mocap_s`` as in ``animation.py`` (custom props on the scene).
- Background images: the photos of each camera (``kind``), undistorted to the camera's pinhole K and
  written as JPEG under ``background_dir``; each one is shown (alpha keyed, CONSTANT) from its own frame
  (the clock model, ``mocap.sync.records_t_mocap_s``) to the next photo's, so scrubbing the timeline shows
  objects over photos.
"""

from __future__ import annotations

import logging
from pathlib import Path

import bpy
import cv2
import numpy as np

from ..errors import InputError
from ..imageio import image_problem
from ..mesh import Mesh, read_ply
from ..mocap.sync import export_frame_times_s, records_t_mocap_s
from .animation import frame_from_t_mocap, key_constant_alpha_windows, keyframe_trajectory, set_scene_timing
from .camera import create_camera, use_camera
from .mesh import create_mesh_object
from .scene_reset import reset_scene

log = logging.getLogger(__name__)


def board_mesh(cols: int, rows: int, square_mm: float) -> Mesh:
    """A checkerboard in its corner0 frame (inner corners at (i s, j s, 0)), one square border around the
    inner corners: (cols + 1) x (rows + 1) squares, black/white vertex colours, facing -z (the camera side)."""
    verts, faces, colors = [], [], []
    for j in range(-1, rows):
        for i in range(-1, cols):
            x0, y0 = i * square_mm, j * square_mm
            base = len(verts)
            verts += [(x0, y0, 0.0), (x0 + square_mm, y0, 0.0), (x0 + square_mm, y0 + square_mm, 0.0),
                      (x0, y0 + square_mm, 0.0)]
            # counter-clockwise seen from -z: normal towards -z
            faces += [(base, base + 2, base + 1), (base, base + 3, base + 2)]
            c = 20 if (i + j) % 2 == 0 else 235
            colors += [(c, c, c)] * 4
    return Mesh(np.array(verts), np.array(faces), np.array(colors, dtype=np.uint8))


def _vertex_color_material(name: str) -> bpy.types.Material:
    mat = bpy.data.materials.new(name)
    tree = mat.node_tree
    if tree is None:  # pragma: no cover - older API
        mat.use_nodes = True
        tree = mat.node_tree
    bsdf = next((n for n in tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is None:
        bsdf = tree.nodes.new("ShaderNodeBsdfPrincipled")
        out = next(n for n in tree.nodes if n.type == "OUTPUT_MATERIAL")
        tree.links.new(bsdf.outputs[0], out.inputs["Surface"])
    attr = tree.nodes.new("ShaderNodeVertexColor")
    attr.layer_name = "Col"
    tree.links.new(attr.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def _collection(scene, name: str) -> bpy.types.Collection:
    coll = bpy.data.collections.new(name)
    scene.collection.children.link(coll)
    return coll


def _timing(trajectories: dict) -> tuple[float, float, float]:
    """(t0, t_end, rate_hz) over all trajectories.

    The rate is the mean sample rate ``(N - 1) / duration`` of the longest trajectory, snapped to the
    nearest integer when within 0.1 % of it (exports round their time stamps: 120 Hz at 6 decimals reads
    as 119.9998 Hz).
    """
    ts = [t.t_mocap_s for t in trajectories.values() if len(t)]
    if not ts:
        raise InputError("no mocap samples: cannot build a timeline")
    longest = max(ts, key=len)
    rate = (len(longest) - 1) / (longest[-1] - longest[0]) if len(longest) > 1 else 1.0
    if abs(rate - round(rate)) < 1e-3 * rate:
        rate = float(round(rate))
    return float(min(t[0] for t in ts)), float(max(t[-1] for t in ts)), float(rate)


def build_scene(session, calibration, trajectories: dict, *, alpha: float = 0.0, kind: str | None = "frames",
                background_dir: str | Path | None = None, max_backgrounds_per_camera: int = 500,
                reset: bool = True, progress: bool = True) -> bpy.types.Scene:
    """Build the Blender scene of a session (see the module docstring).

    Args:
        session: a loaded Session.
        calibration: its Calibration (intrinsics, ``T_mocap_cam``, clock offsets, board offset).
        trajectories: body -> Trajectory (``multilog_bpy.mocap.load_session_trajectories``).
        alpha: undistortion alpha of the pinhole cameras (``Camera.pinhole``).
        kind: the images used as backgrounds ('frames', 'board', None = all).
        background_dir: where the undistorted background JPEGs go; None = no background images.
        max_backgrounds_per_camera: more photos than this are thinned evenly (logged).
        reset: start from an empty factory scene.
    Returns:
        the scene.
    """
    from tqdm import tqdm

    scene = reset_scene() if reset else bpy.context.scene
    t0, t_end, rate = _timing(trajectories)
    frame_times = export_frame_times_s(trajectories)
    set_scene_timing(scene, t0, rate, t_end)
    scene["multilog_session"] = session.name
    cams_coll = _collection(scene, "Cameras")
    objs_coll = _collection(scene, "Objects")
    board_coll = _collection(scene, "Board")

    # cameras
    cam_objs = {}
    pinholes = {}
    for spec in session.cameras:
        if spec.name not in calibration.cameras:
            log.warning("camera %r is not in the calibration: left out of the scene", spec.name)
            continue
        cc = calibration[spec.name]
        pin = cc.camera.pinhole(alpha)
        pinholes[spec.name] = pin
        obj = create_camera(spec.name, pin, cc.T_mocap_cam, collection=cams_coll)
        obj["multilog_clock_offset_s"] = float(cc.clock_offset_s)
        obj["multilog_clock_drift_ppm"] = float(cc.clock_drift_ppm)
        obj["multilog_clock_ref_s"] = float(cc.clock_ref_s)
        cam_objs[spec.name] = obj
    if not cam_objs:
        raise InputError("no session camera is in the calibration", session.root / "session.toml")
    first = next(iter(cam_objs))
    use_camera(scene, cam_objs[first], pinholes[first])

    # objects
    meshes: dict = {}
    for i, o in enumerate(session.objects):
        if o.mesh not in meshes:
            meshes[o.mesh] = read_ply(o.mesh)
        mesh = meshes[o.mesh]
        obj = create_mesh_object(o.name, mesh, collection=objs_coll, pass_index=i + 1)
        obj["multilog_obj_id"] = int(o.obj_id)
        obj["multilog_body"] = o.body
        if mesh.colors is not None:
            obj.data.materials.append(_vertex_color_material(f"{o.name}_colors"))
        traj = trajectories.get(o.body)
        if traj is None:
            log.warning("object %r: no trajectory for body %r: not animated", o.name, o.body)
            continue
        n = keyframe_trajectory(obj, traj.t_mocap_s, traj.T_mocap_marker @ o.T_marker_model, traj.valid, t0, rate)
        log.info("object %r: %d keyframes (%d samples invalid)", o.name, n, len(traj) - n)

    # board
    b = session.board
    bobj = create_mesh_object("Board", board_mesh(b.cols, b.rows, b.square_mm), collection=board_coll)
    bobj.data.materials.append(_vertex_color_material("Board_colors"))
    btraj = trajectories.get(b.body)
    if btraj is None:
        log.warning("board body %r has no trajectory: the board is not animated", b.body)
    else:
        keyframe_trajectory(bobj, btraj.t_mocap_s, btraj.T_mocap_marker @ calibration.T_marker_corner0,
                            btraj.valid, t0, rate)

    # backgrounds
    if background_dir is not None:
        background_dir = Path(background_dir)
        for name, cam_obj in cam_objs.items():
            records = session.images(name, kind)
            if len(records) > max_backgrounds_per_camera:
                keep = np.unique(np.linspace(0, len(records) - 1, max_backgrounds_per_camera).round().astype(int))
                log.info("camera %r: %d photos, %d used as backgrounds (evenly thinned)", name, len(records),
                         len(keep))
                records = [records[k] for k in keep]
            cc = calibration[name]
            raw_cam, pin = cc.camera, pinholes[name]
            maps = None if raw_cam.is_pinhole else raw_cam.undistort_maps(pin)
            frames = frame_from_t_mocap(records_t_mocap_s(records, cc, frame_times), t0, rate)
            data = cam_obj.data
            data.show_background_images = True
            for k, rec in enumerate(tqdm(records, desc=f"backgrounds {name}", disable=not progress, leave=False)):
                src = session.root / rec.path
                img, why = image_problem(src, cv2.IMREAD_COLOR)  # issue 21: the verified reader
                if img is None:
                    log.warning("cannot read %s (%s): no background for it", src, why)
                    continue
                if maps is not None:
                    img = cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
                dst = background_dir / name / (Path(rec.path).stem + ".jpg")
                dst.parent.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(dst), img, [cv2.IMWRITE_JPEG_QUALITY, 90])
                bg = data.background_images.new()
                bg.image = bpy.data.images.load(str(dst), check_existing=True)
                bg.frame_method = "STRETCH"
                bg.display_depth = "BACK"
                key_constant_alpha_windows(data, len(data.background_images) - 1, float(frames[k]),
                                           float(frames[k + 1]) if k + 1 < len(records) else None)
    return scene


def save_blend(path: str | Path) -> None:
    """Save the current file to ``path`` atomically, with image paths relative to it (``//...``) so that
    the .blend and its background folder can move together."""
    import os

    from ..fileio import atomic_path

    path = Path(path).resolve()
    for img in bpy.data.images:
        fp = img.filepath
        if fp and not fp.startswith("//") and img.source == "FILE":
            img.filepath = "//" + os.path.relpath(fp, path.parent).replace(os.sep, "/")
    with atomic_path(path) as tmp:
        tmp.unlink()  # issue 21: an existing (empty) tmp makes Blender keep it as a .tmp.blend1 backup
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), check_existing=False, relative_remap=False, copy=True)
