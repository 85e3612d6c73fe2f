"""A capture retargeted onto an animator's armature, bone by bone in world space (no Blender:
blender/retarget.py reads the armature and writes the keys; the maths here is testable alone).

The capture gives each of its 15 bones a world rotation per frame (the rotation from its rest
in our armature to its pose in Blender's world, the capture placed on the ground plane as
capture.blend places it). Each target bone that a bone map (rigging/bone_map.py) sends a
capture joint to takes that same world rotation, after

- the *facing* F: the target's rest body frame (left from the hips and shoulders, up from the
  hips to the chest) against ours, so a rig that faces +Y or lies in a Y-up armature space
  moves as its own character would;
- a per-joint *rest alignment* S_j, the smallest rotation turning the target's rest limb onto
  ours (T- vs A-pose, a bent knee), measured between the joints' heads so that bone rolls,
  reversed hip bones or a root bone that points backwards do not matter; hands and feet keep
  their rest angle to the forearm and shin (S of the parent). On our own armature made by Rig
  Template, S_j comes exactly from the stored rest-to-scan rotations instead;
- chains: a joint sent to several bones (Mixamo's Spine and Spine1) shares its rotation
  relative to its parent among them, evenly.

The pose-bone rotations then follow from the target's own hierarchy and rest (Blender's
``matrix_basis`` = (parent rest⁻¹ · rest)⁻¹ · parent pose⁻¹ · pose); bones between the mapped
ones stay at rest. Root motion goes onto the map's root bone, scaled by the ratio of the legs'
lengths, on the target's own ground.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.detect.fingers import CURL_LIMITS, DRIVEN_CURLS, FINGERS, flexion_axes, palm_direction, signed_bends
from ..core.model.blender_space import BODY_TO_BLENDER
from ..core.model.camera import CV_TO_BLENDER_CAMERA, camera_to_blender_world
from ..core.model.skeleton import (
    JOINT_INDEX,
    JOINT_NAMES,
    NUM_JOINTS,
    PARENTS,
    hemisphere_continuous,
    minimal_rotations,
    quat_to_rotmat,
    rotation_from_covariance,
    rotmat_to_quat,
    rotmat_to_rotvec,
    rotvec_to_rotmat,
)
from .bone_map import BoneMap

#: each joint -> the child joint its limb points to (the bone's direction at rest and in S_j)
ALONG = {"pelvis": "spine", "spine": "neck", "l_shoulder": "l_elbow", "l_elbow": "l_wrist",
         "r_shoulder": "r_elbow", "r_elbow": "r_wrist", "l_hip": "l_knee", "l_knee": "l_ankle",
         "r_hip": "r_knee", "r_knee": "r_ankle"}  # fmt: skip
#: joints whose rest alignment is their parent's: no keypoint fixes their direction
END_JOINTS = ("l_wrist", "r_wrist", "l_ankle", "r_ankle")
#: the capture's bones whose direction both skeletons define by the same two joints (the proof
#: of a retarget measures them; neck -> shoulder and pelvis -> hip depend on where a rig puts
#: its chest and hip bones)
LIMB_AND_SPINE_BONES = tuple(ALONG.items())


@dataclass
class ArmatureRest:
    """A target armature at rest. names (B,); parents (B,) index or -1; matrices (B, 4, 4) each
    bone's rest in armature space (Blender's ``Bone.matrix_local``: Y along the bone, metres);
    tails (B, 3); inherit_rotation (B,) bool. Parents come before their children, as in
    Blender's ``Armature.bones``."""

    names: list[str]
    parents: np.ndarray
    matrices: np.ndarray
    tails: np.ndarray
    inherit_rotation: np.ndarray

    def __post_init__(self):
        self.parents = np.asarray(self.parents, int)
        self.matrices = np.asarray(self.matrices, float)
        self.tails = np.asarray(self.tails, float)
        self.inherit_rotation = np.asarray(self.inherit_rotation, bool)
        if (self.parents >= np.arange(len(self.parents))).any():
            raise ValueError("an armature's bones must come after their parents")
        self._index = {n: i for i, n in enumerate(self.names)}

    @property
    def heads(self) -> np.ndarray:
        return self.matrices[:, :3, 3]

    def index(self, name: str) -> int:
        return self._index[name]

    @classmethod
    def from_bones(cls, bones: list[tuple[str, str | None, tuple, tuple, float]]) -> ArmatureRest:
        """From rows (name, parent name or None, head (3,), tail (3,), roll radians), parents
        before children, the way Blender builds ``matrix_local`` from an edit bone."""
        names = [b[0] for b in bones]
        index = {n: i for i, n in enumerate(names)}
        mats = np.array([bone_matrix(np.asarray(h, float), np.asarray(t, float), r) for _, _, h, t, r in bones])
        parents = [index[p] if p is not None else -1 for _, p, *_ in bones]
        return cls(names, parents, mats, np.array([b[3] for b in bones], float), np.ones(len(bones), bool))


def bone_matrix(head: np.ndarray, tail: np.ndarray, roll: float) -> np.ndarray:
    """(4, 4) Blender's rest matrix of a bone from head to tail with ``roll`` (radians): the
    smallest rotation turning +Y onto the bone, then the roll about it (vec_roll_to_mat3)."""
    y = (tail - head) / np.linalg.norm(tail - head)
    if y[1] < -1 + 1e-9:  # pointing straight down -Y: Blender turns half a turn about Z
        swing = np.diag([-1.0, -1.0, 1.0])
    else:
        swing = minimal_rotations(np.array([0.0, 1.0, 0.0]), y[None])[0]
    c, s = np.cos(roll), np.sin(roll)
    roll_y = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    out = np.eye(4)
    out[:3, :3] = swing @ roll_y
    out[:3, 3] = head
    return out


@dataclass
class SourceMotion:
    """The capture in Blender's world. rotations (T, 15, 3, 3): each bone from its rest in our
    armature space to its pose in the world; joints (T, 15, 3) m; rest_joints (15, 3) our
    armature space; foot_height: the template's ankles above its soles at rest (m);
    camera_matrix (4, 4): the capture camera's Blender matrix_world in that world."""

    rotations: np.ndarray
    joints: np.ndarray
    rest_joints: np.ndarray
    foot_height: float
    camera_matrix: np.ndarray
    #: (T, 2, 5, 3) radians, --hands' finger curls (core/detect/fingers.py), or None
    finger_curls: np.ndarray | None = None


def source_motion(motion, camera_matrix: np.ndarray, foot_height: float) -> SourceMotion:
    """A core.io.motion.Motion seen by the capture camera at ``camera_matrix`` (4, 4 Blender
    matrix_world, from core.model.blender_space.ground_camera_matrix)."""
    pos, glob = motion.skeleton.forward(quat_to_rotmat(motion.quats), motion.root_t)
    world_from_cam = np.asarray(camera_matrix, float)[:3, :3] @ CV_TO_BLENDER_CAMERA
    rotations = world_from_cam @ glob @ BODY_TO_BLENDER.T
    return SourceMotion(
        rotations,
        camera_to_blender_world(pos, camera_matrix),
        np.asarray(motion.rest_joints, float) @ BODY_TO_BLENDER.T,
        float(foot_height),
        np.asarray(camera_matrix, float),
        motion.extras.get("finger_curls"),
    )


@dataclass
class Retargeted:
    """The keys for a target armature. bones (K,): the driven bones, parents first; quats
    (T, K, 4) wxyz their ``rotation_quaternion``; root and root_location (T, 3): the root
    bone's ``location``; at_rest: bones between driven ones whose pose must be the rest;
    placement (4, 4): the similarity from the capture's Blender world to the target's armature
    space (x -> scale · R x + t); camera_matrix (4, 4): the capture camera carried there, its
    scale taken out (scaling a scene and its camera together leaves the image as it was);
    scale: the legs' length ratio."""

    bones: list[str]
    quats: np.ndarray
    root: str
    root_location: np.ndarray
    at_rest: list[str]
    placement: np.ndarray
    camera_matrix: np.ndarray
    scale: float
    properties: dict[str, dict[str, float]] = field(default_factory=dict)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _body_frame(joints: dict[str, np.ndarray]) -> np.ndarray:
    """(3, 3) columns left, up, forward of a rest skeleton from its hips, shoulders and spine."""
    lateral = [joints[f"l_{k}"] - joints[f"r_{k}"] for k in ("hip", "shoulder") if f"l_{k}" in joints]
    if not lateral or "pelvis" not in joints or not ({"neck", "spine"} & set(joints)):
        raise ValueError("the bone map must drive the pelvis, the spine or neck, and both hips or shoulders")
    left = _unit(sum(_unit(v) for v in lateral))
    up = (joints["neck"] if "neck" in joints else joints["spine"]) - joints["pelvis"]
    up = _unit(up - left * (up @ left))
    return np.stack([left, up, np.cross(left, up)], axis=1)


def _source_rest_directions(rest: np.ndarray) -> np.ndarray:
    """(15, 3) unit rest directions of our bones in our armature space (end joints: unused)."""
    out = np.zeros((NUM_JOINTS, 3))
    for j, name in enumerate(JOINT_NAMES):
        if name in ALONG:
            out[j] = rest[JOINT_INDEX[ALONG[name]]] - rest[j]
        elif name == "neck":
            out[j] = BODY_TO_BLENDER @ np.array([0.0, 1.0, 0.0])
    return _unit(out)


def _leg_length(joints: dict[str, np.ndarray]) -> float | None:
    """Hip to knee to ankle (m), both legs' mean; None without a whole leg."""
    legs = []
    for s in "lr":
        if all(f"{s}_{k}" in joints for k in ("hip", "knee", "ankle")):
            hip, knee, ankle = (joints[f"{s}_{k}"] for k in ("hip", "knee", "ankle"))
            legs.append(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))
    return float(np.mean(legs)) if legs else None


def scan_rest_alignment(rest_to_scan_quats: np.ndarray, rest_joints: np.ndarray) -> np.ndarray:
    """(15, 3, 3) S_j for our armature whose rest is a scan's pose: the rotation from each
    bone's scan-pose rest back to the canonical rest, in armature space. rest_to_scan_quats
    (15, 4) wxyz local (body frame); rest_joints (15, 3) the canonical rest, body frame."""
    from ..core.model.skeleton import Skeleton

    _, glob = Skeleton(np.asarray(rest_joints, float)).forward(quat_to_rotmat(rest_to_scan_quats), np.zeros(3))
    A = BODY_TO_BLENDER
    return np.swapaxes(A @ glob @ A.T, -1, -2)


def retarget(
    source: SourceMotion, rest: ArmatureRest, bone_map: BoneMap, rest_alignment: np.ndarray | None = None
) -> Retargeted:
    """The target's keys for ``source`` (see the module docstring). ``bone_map`` must be
    resolved against this armature (bone_map.resolve_bone_map). ``rest_alignment`` (15, 3, 3):
    exact S_j (scan_rest_alignment) for our own armature, whose facing is then ours."""
    chains = {j: bone_map.joints.get(j, []) for j in JOINT_NAMES}
    mapped = [j for j in JOINT_NAMES if chains[j]]
    target_joint = {j: rest.heads[rest.index(chains[j][0])] for j in mapped}
    source_joint = {j: source.rest_joints[JOINT_INDEX[j]] for j in JOINT_NAMES}
    if rest_alignment is not None:
        F, S = np.eye(3), np.asarray(rest_alignment, float)
    else:
        F = _body_frame(target_joint) @ _body_frame({j: source_joint[j] for j in mapped}).T
        S = _rest_alignments(source, rest, chains, target_joint, F)
    desired = _desired_rotations(F @ source.rotations @ F.T, rest, chains, target_joint, S)
    bones, quats, order = _bone_keys(rest, desired, len(source.rotations))
    scale, placement, root_location = _root_motion(source, rest, bone_map, (target_joint, source_joint), F)
    at_rest = [rest.names[b] for b in order if rest.names[b] not in desired]
    if source.finger_curls is not None and bone_map.fingers:
        fingers = finger_rotations(rest, bone_map, source.finger_curls)
        bones += list(fingers)
        quats = np.concatenate([quats, np.stack(list(fingers.values()), axis=1)], axis=1) if fingers else quats
    return Retargeted(bones, quats, bone_map.root, root_location, at_rest, placement,
                      _without_scale(placement @ source.camera_matrix), scale, dict(bone_map.properties))  # fmt: skip


def _rest_alignments(source: SourceMotion, rest: ArmatureRest, chains: dict, target_joint: dict, F) -> np.ndarray:
    """S_j (15, 3, 3): the rotation taking each source bone's rest direction (in the target's
    frame, ``F``) onto its target chain's; hands and feet keep their parent's."""
    heads, tails = rest.heads, rest.tails
    src_dirs = _source_rest_directions(source.rest_joints) @ F.T
    S = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)).copy()
    for j in (j for j in JOINT_NAMES if chains[j]):
        first, last = rest.index(chains[j][0]), rest.index(chains[j][-1])
        child = ALONG.get(j)
        if child is not None and chains[child]:
            u = target_joint[child] - heads[first]
        elif j in ALONG or j == "neck":
            u = tails[last] - heads[first]
        else:
            continue
        S[JOINT_INDEX[j]] = minimal_rotations(_unit(u), src_dirs[JOINT_INDEX[j]][None])[0]
    for j in END_JOINTS:  # the parent's alignment: hands and feet keep their rest angle
        S[JOINT_INDEX[j]] = S[PARENTS[JOINT_INDEX[j]]]
    return S


def _desired_rotations(D: np.ndarray, rest: ArmatureRest, chains: dict, target_joint: dict, S) -> dict:
    """bone -> (T, 3, 3) pose rotation in armature space, from the world deltas ``D`` (T, 15, 3,
    3) in the target's armature space: a joint's rotation shared along its chain of bones."""
    heads = rest.heads
    desired: dict[str, np.ndarray] = {}
    for j in (j for j in JOINT_NAMES if chains[j]):
        ji = JOINT_INDEX[j]
        chain = chains[j]
        parent = PARENTS[ji]
        if len(chain) == 1 or parent < 0:
            shares = [D[:, ji]] * len(chain)
        else:
            local = rotmat_to_rotvec(np.swapaxes(D[:, parent], -1, -2) @ D[:, ji])
            shares = [D[:, parent] @ rotvec_to_rotmat(local * (k + 1) / len(chain)) for k in range(len(chain))]
        child = ALONG.get(j)
        if len(shares) > 1 and child is not None and chains[child]:
            # the shared chain ends where the joint's own rotation would put it: one swing for all
            points = [heads[rest.index(b)] for b in chain] + [target_joint[child]]
            reached = sum(share @ S[ji] @ (b - a) for share, a, b in zip(shares, points[:-1], points[1:], strict=False))
            wanted = D[:, ji] @ S[ji] @ (points[-1] - points[0])
            correction = minimal_rotations(_unit(reached), _unit(wanted))
            shares = [correction @ share for share in shares]
        for bone, share in zip(chain, shares, strict=False):
            desired[bone] = share @ S[ji] @ rest.matrices[rest.index(bone), :3, :3]
    return desired


def _bone_keys(rest: ArmatureRest, desired: dict, T: int) -> tuple[list[str], np.ndarray, list[int]]:
    """The driven bones' local rotations (T, B, 4) wxyz, hemisphere-continuous: (their names, the
    quaternions, every bone needed, driven or an ancestor, in hierarchy order)."""
    needed: set[int] = set()
    for bone in desired:
        b = rest.index(bone)
        while b >= 0 and b not in needed:
            needed.add(b)
            b = rest.parents[b]
    order = sorted(needed)  # parents first (ArmatureRest)
    R = rest.matrices[:, :3, :3]
    pose: dict[int, np.ndarray] = {}
    basis: dict[str, np.ndarray] = {}
    for b in order:
        name, p = rest.names[b], rest.parents[b]
        inherit = p >= 0 and rest.inherit_rotation[b]
        if name in desired:
            pose[b] = desired[name]
            frame = pose[p] @ (R[p].T @ R[b]) if inherit else R[b]
            basis[name] = np.swapaxes(frame, -1, -2) @ pose[b]
        else:
            pose[b] = pose[p] @ (R[p].T @ R[b]) if inherit else np.broadcast_to(R[b], (T, 3, 3))
    bones = [rest.names[b] for b in order if rest.names[b] in desired]
    return bones, hemisphere_continuous(rotmat_to_quat(np.stack([basis[n] for n in bones], axis=1))), order


def _root_motion(source: SourceMotion, rest: ArmatureRest, bone_map: BoneMap, joints, F):
    """The capture's pelvis, scaled by the legs, on the target's ground: (scale, placement (4, 4),
    the root bone's location (T, 3)); ``joints`` = (the target's, the source's rest joints)."""
    target_joint, source_joint = joints
    mapped = [j for j in JOINT_NAMES if j in target_joint]
    src_leg = _leg_length({j: source_joint[j] for j in mapped})
    tgt_leg = _leg_length(target_joint)
    scale = tgt_leg / src_leg if src_leg and tgt_leg else 1.0
    up = F @ np.array([0.0, 0.0, 1.0])
    ankles = [target_joint[a] for a in ("l_ankle", "r_ankle") if a in target_joint]
    pelvis = target_joint["pelvis"]
    if ankles:
        ground = min(a @ up for a in ankles) - scale * source.foot_height
    else:
        ground = pelvis @ up - scale * (source_joint["pelvis"][2] - source_joint["l_ankle"][2] + source.foot_height)
    offset = pelvis - (pelvis @ up - ground) * up
    placement = np.eye(4)
    placement[:3, :3] = scale * F
    placement[:3, 3] = offset
    pelvis_path = offset + scale * source.joints[:, JOINT_INDEX["pelvis"]] @ F.T
    R_root = rest.matrices[rest.index(bone_map.root), :3, :3]
    return scale, placement, (pelvis_path - pelvis) @ R_root  # R_root^T (x - head), row-vector form


def _finger_chains(rest: ArmatureRest, bone_map: BoneMap, side: str) -> np.ndarray | None:
    """(5, 5, 3) the rig's hand head and each finger's three heads and last tail at rest
    (core/detect/fingers.py's chains), or None unless the hand and all five fingers are mapped."""
    wrist = bone_map.joints.get(f"{side}_wrist")
    chains = [bone_map.fingers.get(f"{side}_{f}") for f in FINGERS]
    if not wrist or not all(chains):
        return None
    hand = rest.heads[rest.index(wrist[-1])]
    out = []
    for chain in chains:
        idx = [rest.index(b) for b in chain]
        out.append([hand, *rest.heads[idx], rest.tails[idx[-1]]])
    return np.array(out)


def finger_rotations(rest: ArmatureRest, bone_map: BoneMap, curls: np.ndarray) -> dict[str, np.ndarray]:
    """Pose-bone rotations {bone: (T, 4) wxyz} of the map's finger bones for curls (T, 2, 5, 3)
    radians (core/detect/fingers.py): each bone turns, relative to its parent, about its finger's
    flexion axis (from the rig's rest hand, as core.detect.fingers.finger_curls takes it from
    mediapipe's) by its joint's curl less the rig's own rest bend there, so the rig's fingers
    bend as the captured ones whatever their rest. Joints the capture does not drive (the
    thumb's CMC) and hands without all five fingers mapped stay at rest."""
    curls = np.clip(np.asarray(curls, float), *CURL_LIMITS)
    out: dict[str, np.ndarray] = {}
    for s, side in enumerate(("l", "r")):
        chains = _finger_chains(rest, bone_map, side)
        if chains is None:
            continue
        palm = palm_direction(chains[1, 1] - chains[1, 0], chains[4, 1] - chains[4, 0], side)
        axes = flexion_axes(chains, palm)
        rest_bends = signed_bends(chains, axes)
        for f, finger in enumerate(FINGERS):
            for k, bone in enumerate(bone_map.fingers[f"{side}_{finger}"]):
                if not DRIVEN_CURLS[finger][k]:
                    continue
                delta = curls[:, s, f, k] - rest_bends[f, k]
                local_axis = rest.matrices[rest.index(bone), :3, :3].T @ axes[f]
                out[bone] = np.concatenate([np.cos(delta / 2)[:, None], np.sin(delta / 2)[:, None] * local_axis], 1)
    return out


def _without_scale(matrix: np.ndarray) -> np.ndarray:
    """A (4, 4) similarity with its rotation's columns made unit length."""
    out = np.array(matrix, float)
    out[:3, :3] /= np.linalg.norm(out[:3, :3], axis=0, keepdims=True)
    return out


def evaluate_pose(rest: ArmatureRest, basis: dict[str, np.ndarray], root: str, root_location: np.ndarray):
    """Forward kinematics of a plain armature (no constraints), as Blender evaluates it:
    pose-bone rotations ``basis`` {bone: (T, 3, 3)} (missing: rest) and the root bone's
    location (T, 3) -> heads (T, B, 3) and rotations (T, B, 3, 3) in armature space.
    Pose = parent pose · (parent rest⁻¹ · rest) · basis, as 4 x 4 matrices."""
    T = len(root_location)
    poses = np.zeros((T, len(rest.names), 4, 4))
    for b, name in enumerate(rest.names):  # parents come first in an armature's bone list
        local = np.broadcast_to(np.eye(4), (T, 4, 4)).copy()
        if name in basis:
            local[:, :3, :3] = basis[name]
        if name == root:
            local[:, :3, 3] = root_location
        p = rest.parents[b]
        if p < 0:
            poses[:, b] = rest.matrices[b] @ local
        else:
            frame = poses[:, p] @ (np.linalg.inv(rest.matrices[p]) @ rest.matrices[b])
            if not rest.inherit_rotation[b]:
                frame[:, :3, :3] = rest.matrices[b, :3, :3]
            poses[:, b] = frame @ local
    return poses[..., :3, 3], poses[..., :3, :3]


def joints_of(bone_map: BoneMap, rest: ArmatureRest, heads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The capture's joints as a target realizes them: (T, 15, 3) the head of each joint's first
    bone (NaN where unmapped) from the target's posed heads (T, B, 3), and the mapped mask (15,)."""
    out = np.full((len(heads), NUM_JOINTS, 3), np.nan)
    mask = np.zeros(NUM_JOINTS, bool)
    for j, name in enumerate(JOINT_NAMES):
        chain = bone_map.joints.get(name)
        if chain:
            out[:, j] = heads[:, rest.index(chain[0])]
            mask[j] = True
    return out, mask


def direction_errors(target_joints: np.ndarray, source_joints: np.ndarray, bones=LIMB_AND_SPINE_BONES) -> np.ndarray:
    """(T, len(bones)) degrees: the angle between each bone's direction on the target and on
    the capture, after one rigid rotation per frame aligning the target's joints (T, 15, 3)
    onto the capture's (T, 15, 3; any frame, e.g. the camera's). Unmapped joints are NaN and
    left out of the alignment; bones with an unmapped end give NaN."""
    valid = ~np.isnan(target_joints).any(axis=(0, 2))
    a = target_joints[:, valid] - target_joints[:, valid].mean(axis=1, keepdims=True)
    b = source_joints[:, valid] - source_joints[:, valid].mean(axis=1, keepdims=True)
    rot = rotation_from_covariance(np.einsum("tja,tjb->tab", a, b))  # target -> capture
    aligned = np.einsum("tab,tjb->tja", rot, target_joints)
    out = np.full((len(target_joints), len(bones)), np.nan)
    for k, (p, c) in enumerate(bones):
        i, j = JOINT_INDEX[p], JOINT_INDEX[c]
        if valid[i] and valid[j]:
            u = _unit(aligned[:, j] - aligned[:, i])
            v = _unit(source_joints[:, j] - source_joints[:, i])
            out[:, k] = np.degrees(np.arccos(np.clip(np.sum(u * v, axis=-1), -1.0, 1.0)))
    return out
