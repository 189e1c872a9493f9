"""Operators of the Multi-log panel: each gathers UI state and calls one multilog_bpy function."""

import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import bpy
from bpy.props import EnumProperty, FloatProperty


def _settings(context):
    return context.scene.multilog


def _workspace(context):
    from multilog_bpy.blender import interactive

    s = _settings(context)
    if not s.session_path or not s.calibration_path:
        raise _UserError("pick a session folder and a calibration file first")
    return interactive.open_workspace(bpy.path.abspath(s.session_path), bpy.path.abspath(s.calibration_path))


def _work_dir(context) -> Path:
    """Where the add-on writes background JPEGs and overlays: beside the .blend, else Blender's temp dir."""
    if bpy.data.filepath:
        return Path(bpy.data.filepath).parent / "multilog_images"
    return Path(bpy.app.tempdir or "/tmp") / "multilog_images"


class _UserError(Exception):
    pass


def _run(op, fn):
    """Call ``fn()``; turn our errors into one report line and CANCELLED, never a traceback."""
    from multilog_bpy.errors import MultilogError

    try:
        return fn()
    except (MultilogError, _UserError) as exc:
        op.report({"ERROR"}, str(exc))
        return {"CANCELLED"}


def _selected_camera(context) -> str:
    s = _settings(context)
    if not s.cameras:
        raise _UserError("build the scene first")
    return s.cameras[min(s.camera_index, len(s.cameras) - 1)].name


def _refresh_iou(context, name: str) -> float:
    """Update the camera's live readout (masks' IoU, contour distance of the chosen evidence); the IoU."""
    from multilog_bpy.blender import interactive

    s = _settings(context)
    r = interactive.camera_readout(context.scene, _workspace(context), name, s.tune_evidence)
    for item in s.cameras:
        if item.name == name:
            item.iou = -1.0 if r["iou"] != r["iou"] else r["iou"]
            item.n_masks = r["n_masks"]
            item.contour_px = -1.0 if r["contour_px"] != r["contour_px"] else r["contour_px"]
            item.evidence = r["evidence"]
    return r["iou"]


def _readout_text(context, name: str) -> str:
    item = next(i for i in _settings(context).cameras if i.name == name)
    parts = [f"IoU {item.iou:.4f}"] if item.iou >= 0 else []
    if item.contour_px >= 0:
        parts.append(f"contour {item.contour_px:.3f} px ({item.evidence})")
    return f"{name}: " + (", ".join(parts) if parts else "no evidence")


class MULTILOG_OT_build_scene(bpy.types.Operator):
    """Build the session's scene: calibrated cameras, keyframed objects and board, photos as backgrounds"""

    bl_idname = "multilog.build_scene"
    bl_label = "Build Scene"
    bl_options = {"REGISTER"}

    def execute(self, context):
        def go():
            from multilog_bpy.blender import interactive

            ws = _workspace(context)
            scene = interactive.build_workspace_scene(ws, _work_dir(context) / "backgrounds")
            s = scene.multilog
            s.cameras.clear()
            for name in interactive.camera_names(scene):
                item = s.cameras.add()
                item.name = name
            s.camera_index = 0
            s.status = f"scene of {ws.session.name!r}: {len(s.cameras)} cameras"
            self.report({"INFO"}, s.status)
            return {"FINISHED"}

        return _run(self, go)


class MULTILOG_OT_look_through(bpy.types.Operator):
    """Look through the selected camera, with its photo, hand masks (green) and silhouettes (red)"""

    bl_idname = "multilog.look_through"
    bl_label = "Look Through"

    def execute(self, context):
        def go():
            from multilog_bpy.blender import interactive
            from multilog_bpy.blender.camera import use_camera

            name = _selected_camera(context)
            scene = context.scene
            use_camera(scene, interactive.camera_object(scene, name))
            ws = _workspace(context)
            if interactive.show_overlay(scene, ws, name, _work_dir(context) / "overlays") is None:
                self.report({"WARNING"}, f"camera {name!r} has no hand-drawn masks: photo only")
            else:
                _refresh_iou(context, name)
            for area in context.screen.areas if context.screen else ():
                if area.type == "VIEW_3D":
                    area.spaces.active.region_3d.view_perspective = "CAMERA"
            return {"FINISHED"}

        return _run(self, go)


class MULTILOG_OT_nudge_camera(bpy.types.Operator):
    """Move the selected camera by one step (in its own frame) and update the IoU"""

    bl_idname = "multilog.nudge_camera"
    bl_label = "Nudge Camera"
    bl_options = {"REGISTER", "UNDO"}

    axis: EnumProperty(items=[(a, a, "") for a in ("tx", "ty", "tz", "rx", "ry", "rz", "dt")])
    sign: FloatProperty(default=1.0)

    def execute(self, context):
        def go():
            from multilog_bpy.blender import interactive

            s = _settings(context)
            step = s.step_ms if self.axis == "dt" else s.step_deg if self.axis.startswith("r") else s.step_mm
            name = _selected_camera(context)
            interactive.nudge_camera(context.scene, name, self.axis, self.sign * step)
            _refresh_iou(context, name)
            s.status = _readout_text(context, name)
            return {"FINISHED"}

        return _run(self, go)


class MULTILOG_OT_auto_tune(bpy.types.Operator):
    """Tune the selected camera against its hand-drawn masks or its photos (6 DoF and clock offset)"""

    bl_idname = "multilog.auto_tune"
    bl_label = "Auto-tune"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        def go():
            from multilog_bpy.blender import interactive

            s = _settings(context)
            name = _selected_camera(context)
            report = interactive.auto_tune(context.scene, _workspace(context), name, s.tune_method, s.tune_evidence)
            _refresh_iou(context, name)
            s.status = (f"{_readout_text(context, name)}, "
                        f"{report.translation_mm:.1f} mm, {report.rotation_deg:.3f} deg, {report.clock_ms:+.1f} ms"
                        + ("" if report.accepted else f" (not accepted: {report.note})"))
            self.report({"INFO"}, s.status)
            return {"FINISHED"}

        return _run(self, go)


class MULTILOG_OT_save_calibration(bpy.types.Operator):
    """Write the cameras' current poses and clock offsets as a calibration file"""

    bl_idname = "multilog.save_calibration"
    bl_label = "Save Calibration"

    def execute(self, context):
        def go():
            from multilog_bpy.blender import interactive

            s = _settings(context)
            ws = _workspace(context)
            path = bpy.path.abspath(s.tuned_path) if s.tuned_path else str(
                ws.calibration_path.with_name(ws.calibration_path.stem + "_tuned.json"))
            interactive.save_scene_calibration(context.scene, ws, path)
            s.tuned_path = path
            s.status = f"saved {path}"
            self.report({"INFO"}, s.status)
            return {"FINISHED"}

        return _run(self, go)


def _annotate_command(calibration: str, session: str, out: str, layout: str, image_model: str) -> list:
    """The child process running ``multilog annotate`` (the CLI's code path): pip bpy runs it with this
    Python, a Blender binary with itself in background mode."""
    args = ["annotate", session, "--calibration", calibration, "--out", out, "--layout", layout,
            "--image-model", image_model, "--no-progress", "--progress-json"]
    if bpy.app.binary_path:  # a Blender binary (pip bpy has no binary path)
        expr = "import sys; from multilog_bpy.cli import main; sys.exit(main(sys.argv[sys.argv.index('--') + 1:]))"
        return [bpy.app.binary_path, "-b", "--factory-startup", "--python-expr", expr, "--"] + args
    return [sys.executable, "-m", "multilog_bpy.cli"] + args


def _child_env() -> dict:
    """The child must import the same multilog_bpy and its wheels as this Blender."""
    import cv2
    import scipy
    import tqdm

    import multilog_bpy

    dirs = []
    for mod in (multilog_bpy, cv2, scipy, tqdm):
        d = str(Path(mod.__file__).resolve().parent.parent)
        if d not in dirs:
            dirs.append(d)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(dirs + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


class MULTILOG_OT_render_annotations(bpy.types.Operator):
    """Render the dataset (masks, depth, BOP + COCO) with the tuned calibration, as `multilog annotate`"""

    bl_idname = "multilog.render_annotations"
    bl_label = "Render Annotations"

    _proc = None
    _timer = None
    _lines: list

    def _start(self, context):
        s = _settings(context)
        ws = _workspace(context)
        cal = bpy.path.abspath(s.tuned_path) if s.tuned_path else str(ws.calibration_path)
        if not Path(cal).is_file():
            raise _UserError(f"{cal}: calibration not found (save the tuned calibration first)")
        out = bpy.path.abspath(s.dataset_path) if s.dataset_path else str(ws.session.root.parent / "dataset")
        s.dataset_path = out
        cmd = _annotate_command(cal, str(ws.session.root), out, s.layout, s.image_model)
        self._lines = []
        self._proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=_child_env())
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        s.status = "rendering annotations..."
        s.progress = 0.0

    def _read(self):
        buf = b""
        while True:
            chunk = self._proc.stdout.read(256)
            if not chunk:
                break
            buf += chunk
            parts = re.split(rb"[\r\n]", buf)
            buf = parts.pop()
            self._lines.extend(p.decode("utf-8", "replace") for p in parts if p.strip())
        if buf.strip():
            self._lines.append(buf.decode("utf-8", "replace"))

    def _update(self, context) -> None:
        from multilog_bpy.commands.annotate import parse_progress

        for line in reversed(self._lines[-5:]):
            p = parse_progress(line)
            if p is not None and p["total"]:
                _settings(context).progress = 100.0 * p["done"] / p["total"]
                break

    def _finish(self, context):
        self._reader.join(timeout=5)
        s = _settings(context)
        rc = self._proc.returncode
        if rc == 0:
            s.progress = 100.0
            s.status = f"dataset written to {s.dataset_path}"
            self.report({"INFO"}, s.status)
            return {"FINISHED"}
        last = next((ln for ln in reversed(self._lines) if "error" in ln.lower()),
                    self._lines[-1] if self._lines else "")
        s.status = f"annotate failed ({rc}): {last}"
        self.report({"ERROR"}, s.status)
        return {"CANCELLED"}

    def execute(self, context):
        """Blocking run (headless, scripts, tests): progress through the window manager's progress bar."""
        def go():
            self._start(context)
            wm = context.window_manager
            wm.progress_begin(0, 100)
            while self._proc.poll() is None:
                try:
                    self._proc.wait(timeout=0.5)
                except subprocess.TimeoutExpired:
                    pass
                self._update(context)
                wm.progress_update(int(_settings(context).progress))
            wm.progress_end()
            return self._finish(context)

        return _run(self, go)

    def invoke(self, context, event):
        """Interactive run: the child renders while Blender stays responsive; a timer polls its progress."""
        def go():
            self._start(context)
            self._timer = context.window_manager.event_timer_add(0.5, window=context.window)
            context.window_manager.modal_handler_add(self)
            return {"RUNNING_MODAL"}

        return _run(self, go)

    def modal(self, context, event):
        if event.type == "ESC":
            self._proc.terminate()
        if event.type not in ("TIMER", "ESC"):
            return {"PASS_THROUGH"}
        self._update(context)
        for area in context.screen.areas if context.screen else ():
            area.tag_redraw()
        if self._proc.poll() is None:
            return {"RUNNING_MODAL"}
        context.window_manager.event_timer_remove(self._timer)
        return self._finish(context)


_classes = (MULTILOG_OT_build_scene, MULTILOG_OT_look_through, MULTILOG_OT_nudge_camera, MULTILOG_OT_auto_tune,
            MULTILOG_OT_save_calibration, MULTILOG_OT_render_annotations)
register, unregister = bpy.utils.register_classes_factory(_classes)
