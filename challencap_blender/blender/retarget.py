"""Bake a capture onto an animator's own armature (Rigify, Mixamo, Unreal, Rig Template, ours):
read its rest, retarget in world space bone by bone (rigging/retarget.py), write the keys as a
new action (the old one stashed), and place the capture camera relative to the character."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.model.blender_space import motion_camera_matrix, motion_foot_height
from ..rigging.bone_map import BoneMap, resolve_bone_map
from ..rigging.retarget import ArmatureRest, Retargeted, retarget, scan_rest_alignment, source_motion
from .bake import _ChannelBag, _stash, set_scene_timing, write_fcurve


def armature_rest(arm_obj) -> ArmatureRest:
    """The armature's rest (bones in Blender's order: parents first), armature space."""
    bones = arm_obj.data.bones
    names = [b.name for b in bones]
    index = {n: i for i, n in enumerate(names)}
    return ArmatureRest(
        names,
        [index[b.parent.name] if b.parent else -1 for b in bones],
        np.array([np.array(b.matrix_local) for b in bones]),
        np.array([np.array(b.tail_local) for b in bones]),
        np.array([b.use_inherit_rotation for b in bones]),
    )


def _rest_alignment(arm_obj, bone_map: BoneMap, motion) -> np.ndarray | None:
    """Exact rest alignment for our own armatures: a Rig Template armature (its rest is the
    scan's pose: the stored rest-to-scan rotations) or one build_rig made (its rest is ours)."""
    if bone_map.name != "ours":
        return None
    if "challencap_rest_to_scan_quats" in arm_obj:
        quats = np.array(arm_obj["challencap_rest_to_scan_quats"], float).reshape(15, 4)
        return scan_rest_alignment(quats, motion.rest_joints)
    if "challencap_rest_joints" in arm_obj:
        return np.broadcast_to(np.eye(3), (15, 3, 3)).copy()
    return None


def retarget_motion(
    arm_obj, motion, bone_map: str | BoneMap = "auto", name: str = "capture", frame_start: int = 1, scene=None
) -> tuple[object, Retargeted, BoneMap]:
    """Bake ``motion`` (core.io.motion.Motion) onto ``arm_obj`` as a new action named ``name``
    (the previous action is stashed): each mapped bone's ``rotation_quaternion`` (the bone is
    switched to quaternions), the root bone's ``location``, the map's properties (Rigify: FK).
    ``bone_map``: 'auto', a preset, a .json file or a BoneMap. Returns (action, the
    retargeted keys, the resolved map). ValueError naming what is wrong for armatures the map
    does not fit."""
    import bpy

    scene = scene or bpy.context.scene
    if arm_obj is None or arm_obj.type != "ARMATURE":
        raise ValueError(f"{getattr(arm_obj, 'name', arm_obj)!r} is not an armature")
    rest = armature_rest(arm_obj)
    resolved = resolve_bone_map(bone_map, rest.names)
    root = arm_obj.data.bones[resolved.root]
    if root.use_connect:
        raise ValueError(f"the root bone {resolved.root!r} is connected to its parent, so it cannot carry root motion")
    source = source_motion(motion, motion_camera_matrix(motion), motion_foot_height(motion))
    keys = retarget(source, rest, resolved, _rest_alignment(arm_obj, resolved, motion))
    for bone in keys.at_rest:  # the bones between the driven ones: at rest, as the retarget assumed
        arm_obj.pose.bones[bone].matrix_basis.identity()
    for bone in keys.bones:
        arm_obj.pose.bones[bone].rotation_mode = "QUATERNION"
    _stash(arm_obj)
    action = bpy.data.actions.new(name)
    action.use_fake_user = True
    bag = _ChannelBag(action, arm_obj)
    T = len(motion)
    frames = frame_start + np.arange(T, dtype=np.float64)
    for k, bone in enumerate(keys.bones):
        path = f'pose.bones["{bone}"].rotation_quaternion'
        for c in range(4):
            write_fcurve(bag.new(path, c, bone), frames, keys.quats[:, k, c])
    for c in range(3):
        write_fcurve(bag.new(f'pose.bones["{keys.root}"].location', c, keys.root), frames, keys.root_location[:, c])
    for bone, values in keys.properties.items():
        for prop, value in values.items():
            arm_obj.pose.bones[bone][prop] = value
            fc = bag.new(f'pose.bones["{bone}"]["{prop}"]', 0, bone)
            write_fcurve(fc, frames[[0, -1]], np.full(2, value))
    set_scene_timing(scene, motion.fps, frame_start, T)
    return action, keys, resolved


def target_camera_matrix(arm_obj, keys: Retargeted) -> np.ndarray:
    """The capture camera's matrix_world (4, 4) for a capture retargeted onto ``arm_obj``: the
    retarget's camera (in the armature's space) carried by the armature's world matrix, any
    object scale taken out."""
    m = np.array(arm_obj.matrix_world) @ keys.camera_matrix
    m[:3, :3] /= np.linalg.norm(m[:3, :3], axis=0, keepdims=True)
    return m


def open_target_armature(blend: str | Path, armature: str):
    """Open ``blend`` (replacing the current file) and return its armature object ``armature``;
    FileNotFoundError / ValueError (naming the armatures it has) otherwise."""
    import bpy

    blend = Path(blend)
    if not blend.is_file():
        raise FileNotFoundError(f"{blend}: no such .blend file")
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    arm = bpy.data.objects.get(armature)
    if arm is None or arm.type != "ARMATURE":
        have = sorted(o.name for o in bpy.data.objects if o.type == "ARMATURE")
        raise ValueError(f"{blend.name} has no armature {armature!r} (its armatures: {', '.join(have) or 'none'})")
    return arm


def parse_target(target: str) -> tuple[Path, str]:
    """'SCENE.blend:ARMATURE' -> (the .blend, the armature's name)."""
    blend, sep, name = str(target).rpartition(":")
    if not sep or not blend.endswith(".blend") or not name:
        raise ValueError(f"the target is SCENE.blend:ARMATURE, got {target!r}")
    return Path(blend), name


def build_target_scene(result, arm_obj, bone_map: str = "auto", name: str | None = None, scene=None):
    """A capture (core.pipeline.capture.CaptureResult) baked onto the animator's ``arm_obj`` in its
    scene, with the capture camera over the video placed relative to the character; returns
    (armature, its skinned meshes, camera, action)."""
    import bpy

    from .export import skinned_meshes
    from .scene import add_capture_camera

    scene = scene or bpy.context.scene
    name = name or result.video.path.stem
    action, keys, _ = retarget_motion(arm_obj, result.motion, bone_map, name=name, frame_start=1, scene=scene)
    cam = add_capture_camera(
        result.camera,
        target_camera_matrix(arm_obj, keys),
        result.video.path,
        scene_frame_start=1,
        first_video_frame=result.frames.start,
        name=f"{name}_camera",
        scene=scene,
    )
    return arm_obj, skinned_meshes(arm_obj), cam, action
