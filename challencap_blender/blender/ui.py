"""The ChallenCap panel in the 3D viewport's sidebar (N panel, "ChallenCap" tab)."""
import bpy

from ..core.body import PHENOTYPES


class CHALLENCAP_PT_main(bpy.types.Panel):
    """Template, video, camera, frames, stages; Rig Template, Capture, Export."""

    bl_label = "ChallenCap"
    bl_idname = "CHALLENCAP_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ChallenCap"

    def draw(self, context):
        layout = self.layout
        s = context.scene.challencap
        box = layout.box()
        box.label(text="Template", icon="OUTLINER_OB_ARMATURE")
        box.prop(s, "template_source", text="")
        if s.template_source == "ANNY":
            col = box.column(align=True)
            for name in PHENOTYPES:
                col.prop(s, name, slider=True)
        elif s.template_source == "OBJECT":
            box.prop(s, "template_object")
            box.operator("challencap.rig_template", icon="ARMATURE_DATA")
        else:
            box.prop(s, "template_file")
        box = layout.box()
        box.label(text="Video", icon="FILE_MOVIE")
        box.prop(s, "video", text="")
        box.prop(s, "camera_mode")
        if s.camera_mode == "FOV":
            box.prop(s, "fov")
        elif s.camera_mode == "LENS":
            row = box.row(align=True)
            row.prop(s, "focal_mm")
            row.prop(s, "sensor_mm")
        row = box.row(align=True)
        row.prop(s, "frame_start")
        row.prop(s, "frame_end")
        box = layout.box()
        box.label(text="Stages", icon="MODIFIER")
        box.prop(s, "use_hybrid")
        box.prop(s, "use_refine")
        if s.use_refine:
            box.prop(s, "use_silhouettes")
            col = box.column(align=True)
            col.label(text="Energy weights")
            col.prop(s, "lambda_2d")
            col.prop(s, "lambda_t")
            col.prop(s, "lambda_s")
        if s.status:
            layout.label(text=s.status, icon="TIME")
        layout.operator("challencap.capture", icon="REC")
        col = layout.column(align=True)
        col.prop(s, "output_dir")
        col.operator("challencap.export", icon="EXPORT")


classes = (CHALLENCAP_PT_main,)
