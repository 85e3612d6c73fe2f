"""Bake a Motion onto an armature as quaternion keyframes, whole F-curves at a time."""

from __future__ import annotations

import numpy as np

from ..core.io.motion import Motion
from ..core.model.blender_space import bone_space_quats
from ..core.model.camera import camera_to_blender_world
from .armature import BONES, bone_rest_rotations

STASH_TRACK = "[Action Stash]"


class _ChannelBag:
    """F-curve creation on a fresh action for any Blender from 4.2 LTS to 5.x: layered actions
    (action -> slot -> layer -> keyframe strip -> channelbag) from 4.4 on, ``Action.fcurves``
    before (5.0 removed it)."""

    def __init__(self, action, obj):
        import bpy

        anim = obj.animation_data or obj.animation_data_create()
        anim.action = action
        if bpy.app.version >= (4, 4, 0):
            slot = action.slots.new(id_type="OBJECT", name=obj.name)
            anim.action_slot = slot
            strip = action.layers.new("Capture").strips.new(type="KEYFRAME")
            self._fcurves = strip.channelbag(slot, ensure=True).fcurves
            self._groups = strip.channelbag(slot).groups
            self._legacy = False
        else:  # Blender 4.2 / 4.3
            self._fcurves = action.fcurves
            self._groups = action.groups
            self._legacy = True

    def new(self, data_path: str, index: int, group: str):
        grp = self._groups.get(group) or self._groups.new(group)
        if self._legacy:
            return self._fcurves.new(data_path, index=index, action_group=group)
        fc = self._fcurves.new(data_path, index=index)
        fc.group = grp
        return fc


def action_fcurves(obj):
    """The F-curves of ``obj``'s action as baked here, on any Blender: its slot's channelbag
    (4.4+), or ``Action.fcurves`` before."""
    import bpy

    anim = obj.animation_data
    if bpy.app.version >= (4, 4, 0):
        return anim.action.layers[0].strips[0].channelbag(anim.action_slot).fcurves
    return anim.action.fcurves


def write_fcurve(fcurve, frames: np.ndarray, values: np.ndarray) -> None:
    """Fill an empty F-curve with (frames, values) in one go, LINEAR keys (mocap is sampled
    every frame; linear keeps sub-frame evaluation between the samples)."""
    n = len(frames)
    fcurve.keyframe_points.add(n)
    co = np.empty(2 * n, dtype=np.float32)
    co[0::2], co[1::2] = frames, values
    fcurve.keyframe_points.foreach_set("co", co)
    # uint8 is the enum's storage type: any other dtype is converted key by key (~20x slower)
    fcurve.keyframe_points.foreach_set("interpolation", np.full(n, _LINEAR, dtype=np.uint8))
    fcurve.update()


_LINEAR = 1  # index of 'LINEAR' in Keyframe.interpolation (CONSTANT, LINEAR, BEZIER, ...)


def _stash(obj) -> None:
    """Keep the armature's current action: fake user + a muted NLA strip, like Blender's stash."""
    anim = obj.animation_data
    if anim is None or anim.action is None:
        return
    old = anim.action
    old.use_fake_user = True
    track = anim.nla_tracks.get(STASH_TRACK) or anim.nla_tracks.new()
    track.name, track.mute = STASH_TRACK, True
    start = int(old.frame_range[0])
    try:
        strip = track.strips.new(old.name, start, old)
        if hasattr(strip, "action_slot") and getattr(anim, "action_slot", None) is not None:
            strip.action_slot = anim.action_slot
    except RuntimeError:  # overlapping a strip already stashed there: a track of its own
        track = anim.nla_tracks.new()
        track.name, track.mute = STASH_TRACK, True
        track.strips.new(old.name, start, old)
    anim.action = None


def set_scene_timing(scene, fps: float, frame_start: int, frame_count: int) -> None:
    """Scene fps (fractional rates via fps_base, e.g. 29.97 = 30 / 1.001) and frame range."""
    rounded = max(1, int(round(fps)))
    scene.render.fps = rounded
    scene.render.fps_base = rounded / fps
    scene.frame_start = frame_start
    scene.frame_end = frame_start + frame_count - 1


def bake_motion(
    arm_obj, motion: Motion, camera_matrix: np.ndarray, name: str = "capture", frame_start: int = 1, scene=None
):
    """Write ``motion`` onto ``arm_obj`` (built by build_rig, at the identity transform) as a new
    action named ``name`` (Blender makes it unique); the previous action is stashed, never lost.
    camera_matrix (4, 4): the capture camera's Blender matrix_world. The motion's trust is keyed
    too, and the scene's doubtful-frame markers replaced (review.py). Returns the action."""
    import bpy

    scene = scene or bpy.context.scene
    T = len(motion)
    rest = bone_rest_rotations(arm_obj)
    rot = bone_space_quats(motion.quats, rest, camera_matrix)  # (T, 15, 4)
    root_world = camera_to_blender_world(motion.root_t, camera_matrix)
    head = np.array(arm_obj.data.bones[BONES[0]].head_local)
    root_loc = (root_world - head) @ rest[0]  # R_b^T (p - head), row-vector form
    for pb in arm_obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    _stash(arm_obj)
    action = bpy.data.actions.new(name)
    action.use_fake_user = True
    bag = _ChannelBag(action, arm_obj)
    frames = frame_start + np.arange(T, dtype=np.float64)
    for j, bone in enumerate(BONES):
        path = f'pose.bones["{bone}"].rotation_quaternion'
        for c in range(4):
            write_fcurve(bag.new(path, c, bone), frames, rot[:, j, c])
    for c in range(3):
        write_fcurve(bag.new(f'pose.bones["{BONES[0]}"].location', c, BONES[0]), frames, root_loc[:, c])
    from .review import add_trust, mark_doubtful_frames

    add_trust(arm_obj, bag, frames, motion, write_fcurve)  # its trust curve, and markers where it doubts
    mark_doubtful_frames(scene, motion, frame_start)
    set_scene_timing(scene, motion.fps, frame_start, T)
    return action
