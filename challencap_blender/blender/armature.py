"""An armature for a template: 15 bones named the Blender way, the mesh skinned to it."""

from __future__ import annotations

import numpy as np

from ..core.model.blender_space import BODY_TO_BLENDER
from ..core.model.body import Template
from ..core.model.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS

#: capture joint -> bone name (Blender/Rigify style; .L/.R so X-mirror tools work)
BONE_NAMES = {
    "pelvis": "pelvis",
    "spine": "spine",
    "neck": "neck",
    "l_shoulder": "upper_arm.L",
    "l_elbow": "forearm.L",
    "l_wrist": "hand.L",
    "r_shoulder": "upper_arm.R",
    "r_elbow": "forearm.R",
    "r_wrist": "hand.R",
    "l_hip": "thigh.L",
    "l_knee": "shin.L",
    "l_ankle": "foot.L",
    "r_hip": "thigh.R",
    "r_knee": "shin.R",
    "r_ankle": "foot.R",
}
BONES = tuple(BONE_NAMES[j] for j in JOINT_NAMES)
#: vertex weights are stored as multiples of 1/WEIGHT_STEPS (exact in float32, sums exactly 1)
WEIGHT_STEPS = 4096


def bone_tails(template: Template) -> np.ndarray:
    """(15, 3) bone tails in the body frame: the child joint, or for the neck, hands and feet a
    point along the head / forearm / foot sized from the template."""
    j = template.joints
    tails = np.zeros((NUM_JOINTS, 3))
    child = {p: c for c, p in reversed(list(enumerate(PARENTS))) if p >= 0}
    child[JOINT_INDEX["neck"]] = None  # the neck's children (shoulders) are beside it, not above
    top = template.vertices[:, 1].max()
    for i, name in enumerate(JOINT_NAMES):
        if child.get(i) is not None:
            tails[i] = j[child[i]]
        elif name == "neck":
            tails[i] = j[i] + np.array([0.0, 0.6 * (top - j[i, 1]), 0.0])
        elif name.endswith("wrist"):
            fore = j[i] - j[PARENTS[i]]
            tails[i] = j[i] + 0.45 * fore
        else:  # ankle: forward to the toes, down to the sole
            sole = template.vertices[:, 1].min()
            tails[i] = j[i] + np.array([0.0, 0.5 * (sole - j[i, 1]), 0.11 * template.height])
    return tails


def quantized_weights(weights: np.ndarray) -> np.ndarray:
    """Integer weights (V, J) in steps of 1/WEIGHT_STEPS, each row summing to WEIGHT_STEPS."""
    q = np.floor(weights * WEIGHT_STEPS).astype(np.int64)
    short = WEIGHT_STEPS - q.sum(1)
    order = np.argsort(-(weights * WEIGHT_STEPS - q), axis=1)  # largest remainders first
    rows = np.arange(len(q))
    for k in range(weights.shape[1]):
        q[rows, order[:, k]] += short > k
    return q


def build_rig(template: Template, name: str = "ChallenCap", collection=None):
    """Create the armature object and the template mesh skinned to it; returns (armature, mesh).

    Rest pose = the template's rest pose, in Blender's armature space (Z up, facing -Y)."""
    import bpy

    collection = collection or bpy.context.scene.collection
    arm_obj = build_armature(template, name, collection)
    mesh = bpy.data.meshes.new(f"{name}_body")
    verts = (template.vertices @ BODY_TO_BLENDER.T).astype(np.float32)
    faces = template.faces.astype(np.int32)
    mesh.vertices.add(len(verts))
    mesh.vertices.foreach_set("co", verts.ravel())
    mesh.loops.add(faces.size)
    mesh.loops.foreach_set("vertex_index", faces.ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(len(faces), 3, dtype=np.int32))
    mesh.update()
    mesh.validate()
    mesh_obj = bpy.data.objects.new(f"{name}_body", mesh)
    collection.objects.link(mesh_obj)
    skin_mesh(mesh_obj, arm_obj, template.weights)
    return arm_obj, mesh_obj


def build_armature(template: Template, name: str = "ChallenCap", collection=None):
    """An armature object whose 15 bones sit on the template's joints (armature space = the
    body frame turned Z up, facing -Y), at the identity transform."""
    import bpy

    collection = collection or bpy.context.scene.collection
    heads = template.joints @ BODY_TO_BLENDER.T
    tails = bone_tails(template) @ BODY_TO_BLENDER.T
    arm_data = bpy.data.armatures.new(name)
    arm_obj = bpy.data.objects.new(name, arm_data)
    collection.objects.link(arm_obj)
    arm_data.display_type = "STICK"
    _edit_bones(arm_obj, heads, tails)
    arm_obj["challencap_rest_joints"] = template.joints.ravel().tolist()
    return arm_obj


def skin_mesh(mesh_obj, arm_obj, weights: np.ndarray) -> None:
    """Parent ``mesh_obj`` to the armature keeping its world placement, fill one vertex group
    per bone from ``weights`` (V, 15) and add an Armature modifier."""
    world = mesh_obj.matrix_world.copy()
    mesh_obj.parent = arm_obj
    mesh_obj.matrix_parent_inverse = arm_obj.matrix_world.inverted()
    mesh_obj.matrix_world = world
    for group in [g for g in mesh_obj.vertex_groups if g.name in BONES]:
        mesh_obj.vertex_groups.remove(group)
    _skin(mesh_obj, weights)
    mod = mesh_obj.modifiers.new("ChallenCap Armature", "ARMATURE")
    mod.object = arm_obj


def _edit_bones(arm_obj, heads: np.ndarray, tails: np.ndarray) -> None:
    import bpy
    from mathutils import Vector

    view_layer = bpy.context.view_layer
    previous = view_layer.objects.active
    view_layer.objects.active = arm_obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        bones = arm_obj.data.edit_bones
        for i, bone_name in enumerate(BONES):
            b = bones.new(bone_name)
            b.head, b.tail = Vector(heads[i]), Vector(tails[i])
            direction = (tails[i] - heads[i]) / np.linalg.norm(tails[i] - heads[i])
            # consistent rolls: local Z towards the front (-Y), or up for bones that point forward
            b.align_roll(Vector((0, 0, 1)) if abs(direction[1]) > 0.7 else Vector((0, -1, 0)))
            b.use_deform = True
        for i, p in enumerate(PARENTS):
            if p >= 0:
                child, parent = bones[BONES[i]], bones[BONES[p]]
                child.parent = parent
                child.use_connect = bool(np.allclose(parent.tail, child.head, atol=1e-6))
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = previous


def _skin(mesh_obj, weights: np.ndarray) -> None:
    """One vertex group per bone, filled with one ``add`` call per distinct weight value."""
    q = quantized_weights(weights)
    for j, bone_name in enumerate(BONES):
        group = mesh_obj.vertex_groups.new(name=bone_name)
        col = q[:, j]
        for value in np.unique(col[col > 0]):
            group.add(np.flatnonzero(col == value).tolist(), float(value) / WEIGHT_STEPS, "REPLACE")


def bone_rest_rotations(arm_obj) -> np.ndarray:
    """(15, 3, 3) rest rotations of the capture bones in armature space (``matrix_local``)."""
    return np.array([np.array(arm_obj.data.bones[b].matrix_local)[:3, :3] for b in BONES])
