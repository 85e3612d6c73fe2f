"""The ChallenCap panel in the 3D viewport's sidebar (N panel, "ChallenCap" tab). Its option
rows come from the options schema (core/pipeline/options.py), so a new option shows up here by itself."""

import bpy

from ..core.pipeline.options import option_leaves
from .props import panel_leaves

#: options drawn in the main boxes, in this order; every other panel option goes under Advanced
_MAIN = {
    "video": ("keypoints_dir", "pose_model", "fix_label_flips", "person"),
    "toggles": ("feet_on_ground", "up", "support_levels", "hands_feet", "hands"),
    "stages": (
        "smoothness",
        "silhouettes",
        "lambda_2d",
        "lambda_t",
        "lambda_s",
        "lambda_w",
        "lambda_c",
        "lambda_g",
        "lambda_flight",
    ),
}


def _leaves(group: str):
    return [leaf for leaf in option_leaves() if leaf.group == group]


class CHALLENCAP_PT_main(bpy.types.Panel):
    """Template, video, camera, frames, stages, advanced settings; Rig Template, Capture, Export."""

    bl_label = "ChallenCap"
    bl_idname = "CHALLENCAP_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ChallenCap"

    def draw(self, context):
        s = context.scene.challencap
        for section in (_draw_template, _draw_video, _draw_stages, _draw_advanced, _draw_character_and_actions):
            section(self.layout, s)


def _draw_template(layout, s) -> None:
    """The template: the default body's sliders, a mesh to rig, or a file."""
    box = layout.box()
    box.label(text="Template", icon="OUTLINER_OB_ARMATURE")
    box.prop(s, "template_source", text="")
    if s.template_source == "ANNY":
        col = box.column(align=True)
        for leaf in _leaves("body"):
            col.prop(s, leaf.key, slider=True)
    elif s.template_source == "OBJECT":
        box.prop(s, "template_object")
        box.operator("challencap.rig_template", icon="ARMATURE_DATA")
    else:
        box.prop(s, "template_file")


def _draw_video(layout, s) -> None:
    """The video, its camera, frames and person."""
    box = layout.box()
    box.label(text="Video", icon="FILE_MOVIE")
    box.prop(s, "video", text="")
    box.prop(s, "camera_mode")
    if s.camera_mode == "FOV":
        box.prop(s, "fov_deg")
    elif s.camera_mode == "LENS":
        row = box.row(align=True)
        row.prop(s, "focal_mm")
        row.prop(s, "sensor_mm")
    elif s.camera_mode == "INTRINSICS":
        box.prop(s, "intrinsics")
    row = box.row(align=True)
    row.prop(s, "frame_start")
    row.prop(s, "frame_end")
    for key in _MAIN["video"][:-1]:  # the person last, with its Find People button
        box.prop(s, key)
    row = box.row(align=True)
    row.prop(s, "person")
    row.operator("challencap.find_people", text="", icon="VIEWZOOM")
    image = bpy.data.images.get("ChallenCap People")
    if image is not None and s.people_found:
        box.template_icon(icon_value=image.preview_ensure().icon_id, scale=10)
        row = box.row(align=True)
        for k in range(s.people_found):
            row.operator("challencap.pick_person", text=str(k + 1)).index = k + 1


def _draw_stages(layout, s) -> None:
    """The stages and their main weights."""
    box = layout.box()
    box.label(text="Stages", icon="MODIFIER")
    box.prop(s, "use_hybrid")
    box.prop(s, "use_refine")
    for key in _MAIN["toggles"]:
        box.prop(s, key)
    box.prop(s, "smoothness", slider=True)
    if s.use_refine:
        box.prop(s, "silhouettes")
        col = box.column(align=True)
        col.label(text="Energy weights")
        for key in _MAIN["stages"][2:]:
            col.prop(s, key)


def _draw_advanced(layout, s) -> None:
    """Every other option, under Advanced."""
    box = layout.box()
    box.prop(s, "show_advanced", icon="TRIA_DOWN" if s.show_advanced else "TRIA_RIGHT", emboss=False)
    if s.show_advanced:
        shown = {k for keys in _MAIN.values() for k in keys}
        group = None
        for leaf in panel_leaves():
            if leaf.key in shown or leaf.group in ("body", "camera", "export") or not leaf.meta["advanced"]:
                continue
            if leaf.group != group:
                group = leaf.group
                titles = {"fit": "Initial fit", "optimization": "Robust optimization", "world": "World"}
                box.label(text=titles.get(group, group))
            box.prop(s, leaf.key)


def _draw_character_and_actions(layout, s) -> None:
    """The target character, the status and the buttons."""
    box = layout.box()
    box.label(text="Character", icon="POSE_HLT")
    box.prop(s, "target_armature")
    box.prop(s, "bone_map")
    box.operator("challencap.retarget", icon="ACTION")
    if s.status:
        layout.label(text=s.status, icon="TIME")
    row = layout.row(align=True)
    row.operator("challencap.capture", icon="REC")
    row.operator("challencap.refine_again", icon="FILE_REFRESH")
    col = layout.column(align=True)
    col.prop(s, "output_dir")
    col.prop(s, "fbx_preset")
    col.operator("challencap.export", icon="EXPORT")


classes = (CHALLENCAP_PT_main,)
