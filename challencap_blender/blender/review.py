"""Reviewing a capture in Blender: its per-frame trust as an animated custom property of the
armature (a curve in the Graph Editor), a timeline marker on the worst frame of each doubtful
stretch, Previous / Next Doubtful Frame, and the capture's report for the panel
(core/pipeline/trust.py computes all of it); and Pin: the armature's pose on the current frame
kept in the capture's pins.json (core/io/pins.py), which every Refine Again then holds."""

from __future__ import annotations

import json
from pathlib import Path

import bpy
import numpy as np

from ..core.io.motion import Motion
from ..core.pipeline.trust import DOUBTFUL, capture_report, doubtful_stretches

#: the armature's animated trust (0-1) and its JSON report
TRUST_PROPERTY = "challencap_trust"
REPORT_PROPERTY = "challencap_report"
#: our timeline markers' names start with this (a new capture or Refine Again replaces them)
MARKER_PREFIX = "doubtful"
#: a pinned frame's timeline marker
PIN_MARKER = "pin"


def add_trust(arm_obj, channels, frames: np.ndarray, motion: Motion, write_fcurve) -> None:
    """The motion's trust keyed on ``arm_obj`` as TRUST_PROPERTY in the action's ``channels``
    (bake._ChannelBag) at scene ``frames`` (T,), and its report as REPORT_PROPERTY."""
    if "trust" not in motion.extras:
        return
    arm_obj[TRUST_PROPERTY] = 1.0
    arm_obj.id_properties_ui(TRUST_PROPERTY).update(
        min=0.0, max=1.0, description=f"how far to trust each frame of the capture (under {DOUBTFUL}: doubtful)"
    )
    write_fcurve(channels.new(f'["{TRUST_PROPERTY}"]', 0, "ChallenCap"), frames, np.asarray(motion.extras["trust"]))
    arm_obj[REPORT_PROPERTY] = json.dumps(capture_report(motion))


def mark_doubtful_frames(scene, motion: Motion, frame_start: int = 1) -> list:
    """Our markers of ``scene`` replaced by one per doubtful stretch of ``motion`` (its worst
    frame, named 'doubtful 0.23'), its rows at scene frames ``frame_start`` on; returns them."""
    for marker in [m for m in scene.timeline_markers if m.name.startswith(MARKER_PREFIX)]:
        scene.timeline_markers.remove(marker)
    if "trust" not in motion.extras:
        return []
    trust = np.asarray(motion.extras["trust"], float)
    return [
        scene.timeline_markers.new(f"{MARKER_PREFIX} {trust[worst]:.2f}", frame=frame_start + worst)
        for _, _, worst in doubtful_stretches(trust)
    ]


def report_of(obj) -> dict | None:
    """The capture report an armature carries (REPORT_PROPERTY), or None."""
    text = obj.get(REPORT_PROPERTY) if obj is not None else None
    return json.loads(text) if text else None


class CHALLENCAP_OT_doubtful_frame(bpy.types.Operator):
    """Jump to the previous or next frame the capture doubts (its timeline markers)"""

    bl_idname = "challencap.doubtful_frame"
    bl_label = "Doubtful Frame"
    bl_options = {"REGISTER"}

    direction: bpy.props.EnumProperty(
        items=[("NEXT", "Next", "the next doubtful frame"), ("PREVIOUS", "Previous", "the previous doubtful frame")],
        default="NEXT",
    )

    def execute(self, context):
        scene = context.scene
        frames = sorted(m.frame for m in scene.timeline_markers if m.name.startswith(MARKER_PREFIX))
        now = scene.frame_current
        ahead = [f for f in frames if f > now] if self.direction == "NEXT" else [f for f in frames if f < now][::-1]
        if not ahead:
            where = "after" if self.direction == "NEXT" else "before"
            self.report({"INFO"}, f"no doubtful frame {where} this one")
            return {"CANCELLED"}
        scene.frame_set(ahead[0])
        return {"FINISHED"}


def pose_on_frame(arm_obj, scene, frame: int, camera_matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The capture armature's pose on scene ``frame`` as the capture's (quats (15, 4) wxyz, the
    root body -> camera; root_t (3,) m in the camera frame): bake_motion undone. On the current
    frame the pose is read as it stands, keyed or not."""
    from ..core.model.blender_space import blender_world_to_camera, capture_quats_from_bone_space
    from .armature import BONES, bone_rest_rotations

    if scene.frame_current != frame:  # (on the frame already, an unkeyed pose the animator made is kept)
        scene.frame_set(frame)
    local = np.array([tuple(arm_obj.pose.bones[b].rotation_quaternion) for b in BONES])
    rest = bone_rest_rotations(arm_obj)
    quats = capture_quats_from_bone_space(local[None], rest, camera_matrix)[0]
    pelvis = arm_obj.pose.bones[BONES[0]]
    head = np.array(arm_obj.data.bones[BONES[0]].head_local)
    root_world = np.array(pelvis.location) @ rest[0].T + head
    return quats, blender_world_to_camera(root_world, camera_matrix)


#: the bone map a capture was retargeted with (on the animator's armature; Pin maps back through it)
BONE_MAP_PROPERTY = "challencap_bone_map"


def target_pose_on_frame(arm_obj, scene, frame: int, motion: Motion, row: int, bone_map: str = "auto"):
    """A retargeted rig's pose on scene ``frame`` (the capture's ``row``) as the capture's
    (quats (15, 4), root_t (3,) m in the capture camera's frame): each mapped joint's bone head
    (rigging/retarget.joints_of) carried back through the retarget's placement and the capture
    camera, and the capture skeleton's bones turned along them (Skeleton.quats_from_joints: its
    own bone lengths, the rig's directions); joints the map leaves out keep the capture's."""
    from ..core.model.blender_space import blender_world_to_camera, motion_camera_matrix, motion_foot_height
    from ..core.model.skeleton import JOINT_INDEX
    from ..rigging.bone_map import resolve_bone_map
    from ..rigging.retarget import joints_of, retarget, source_motion
    from .retarget import _rest_alignment, armature_rest

    rest = armature_rest(arm_obj)
    resolved = resolve_bone_map(bone_map, rest.names)
    source = source_motion(motion, motion_camera_matrix(motion), motion_foot_height(motion))
    keys = retarget(source, rest, resolved, _rest_alignment(arm_obj, resolved, motion))
    if scene.frame_current != frame:
        scene.frame_set(frame)
    heads = np.array([tuple(arm_obj.pose.bones[name].head) for name in rest.names])[None]
    joints, mask = joints_of(resolved, rest, heads)
    inverse = np.linalg.inv(keys.placement)
    world = np.nan_to_num(joints[0]) @ inverse[:3, :3].T + inverse[:3, 3]  # the rig's space -> the capture's world
    posed = np.where(mask[:, None], blender_world_to_camera(world, source.camera_matrix), motion.joints3d()[row])
    return motion.skeleton.quats_from_joints(posed[None])[0], posed[JOINT_INDEX["pelvis"]].copy()


def capture_folder(arm_obj) -> Path:
    """The saved capture of one of our armatures (ValueError for any other)."""
    from .capture_op import CAPTURE_DIR_PROP

    folder = arm_obj.get(CAPTURE_DIR_PROP) if arm_obj is not None else None
    if not folder or not (Path(folder) / "motion.npz").is_file():
        raise ValueError("pin on an armature this panel captured (its saved capture is needed to refine it)")
    return Path(folder)


class CHALLENCAP_OT_pin(bpy.types.Operator):
    """Keep the capture's pose on this frame (our armature or the rig it was retargeted onto): Refine Again holds it"""

    bl_idname = "challencap.pin"
    bl_label = "Pin"
    bl_options = {"REGISTER"}

    clear: bpy.props.BoolProperty(name="Clear", default=False, description="remove every pin of this capture")

    def execute(self, context):
        from ..core.io.pins import PINS_FILE, load_pins, save_pins
        from ..core.model.blender_space import motion_camera_matrix

        arm, scene = context.active_object, context.scene
        try:
            folder = capture_folder(arm)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        motion = Motion.load(folder / "motion.npz")
        path = folder / PINS_FILE
        pins = load_pins(path) if path.is_file() and not self.clear else {}
        if not self.clear:
            row = scene.frame_current - scene.frame_start
            if not 0 <= row < len(motion):
                self.report({"ERROR"}, "this frame is outside the capture")
                return {"CANCELLED"}
            if BONE_MAP_PROPERTY in arm:  # the capture retargeted onto the animator's rig
                pose = target_pose_on_frame(arm, scene, scene.frame_current, motion, row, str(arm[BONE_MAP_PROPERTY]))
            else:
                camera = motion_camera_matrix(motion, float(motion.extras.get("template_foot_height", 0.0)))
                pose = pose_on_frame(arm, scene, scene.frame_current, camera)
            pins[int(motion.frame_indices[row])] = pose
        save_pins(path, pins)
        for marker in [m for m in scene.timeline_markers if m.name == PIN_MARKER]:
            scene.timeline_markers.remove(marker)
        first = int(motion.frame_indices[0])
        for frame in pins:
            scene.timeline_markers.new(PIN_MARKER, frame=scene.frame_start + frame - first)
        self.report({"INFO"}, f"{len(pins)} pins; Refine Again holds them" if pins else "no pins")
        return {"FINISHED"}


classes = (CHALLENCAP_OT_doubtful_frame, CHALLENCAP_OT_pin)
