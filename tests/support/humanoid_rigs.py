"""Humanoid armatures built from a bone table, named the Mixamo or the Unreal-mannequin way, in
a T- or an A-pose, facing -Y or +Y, with rolls of their own: targets for the retarget tests."""

from __future__ import annotations

import numpy as np

# body frame (x = the character's left, y up, z forward), metres, a 1.8 m character
_SPINE = {"mixamo": [1.04, 1.16, 1.30], "ue5": [1.02, 1.10, 1.19, 1.29, 1.39]}


def _arm(side: float, pose: str) -> list[np.ndarray]:
    start = np.array([0.18 * side, 1.44, -0.02])
    angle = 0.0 if pose == "T" else np.radians(40.0)
    along = np.array([np.cos(angle) * side, -np.sin(angle), 0.0])
    return [start, start + 0.29 * along, start + 0.55 * along, start + 0.72 * along]


def _leg(side: float) -> list[np.ndarray]:
    return [np.array(p) for p in ([0.1 * side, 0.93, 0.0], [0.1 * side, 0.51, 0.02], [0.1 * side, 0.09, -0.02],
                                  [0.1 * side, 0.02, 0.13], [0.1 * side, 0.01, 0.2])]  # fmt: skip


FINGER_NAMES = ("thumb", "index", "middle", "ring", "pinky")
#: each finger bone's rest bend towards the palm (radians): real rigs' fingers are rarely straight
FINGER_REST_BEND = 0.15


def _fingers(hand_head: np.ndarray, hand_tail: np.ndarray, side: float) -> dict[str, list[np.ndarray]]:
    """Per finger, four points (three bones) from the palm out, the palm facing down (-y) when
    the arm is level, each joint bent FINGER_REST_BEND towards the palm."""
    along = (hand_tail - hand_head) / np.linalg.norm(hand_tail - hand_head)
    down = np.array([0.0, -1.0, 0.0])
    palm = down - along * (down @ along)
    palm /= np.linalg.norm(palm)
    forward = np.cross(along, palm) * -side  # +z, the character's front, on both sides
    out = {}
    for k, finger in enumerate(FINGER_NAMES):
        if finger == "thumb":
            start = hand_head + 0.3 * (hand_tail - hand_head) + 0.025 * forward
            direction = (along + forward) / np.sqrt(2.0)
        else:
            start = hand_tail + 0.022 * (2.5 - k) * forward
            direction = along
        points = [start]
        for length, bend in zip((0.04, 0.028, 0.022), (1, 2, 3), strict=False):
            d = np.cos(FINGER_REST_BEND * bend) * direction + np.sin(FINGER_REST_BEND * bend) * palm
            points.append(points[-1] + length * d / np.linalg.norm(d))
        out[finger] = points
    return out


def humanoid_bones(naming: str = "mixamo", pose: str = "T", facing: str = "+Y", fingers: bool = False) -> list[tuple]:
    """Rows (name, parent, head, tail, roll) in armature space (Z up) for ArmatureRest.from_bones
    and for building the armature in Blender; with ``fingers`` also three bones per finger."""
    rows: list[tuple] = []

    def add(name, parent, head, tail):
        rows.append((name, parent, np.asarray(head, float), np.asarray(tail, float), 0.37 * (len(rows) % 5) - 0.6))

    def chain(names, parent, points):
        """Bones ``names`` one after another from ``parent``, joint to joint along ``points``."""
        for name, h, t in zip(names, points[:-1], points[1:], strict=False):
            add(name, parent, h, t)
            parent = name

    spine = [np.array([0.0, y, -0.01]) for y in _SPINE[naming]]
    neck, head, top = np.array([0.0, 1.52, 0.0]), np.array([0.0, 1.63, 0.02]), np.array([0.0, 1.8, 0.02])
    pelvis = np.array([0.0, 0.95, 0.0])
    if naming == "mixamo":
        n = lambda part, side="": f"mixamorig:{side}{part}"  # noqa: E731
        add(n("Hips"), None, pelvis, spine[0])
        names = [n("Spine"), n("Spine1"), n("Spine2")]
        for k, name in enumerate(names):
            add(name, rows[-1][0], spine[k], spine[k + 1] if k + 1 < len(spine) else neck)
        add(n("Neck"), names[-1], neck, head)
        add(n("Head"), n("Neck"), head, top)
        for side, s in (("Left", 1.0), ("Right", -1.0)):
            a = _arm(s, pose)
            add(n("Shoulder", side), names[-1], [0.03 * s, 1.42, -0.02], a[0])
            chain([n(part, side) for part in ("Arm", "ForeArm", "Hand")], n("Shoulder", side), a)
            for finger, points in (_fingers(a[2], a[3], s) if fingers else {}).items():
                chain([n(f"Hand{finger.title()}{k + 1}", side) for k in range(3)], n("Hand", side), points)
            chain([n(part, side) for part in ("UpLeg", "Leg", "Foot", "ToeBase")], n("Hips"), _leg(s))
    else:
        add("root", None, [0.0, 0.0, 0.0], [0.0, 0.0, 0.25])
        add("pelvis", "root", pelvis, spine[0])
        names = [f"spine_0{k + 1}" for k in range(len(spine))]
        for k, name in enumerate(names):
            add(name, rows[-1][0], spine[k], spine[k + 1] if k + 1 < len(spine) else neck)
        add("neck_01", names[-1], neck, head)
        add("head", "neck_01", head, top)
        for side, s in (("l", 1.0), ("r", -1.0)):
            a = _arm(s, pose)
            add(f"clavicle_{side}", names[-1], [0.03 * s, 1.42, -0.02], a[0])
            chain([f"{part}_{side}" for part in ("upperarm", "lowerarm", "hand")], f"clavicle_{side}", a)
            for finger, points in (_fingers(a[2], a[3], s) if fingers else {}).items():
                chain([f"{finger}_0{k + 1}_{side}" for k in range(3)], f"hand_{side}", points)
            chain([f"{part}_{side}" for part in ("thigh", "calf", "foot", "ball")], "pelvis", _leg(s))
    # body frame -> armature space: Z up, the character facing -Y (Blender's front) or +Y
    to_arm = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    if facing == "+Y":
        to_arm = np.diag([-1.0, -1.0, 1.0]) @ to_arm
    return [(name, parent, to_arm @ h, to_arm @ t, roll) for name, parent, h, t, roll in rows]


def build_in_blender(rows: list[tuple], name: str = "Target"):
    """The bone table as a Blender armature object (at the identity) in the current scene."""
    import bpy
    from mathutils import Vector

    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for bone, parent, head, tail, roll in rows:
        eb = data.edit_bones.new(bone)
        eb.head, eb.tail, eb.roll = Vector(head), Vector(tail), roll
        if parent is not None:
            eb.parent = data.edit_bones[parent]
            eb.use_connect = bool(np.allclose(eb.parent.tail, eb.head, atol=1e-6))
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def enable_rigify() -> None:
    """Rigify enabled where it is not yet (enabling it twice fails in Blender 3.4)."""
    import addon_utils

    if addon_utils.check("rigify")[1]:
        return
    addon_utils.enable("rigify", default_set=True, persistent=True)


def rigify_character(path) -> str:
    """A .blend with a Rigify rig generated from Blender's human metarig and a stand-in
    character (a cylinder per limb and spine deform bone, automatic weights); returns the rig's name."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)  # not read_factory_settings: it would disable Rigify again
    enable_rigify()
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    rig = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o.name != "metarig")
    bpy.data.objects.remove(bpy.data.objects["metarig"])
    parts = []
    for bone in rig.data.bones:
        stem = bone.name.removeprefix("DEF-").split(".")[0]
        if not bone.name.startswith("DEF-") or stem not in ("spine", "upper_arm", "forearm", "hand", "thigh", "shin"):
            continue
        h, t = bone.head_local, bone.tail_local
        bpy.ops.mesh.primitive_cylinder_add(vertices=8, radius=0.05, depth=(t - h).length, location=(h + t) / 2)
        part = bpy.context.active_object
        part.rotation_mode = "QUATERNION"
        part.rotation_quaternion = (t - h).to_track_quat("Z", "Y")
        parts.append(part)
    bpy.ops.object.select_all(action="DESELECT")
    for part in parts:
        part.select_set(True)
    bpy.context.view_layer.objects.active = parts[0]
    bpy.ops.object.join()
    body = bpy.context.active_object
    body.name = "character"
    rig.select_set(True)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return rig.name
