"""The ChallenCap panel in the 3D viewport's sidebar (N panel, "ChallenCap" tab), in the order an
animator works: Video, Character, Quality, Capture, Review, Export; every other setting under
the Advanced sub-panel, closed until opened. Its option rows come from the options schema
(core/pipeline/options.py), so a new option shows up under Advanced by itself."""

import bpy

from ..core.pipeline.options import QUALITY_PRESETS, option_leaves, quality_summary
from .props import panel_leaves

#: options the main panel draws itself; every other panel option goes under Advanced
MAIN_KEYS = ("video", "person", "quality", "smoothness", "template_height")
#: Advanced's boxes: a title and the options in it, in this order (then every other option by group)
ADVANCED_BOXES = (
    ("Stages", ("use_hybrid", "use_refine", "silhouettes", "hands_feet", "hands", "pose_model", "fix_label_flips")),
    ("World", ("feet_on_ground", "up", "support_levels")),
    ("Energy weights", ("lambda_2d", "lambda_t", "lambda_s", "lambda_w", "lambda_c", "lambda_g", "lambda_flight")),
    ("Input", ("keypoints_dir",)),
)
GROUP_TITLES = {"fit": "Initial fit", "optimization": "Robust optimization", "world": "World"}


def _leaves(group: str):
    return [leaf for leaf in option_leaves() if leaf.group == group]


class _Sidebar:
    """Where the panels live: the 3D viewport's sidebar, the ChallenCap tab."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ChallenCap"


class CHALLENCAP_PT_main(_Sidebar, bpy.types.Panel):
    """Video, Character, Quality, Capture, Review, Export (Advanced is its sub-panel)."""

    bl_label = "ChallenCap"
    bl_idname = "CHALLENCAP_PT_main"

    def draw(self, context):
        s = context.scene.challencap
        _warm_the_engine()
        for section in (_draw_video, _draw_character, _draw_quality, _draw_capture):
            section(self.layout, s)
        _draw_review(self.layout, context)
        _draw_export(self.layout, s)


def _warm_the_engine() -> None:
    """Once the panel shows, start the warm engine (worker.ENGINE) from a timer (a draw must not
    start processes), so the first Capture finds the imports and the networks loaded."""
    from ..worker import ENGINE

    if bpy.app.background or ENGINE.alive() or bpy.app.timers.is_registered(_start_engine):
        return
    bpy.app.timers.register(_start_engine, first_interval=0.2)


def _start_engine():
    from ..worker import ENGINE, child_environment

    ENGINE.start(child_environment())  # a timer runs on the main thread: the environment is read here
    return None


class CHALLENCAP_PT_advanced(_Sidebar, bpy.types.Panel):
    """The stages, the world, the energy weights, the body's sliders and the solvers' settings."""

    bl_label = "Advanced"
    bl_idname = "CHALLENCAP_PT_advanced"
    bl_parent_id = "CHALLENCAP_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        _draw_advanced(self.layout, context.scene.challencap)


def _draw_video(layout, s) -> None:
    """The video, its frames, its camera and the person to follow."""
    box = layout.box()
    box.label(text="Video", icon="FILE_MOVIE")
    box.prop(s, "video", text="")
    row = box.row(align=True)
    row.prop(s, "frame_start")
    row.prop(s, "frame_end")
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
    row.prop(s, "person")
    row.operator("challencap.find_people", text="", icon="VIEWZOOM")
    image = bpy.data.images.get("ChallenCap People")
    if image is not None and s.people_found:
        box.template_icon(icon_value=image.preview_ensure().icon_id, scale=10)
        row = box.row(align=True)
        for k in range(s.people_found):
            row.operator("challencap.pick_person", text=str(k + 1)).index = k + 1


def _draw_character(layout, s) -> None:
    """Who the motion goes on: the default body, a scan to rig or a rig file, and a target armature."""
    box = layout.box()
    box.label(text="Character", icon="POSE_HLT")
    box.prop(s, "template_source", text="")
    if s.template_source == "OBJECT":
        box.prop(s, "template_object")
        box.prop(s, "template_height")
        box.operator("challencap.rig_template", icon="ARMATURE_DATA")
    elif s.template_source == "FILE":
        box.prop(s, "template_file")
        box.prop(s, "template_height")
    box.prop(s, "target_armature")
    if s.target_armature is not None:
        box.prop(s, "bone_map")
        box.operator("challencap.retarget", icon="ACTION")


def _draw_quality(layout, s) -> None:
    """The quality preset, what it sets, and the smoothness."""
    box = layout.box()
    box.label(text="Quality", icon="SETTINGS")
    box.row().prop(s, "quality", expand=True)
    if s.quality in QUALITY_PRESETS:
        col = box.column(align=True)
        for part in quality_summary(s.quality).split("; "):
            col.label(text=part)
    box.prop(s, "smoothness", slider=True)


def _draw_capture(layout, s) -> None:
    """Capture (large), Refine Again and the running job's status."""
    col = layout.column(align=True)
    row = col.row(align=True)
    row.scale_y = 2.0
    row.operator("challencap.capture", icon="REC")
    col.operator("challencap.refine_again", icon="FILE_REFRESH")
    from .jobs import current_status

    if current_status():
        layout.label(text=current_status(), icon="TIME")


def _draw_review(layout, context) -> None:
    """The active capture's report and the doubtful frames' jumps."""
    from .review import report_of

    report = report_of(context.active_object)
    if report is None:
        return
    box = layout.box()
    box.label(text="Review", icon="VIEWZOOM")
    col = box.column(align=True)
    stretches = report["doubtful_stretches"]
    col.label(text=f"Doubtful: {report['doubtful_seconds']:g} s in {len(stretches)} stretches")
    col.label(text=f"Identity switches: {report['identity_switches']}")
    col.label(text=f"Flight phases: {report['flight_phases']}")
    col.label(text=f"Support levels: {report['support_levels']}")
    row = box.row(align=True)
    row.operator("challencap.doubtful_frame", text="Previous", icon="TRIA_LEFT").direction = "PREVIOUS"
    row.operator("challencap.doubtful_frame", text="Next", icon="TRIA_RIGHT").direction = "NEXT"
    row = box.row(align=True)
    row.operator("challencap.pin", text="Pin This Pose", icon="PINNED").clear = False
    row.operator("challencap.pin", text="Clear Pins", icon="UNPINNED").clear = True


def _draw_export(layout, s) -> None:
    box = layout.box()
    box.label(text="Export", icon="EXPORT")
    box.prop(s, "output_dir")
    box.prop(s, "fbx_preset")
    box.operator("challencap.export", icon="EXPORT")


def _draw_advanced(layout, s) -> None:
    """Advanced's boxes, the default body's sliders, then every other option by group."""
    shown = set(MAIN_KEYS)
    for title, keys in ADVANCED_BOXES:
        box = layout.box()
        box.label(text=title)
        col = box.column(align=True)
        for key in keys:
            col.prop(s, key)
        shown.update(keys)
    if s.template_source == "ANNY":
        box = layout.box()
        box.label(text="Default body")
        col = box.column(align=True)
        for leaf in _leaves("body"):
            col.prop(s, leaf.key, slider=True)
    group = None
    box = layout.box()
    for leaf in panel_leaves():
        if leaf.key in shown or leaf.group in ("body", "camera", "export"):
            continue
        if leaf.group != group:
            group = leaf.group
            box.label(text=GROUP_TITLES.get(group, group))
        box.prop(s, leaf.key)


class CHALLENCAP_PT_references(_Sidebar, bpy.types.Panel):
    """Your own references: Build a multi-view session into training takes, Train, Use."""

    bl_label = "References"
    bl_idname = "CHALLENCAP_PT_references"
    bl_parent_id = "CHALLENCAP_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s, layout = context.scene.challencap, self.layout
        layout.label(text="Record the move from 2-4 sides once")
        layout.prop(s, "references_session")
        layout.prop(s, "references_board")
        layout.prop(s, "references_out")
        layout.operator("challencap.references_build", icon="IMPORT")
        layout.prop(s, "references_weights")
        row = layout.row(align=True)
        row.operator("challencap.references_train", icon="PLAY")
        row.operator("challencap.references_use", icon="CHECKMARK")


classes = (CHALLENCAP_PT_main, CHALLENCAP_PT_advanced, CHALLENCAP_PT_references)
