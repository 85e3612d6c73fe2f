"""Exports through Blender's own exporters, with presets that suit game engines and DCCs."""

from __future__ import annotations

from pathlib import Path

from ..core.pipeline.options import DEFAULT_FBX_PRESET, FBX_PRESETS

#: FBX settings per target. Common to all: deform bones only, no leaf bones, the active action
#: baked at every frame without simplification (Blender's defaults would export every action,
#: NLA strips and extra leaf bones, and thin out the keys).
FBX_COMMON = dict(
    object_types={"ARMATURE", "MESH"},
    use_selection=True,
    add_leaf_bones=False,
    bake_anim=True,
    bake_anim_use_all_bones=True,
    bake_anim_use_nla_strips=False,
    bake_anim_use_all_actions=False,
    bake_anim_force_startend_keying=True,
    bake_anim_step=1.0,
    bake_anim_simplify_factor=0.0,
    use_armature_deform_only=True,
    primary_bone_axis="Y",
    secondary_bone_axis="X",
    use_mesh_modifiers=False,
    mesh_smooth_type="FACE",
)
#: each FBX preset's exporter settings (core.pipeline.options.FBX_PRESETS names them)
FBX_PRESET_SETTINGS = {
    # Unity: Y up, -Z forward, 1 unit = 1 m with the unit scale applied to the transforms
    "unity": dict(axis_forward="-Z", axis_up="Y", apply_unit_scale=True, apply_scale_options="FBX_SCALE_ALL"),
    # Unreal: Z up, X forward (its own axes), centimetre scale from the FBX unit, not baked in
    "unreal": dict(axis_forward="X", axis_up="Z", apply_unit_scale=True, apply_scale_options="FBX_SCALE_NONE"),
}
assert set(FBX_PRESET_SETTINGS) == set(FBX_PRESETS), "every FBX preset the options name has its exporter settings"


def _meshes(mesh_obj) -> list:
    """One mesh object, a list of them, or None (the armature alone)."""
    if mesh_obj is None:
        return []
    return list(mesh_obj) if isinstance(mesh_obj, (list, tuple)) else [mesh_obj]


def skinned_meshes(arm_obj) -> list:
    """The mesh objects an armature deforms (an Armature modifier pointing at it), e.g. an
    animator's character and its clothes."""
    import bpy

    return [o for o in bpy.data.objects if o.type == "MESH"
            and any(m.type == "ARMATURE" and m.object == arm_obj for m in o.modifiers)]  # fmt: skip


def _select_only(objects) -> None:
    import bpy

    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    for o in objects:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objects[0]


def export_fbx(path: str | Path, arm_obj, mesh_obj, preset: str = DEFAULT_FBX_PRESET) -> Path:
    """FBX of the armature + its skinned mesh (one object, a list, or None) with the active
    action baked."""
    import bpy

    if preset not in FBX_PRESET_SETTINGS:
        raise ValueError(f"FBX preset must be one of {', '.join(FBX_PRESET_SETTINGS)}, got {preset!r}")
    _select_only([arm_obj, *_meshes(mesh_obj)])
    bpy.ops.export_scene.fbx(filepath=str(path), **FBX_COMMON, **FBX_PRESET_SETTINGS[preset])
    return Path(path)


def export_gltf(path: str | Path, arm_obj, mesh_obj) -> Path:
    """Binary glTF (.glb) of the armature + its skinned mesh (one object, a list, or None)
    with the active action only, sampled at every frame."""
    import bpy

    _select_only([arm_obj, *_meshes(mesh_obj)])
    settings = dict(
        filepath=str(path),
        export_format="GLB",
        use_selection=True,
        export_animations=True,
        export_animation_mode="ACTIVE_ACTIONS",
        export_anim_single_armature=False,
        export_bake_animation=True,
        export_frame_range=True,
        export_force_sampling=True,
        export_optimize_animation_size=False,
        export_anim_slide_to_zero=False,
        export_skins=True,
        export_def_bones=True,
        export_apply=False,
        export_yup=True,
    )
    known = {p.identifier for p in bpy.ops.export_scene.gltf.get_rna_type().properties}
    if "export_animation_mode" not in known:  # before 3.6: the active actions, NLA strips not merged
        settings["export_nla_strips"] = False
    bpy.ops.export_scene.gltf(**{k: v for k, v in settings.items() if k in known})
    return Path(path)


def export_bvh(path: str | Path, arm_obj, frame_start: int, frame_end: int) -> Path:
    """BVH of the armature's animation (Blender's exporter; native rotation order per bone)."""
    import bpy

    _select_only([arm_obj])
    bpy.ops.export_anim.bvh(
        filepath=str(path), frame_start=frame_start, frame_end=frame_end, rotate_mode="NATIVE", root_transform_only=True
    )
    return Path(path)
