"""The add-on's settings: a PropertyGroup on the scene (what the panel edits) and the add-on
preferences (device, weights, threads), both generated from the options schema
(core/pipeline/options.py), and the one function that turns them into the pipeline's CaptureOptions.

Every capture option becomes a property of its own key (``fov_deg``, ``lambda_t``,
``fit_iterations``...), except the few that core.pipeline.options.FRONT_ENDS['panel'] maps onto the
panel's own controls (template source, frame range, stage toggles, camera mode) or onto the
preferences (device, weights)."""

import bpy

from ..core.pipeline.options import FRONT_ENDS, QUALITY_PRESETS, UNREACHABLE, option_leaves, quality_summary

ADDON_PACKAGE = __package__.rpartition(".")[0]  # "challencap_blender", or bl_ext.<repo>.challencap_blender
#: options kept in the add-on preferences (machine settings, not per scene)
PREFERENCE_KEYS = ("weights", "device")
#: options the panel sets through its own controls, with no property of their own key
COMPOSITE_KEYS = ("template", "frames", "stages")
#: optional camera values: a property holds the value, camera_mode says which one is used
CAMERA_MODES = {"FOV": ("fov_deg",), "LENS": ("focal_mm", "sensor_mm"), "INTRINSICS": ("intrinsics",)}
PATH_KEYS = {"keypoints_dir": "DIR_PATH", "weights": "FILE_PATH"}


def _title(key: str) -> str:
    """'focal_mm' -> 'Focal (mm)', 'lambda_2d' -> 'Lambda 2D': a property's label from its key."""
    return key.replace("_", " ").title().replace("Deg", "(deg)").replace("Mm", "(mm)")


def _property(leaf):
    """The bpy property for one schema option (type, default, range, help from the schema)."""
    meta, name = leaf.meta, _title(leaf.key)
    default = leaf.default if leaf.default is not None else meta["panel_default"]
    if meta["choices"] is not None and leaf.kind == "str":
        acronyms = all(len(c) <= 4 for c in meta["choices"])  # FBX, GLB; but Lite, Full, Heavy alike
        items = [(c, c.upper() if acronyms else c.title(), f"{leaf.help}: {c}") for c in meta["choices"]]
        if leaf.key == "quality":  # choosing a preset sets its options' controls
            items = [(c, c.title(), quality_summary(c)) for c in meta["choices"]]
            return bpy.props.EnumProperty(
                name=name, description="a preset of the detector and the stages", items=items, default=leaf.default,
                update=_apply_quality,
            )  # fmt: skip
        return bpy.props.EnumProperty(name=name, description=leaf.help, items=items, default=leaf.default)
    if leaf.kind == "strs":
        items = [(c, c, c) for c in meta["choices"]]
        return bpy.props.EnumProperty(
            name=name, description=leaf.help, items=items, options={"ENUM_FLAG"}, default=set(leaf.default)
        )
    if leaf.kind == "bool":
        return bpy.props.BoolProperty(name=name, description=leaf.help, default=leaf.default)
    if leaf.kind == "str":
        return bpy.props.StringProperty(
            name=name, description=leaf.help, default=leaf.default or "", subtype=PATH_KEYS.get(leaf.key, "NONE")
        )
    limits = {k: meta[k] for k in ("min", "max") if meta[k] is not None}
    if leaf.kind == "int":
        return bpy.props.IntProperty(name=name, description=leaf.help, default=default, **limits)
    return bpy.props.FloatProperty(name=name, description=leaf.help, default=default, precision=4, **limits)


def _apply_quality(settings, _context) -> None:
    """The chosen quality preset's values onto the panel's controls (each can still be changed)."""
    for key, value in QUALITY_PRESETS[settings.quality].items():
        setattr(settings, key, value)


def panel_leaves():
    """The schema options that are scene properties of their own key."""
    skip = set(PREFERENCE_KEYS) | set(COMPOSITE_KEYS) | set(UNREACHABLE["panel"])
    return [leaf for leaf in option_leaves() if leaf.key not in skip]


def _settings_annotations() -> dict:
    notes = {leaf.key: _property(leaf) for leaf in panel_leaves()}
    notes.update(
        template_source=bpy.props.EnumProperty(
            name="Template",
            default="ANNY",
            items=[
                ("ANNY", "Default Body", "the open anny body, shaped by the phenotype sliders"),
                ("OBJECT", "Selected Mesh", "rig the chosen mesh (a scan) inside the capture job"),
                ("FILE", "Template File", "a rigged template (.npz from Rig Template / `rig`) or a scan file"),
            ],
        ),
        template_object=bpy.props.PointerProperty(
            name="Mesh", type=bpy.types.Object, poll=lambda self, obj: obj.type == "MESH"
        ),
        template_file=bpy.props.StringProperty(name="File", subtype="FILE_PATH"),
        target_armature=bpy.props.PointerProperty(
            name="Target Armature",
            type=bpy.types.Object,
            poll=lambda self, obj: obj.type == "ARMATURE",
            description="the character Capture bakes onto (Rigify, Mixamo, UE, Rig Template); empty: a new "
            "armature with the template's mesh",
        ),
        video=bpy.props.StringProperty(
            name="Video", subtype="FILE_PATH", description="the performance, any format OpenCV reads"
        ),
        camera_mode=bpy.props.EnumProperty(
            name="Camera",
            default="DEFAULT",
            items=[
                ("DEFAULT", "Phone (60°)", "assume a phone's main camera: 60° across the longer image side"),
                ("FOV", "Field of View", "horizontal field of view of the image width"),
                ("LENS", "Lens (mm)", "the lens's focal length and the sensor's width in mm, as Blender's camera"),
                ("INTRINSICS", "I Have Calibration", "calibrated intrinsics in pixels: fx, fy, cx, cy"),
            ],
        ),
        frame_start=bpy.props.IntProperty(name="Start", default=0, min=0, description="first video frame"),
        frame_end=bpy.props.IntProperty(
            name="End", default=0, min=0, description="last video frame, exclusive (0: to the end)"
        ),
        use_hybrid=bpy.props.BoolProperty(
            name="HybridNet", default=True, description="correct the initial fit with HybridNet"
        ),
        use_refine=bpy.props.BoolProperty(
            name="Robust Optimization", default=True, description="solve the motion against keypoints and silhouettes"
        ),
        output_dir=bpy.props.StringProperty(
            name="Export To",
            subtype="DIR_PATH",
            default="//challencap",
            description="folder for Export (FBX, glTF, BVH)",
        ),
        people_found=bpy.props.IntProperty(name="People Found", default=0, min=0),  # by Find People
    )
    notes.update(_references_annotations())
    return notes


def _references_annotations() -> dict:
    """The References sub-panel's fields (references build, train --finetune): a job's files,
    not capture options."""
    return dict(
        references_session=bpy.props.StringProperty(
            name="Session",
            subtype="DIR_PATH",
            default="",
            description="a folder of 2-4 videos of one performance from different sides, with its calibration "
            "file or board images, and any BVH mocap of such moves",
        ),
        references_board=bpy.props.StringProperty(
            name="Board",
            default="",
            description="the checkerboard in the session's calibration/ images: inner corners and square in mm, "
            "e.g. 4x7@60 (empty: the session has a calibration file)",
        ),
        references_out=bpy.props.StringProperty(
            name="Takes",
            subtype="DIR_PATH",
            default="//challencap/references",
            description="where Build writes the session's training takes (takes.npz, calibration.toml, session.json)",
        ),
        references_weights=bpy.props.StringProperty(
            name="Weights",
            subtype="FILE_PATH",
            default="//challencap/finetuned.pt",
            description="where Train writes the fine-tuned HybridNet weights (Use makes captures use them)",
        ),
    )


CHALLENCAP_PG_settings = type(
    "CHALLENCAP_PG_settings",
    (bpy.types.PropertyGroup,),
    {
        "__doc__": "What one capture needs: template, video, camera, frames, stages, every option of the schema.",
        "__annotations__": _settings_annotations(),
    },
)


def _draw_preferences(self, context):
    layout = self.layout
    for key in (*PREFERENCE_KEYS, "threads"):
        layout.prop(self, key)


CHALLENCAP_AP_preferences = type(
    "CHALLENCAP_AP_preferences",
    (bpy.types.AddonPreferences,),
    {
        "__doc__": "Where the capture runs and with which weights.",
        "bl_idname": ADDON_PACKAGE,
        "draw": _draw_preferences,
        "__annotations__": {
            **{leaf.key: _property(leaf) for leaf in option_leaves() if leaf.key in PREFERENCE_KEYS},
            "threads": bpy.props.IntProperty(
                name="Threads",
                default=0,
                min=0,
                max=256,
                description="CPU threads for a capture: torch, OpenCV and BLAS, split between its detection "
                "processes (0: all cores)",
            ),
        },
    },
)


def preferences(context=None):
    """The add-on's preferences, or None when it runs unregistered (tests, scripts)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon else None


def _value(leaf, prop):
    if leaf.kind == "strs":
        return tuple(c for c in leaf.meta["choices"] if c in prop)
    if leaf.kind == "str" and leaf.key in PATH_KEYS:
        return bpy.path.abspath(prop) if prop else None
    if leaf.kind == "str" and leaf.optional and prop == "":
        return None
    return prop


def capture_options(settings, prefs=None):
    """CaptureOptions (core.pipeline.options) from the panel's settings and the preferences."""
    from ..core.pipeline.options import CaptureOptions

    values = {}
    for leaf in panel_leaves():
        values[leaf.key] = _value(leaf, getattr(settings, leaf.key))
    for mode, keys in CAMERA_MODES.items():  # the camera values count only in their mode
        if settings.camera_mode != mode:
            for key in keys:
                values.pop(key)
    if prefs is not None:
        for leaf in option_leaves():
            if leaf.key in PREFERENCE_KEYS:
                values[leaf.key] = _value(leaf, getattr(prefs, leaf.key))
    if settings.template_source == "FILE":
        if not settings.template_file:
            raise ValueError("choose a template file, or another template source")
        values["template"] = bpy.path.abspath(settings.template_file)
    else:
        values["template"] = "anny"  # a selected mesh is rigged inside the job and passed as a Template
    values["stages"] = (
        ("init",) + (("hybrid",) if settings.use_hybrid else ()) + (("refine",) if settings.use_refine else ())
    )
    if settings.frame_start or settings.frame_end:
        if settings.frame_end and settings.frame_end <= settings.frame_start:
            raise ValueError(f"the frame range {settings.frame_start}:{settings.frame_end} is empty")
        values["frames"] = f"{settings.frame_start}:{settings.frame_end or ''}"
    values["blender"] = False  # the scene is the output; files come from Export
    return CaptureOptions.from_dict(values)


assert set(FRONT_ENDS["panel"]) <= {leaf.key for leaf in option_leaves()}

classes = (CHALLENCAP_PG_settings, CHALLENCAP_AP_preferences)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.challencap = bpy.props.PointerProperty(type=CHALLENCAP_PG_settings)


def unregister():
    del bpy.types.Scene.challencap
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
