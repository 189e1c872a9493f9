"""The "Multi-log" sidebar panel of the 3D viewport (N panel): session, cameras, tuning, rendering."""

import bpy


class MULTILOG_UL_cameras(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row()
        row.label(text=item.name, icon="CAMERA_DATA")
        text = f"IoU {item.iou:.3f} ({item.n_masks})" if item.iou >= 0 else ""
        if item.contour_px >= 0:
            text += f" {item.contour_px:.2f} px ({item.evidence})"
        row.label(text=text)


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Multi-log"


class MULTILOG_PT_main(_Panel, bpy.types.Panel):
    bl_idname = "MULTILOG_PT_main"
    bl_label = "Multi-log"

    def draw(self, context):
        s = context.scene.multilog
        col = self.layout.column(align=True)
        col.prop(s, "session_path")
        col.prop(s, "calibration_path")
        col.operator("multilog.build_scene", icon="SCENE_DATA")
        if s.status:
            self.layout.label(text=s.status)


class MULTILOG_PT_cameras(_Panel, bpy.types.Panel):
    bl_idname = "MULTILOG_PT_cameras"
    bl_label = "Cameras"
    bl_parent_id = "MULTILOG_PT_main"

    def draw(self, context):
        s = context.scene.multilog
        self.layout.template_list("MULTILOG_UL_cameras", "", s, "cameras", s, "camera_index", rows=4)
        self.layout.operator("multilog.look_through", icon="HIDE_OFF")


class MULTILOG_PT_tune(_Panel, bpy.types.Panel):
    bl_idname = "MULTILOG_PT_tune"
    bl_label = "Tune"
    bl_parent_id = "MULTILOG_PT_main"

    def draw(self, context):
        s = context.scene.multilog
        layout = self.layout
        for label, prop, axes in (("Move (mm)", "step_mm", ("tx", "ty", "tz")),
                                  ("Rotate (deg)", "step_deg", ("rx", "ry", "rz")),
                                  ("Clock (ms)", "step_ms", ("dt",))):
            box = layout.box()
            row = box.row()
            row.label(text=label)
            row.prop(s, prop, text="")
            for axis in axes:
                r = box.row(align=True)
                minus = r.operator("multilog.nudge_camera", text=f"-{axis}")
                minus.axis, minus.sign = axis, -1.0
                plus = r.operator("multilog.nudge_camera", text=f"+{axis}")
                plus.axis, plus.sign = axis, 1.0
        row = layout.row(align=True)
        row.prop(s, "tune_method", text="")
        row.prop(s, "tune_evidence", text="")
        row.operator("multilog.auto_tune", icon="AUTO")
        layout.prop(s, "tuned_path")
        layout.operator("multilog.save_calibration", icon="FILE_TICK")


class MULTILOG_PT_render(_Panel, bpy.types.Panel):
    bl_idname = "MULTILOG_PT_render"
    bl_label = "Render Annotations"
    bl_parent_id = "MULTILOG_PT_main"

    def draw(self, context):
        s = context.scene.multilog
        layout = self.layout
        layout.prop(s, "dataset_path")
        row = layout.row(align=True)
        row.prop(s, "layout", text="")
        row.prop(s, "image_model", text="")
        layout.operator("multilog.render_annotations", icon="RENDER_STILL")
        if 0.0 < s.progress < 100.0:
            layout.progress(factor=s.progress / 100.0, text=f"{s.progress:.0f} %")


_classes = (MULTILOG_UL_cameras, MULTILOG_PT_main, MULTILOG_PT_cameras, MULTILOG_PT_tune, MULTILOG_PT_render)
register, unregister = bpy.utils.register_classes_factory(_classes)
