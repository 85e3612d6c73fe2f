"""Which joints of a mocap skeleton (BVH, FBX, C3D-derived) are the capture skeleton's limbs.

Mocap libraries name their joints in many conventions, and one name can mean different joints
(``LeftShoulder`` is the collar in MotionBuilder's naming and the shoulder joint in Motion
Analysis'). So a skeleton is matched against whole tables (CONVENTIONS), and the table that
names the most of the 12 limb joints wins; for any other naming, the hierarchy's topology
decides (topology_map): two leg chains down from the root, a spine up, two arm chains off the
upper spine (collars optional), left and right from the rest offsets. The pelvis, spine and neck
are derived from the limbs (bvh.to_capture_joints), as core/model/body.py defines them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

#: the capture joints a mocap skeleton must name (the rest are derived from them)
LIMB_JOINTS = ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")


def _table(left: str, right: str, names: tuple[str, ...]) -> dict[str, str]:
    """{'l_shoulder': ..., 'r_ankle': ...} from the six limb names with ``{side}``."""
    return {f"{s}_{joint}": name.format(side=side) for s, side in (("l", left), ("r", right))
            for joint, name in zip(LIMB_JOINTS, names, strict=True)}  # fmt: skip


#: convention -> (capture limb joint -> the joint's name there, names only that convention has);
#: names are compared normalized (normalize_name): any case, namespaces ("mixamorig:") and
#: separators dropped, Rigify's "DEF-" and 3ds Max's "Bip01 " prefixes dropped
CONVENTIONS: dict[str, tuple[dict[str, str], tuple[str, ...]]] = {
    "MotionBuilder/HumanIK": (
        _table("Left", "Right", ("{side}Arm", "{side}ForeArm", "{side}Hand", "{side}UpLeg", "{side}Leg", "{side}Foot")),
        ("Reference", "LeftShoulder", "Spine1"),
    ),
    "Mixamo": (
        _table("Left", "Right", ("{side}Arm", "{side}ForeArm", "{side}Hand", "{side}UpLeg", "{side}Leg", "{side}Foot")),
        (),  # told apart by its "mixamorig:" namespace (skeleton_map)
    ),
    "CMU": (
        _table("Left", "Right", ("{side}Arm", "{side}ForeArm", "{side}Hand", "{side}UpLeg", "{side}Leg", "{side}Foot")),
        ("LHipJoint", "RHipJoint", "LowerBack", "Neck1"),
    ),
    "CMU ASF": (
        _table("l", "r", ("{side}humerus", "{side}radius", "{side}wrist", "{side}femur", "{side}tibia", "{side}foot")),
        ("lclavicle", "thorax", "lowerneck"),
    ),
    "Motion Analysis": (
        _table(
            "Left", "Right", ("{side}Shoulder", "{side}Elbow", "{side}Wrist", "{side}Hip", "{side}Knee", "{side}Ankle")
        ),  # fmt: skip
        ("LeftCollar", "Ab", "Chest"),
    ),
    "3ds Max Biped": (
        _table(
            "L", "R", ("{side} UpperArm", "{side} Forearm", "{side} Hand", "{side} Thigh", "{side} Calf", "{side} Foot")
        ),  # fmt: skip
        ("Pelvis", "L Clavicle", "L Toe0"),
    ),
    "Rokoko": (
        _table(
            "Left", "Right", ("{side}Arm", "{side}ForeArm", "{side}Hand", "{side}Thigh", "{side}Shin", "{side}Foot")
        ),
        ("Spine4", "LeftToe"),
    ),
    "Xsens MVN": (
        _table(
            "Left",
            "Right",
            ("{side}UpperArm", "{side}ForeArm", "{side}Hand", "{side}UpperLeg", "{side}LowerLeg", "{side}Foot"),
        ),  # fmt: skip
        ("L5", "T8", "LeftToe"),
    ),
    "Rigify DEF": (
        _table(
            ".L", ".R", ("upper_arm{side}", "forearm{side}", "hand{side}", "thigh{side}", "shin{side}", "foot{side}")
        ),
        ("DEF-spine", "DEF-spine.003"),
    ),
    "Unreal Engine": (
        _table(
            "_l", "_r", ("upperarm{side}", "lowerarm{side}", "hand{side}", "thigh{side}", "calf{side}", "foot{side}")
        ),
        ("spine_01", "clavicle_l", "ball_l"),
    ),
}


def normalize_name(name: str) -> str:
    """A joint name as CONVENTIONS compares it: lower case, no namespace ('mixamorig:'), no
    Rigify 'DEF-' or 3ds Max 'Bip01 ' / 'Bip001 ' prefix, no separators (space _ - .)."""
    name = re.sub(r"^.*:", "", name.strip()).lower()
    name = re.sub(r"^(def-|bip0*1[ _])", "", name)
    return re.sub(r"[ _.\-]", "", name)


@dataclass(frozen=True)
class SkeletonMap:
    """The capture limb joints' indices in a mocap skeleton ({'l_hip': 3, ...}; all 12) and
    how they were found: a CONVENTIONS name, or 'topology'."""

    joints: dict[str, int]
    method: str

    def describe(self) -> str:
        """One line for the user: which naming was used."""
        if self.method == "topology":
            return "joints found from the skeleton's hierarchy (no known naming)"
        return f"joints named as {self.method}"


def skeleton_map(names: list[str], parents: list[int], rest: np.ndarray) -> SkeletonMap:
    """The capture limbs in a skeleton of ``names``, ``parents`` (-1: a root) and rest joint
    positions ``rest`` (J, 3) (any units, Y or Z up): by the convention naming all 12 limbs (most
    of its own names on a tie), else by the hierarchy (topology_map). ValueError when neither finds a
    humanoid."""
    lookup = {}
    for i, name in enumerate(names):
        lookup.setdefault(normalize_name(name), i)
    mixamo = any(n.lower().startswith("mixamorig") for n in names)
    best = None
    for convention, (table, signature) in CONVENTIONS.items():
        found = {joint: lookup[normalize_name(name)] for joint, name in table.items() if normalize_name(name) in lookup}
        if len(found) < len(table):
            continue
        score = sum(normalize_name(s) in lookup for s in signature) + (10 if convention == "Mixamo" and mixamo else 0)
        if best is None or score > best[0]:
            best = (score, SkeletonMap(found, convention))
    if best is not None:
        return best[1]
    return topology_map(parents, rest)


def topology_map(parents: list[int], rest: np.ndarray) -> SkeletonMap:
    """The capture limbs from the hierarchy alone: the hips are the first joint below the root
    with three chains (two legs down, a spine up); the chest is where the spine branches into two
    arms and a neck; each limb's three joints are the chain's consecutive pair of longest bones
    (so a collar or a hip offset bone is skipped); left is +X of the body, taken from the toes'
    direction where the feet have toes (BVH and Blender characters face +Z / -Y, left +X).
    ValueError naming what is missing."""
    rest = np.asarray(rest, float)
    children: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    roots = [j for j, p in enumerate(parents) if p < 0]
    if not roots:
        raise ValueError("no humanoid skeleton: the hierarchy has no root joint")
    hips = roots[0]
    while len(children[hips]) == 1:  # a "Reference" / "Bip01" node above the pelvis
        hips = children[hips][0]
    if len(children[hips]) < 3:
        raise ValueError("no humanoid skeleton: no joint has two legs and a spine below it")
    chains = [_longest_chain(children, c) for c in children[hips]]
    spine_index = int(np.argmax([_has_branch(children, chain) for chain in chains]))
    chest = next((j for j in chains[spine_index] if len(children[j]) >= 3), None)
    if chest is None:
        raise ValueError("no humanoid skeleton: no spine branches into two arms and a neck")
    up = rest[chest] - rest[hips]
    up /= max(np.linalg.norm(up), 1e-12)
    ends = np.array([rest[chain[-1]] - rest[hips] for chain in chains])
    legs = sorted((i for i in range(len(chains)) if i != spine_index), key=lambda i: ends[i] @ up)[:2]
    if any(ends[i] @ up >= 0 for i in legs):
        raise ValueError("no humanoid skeleton: fewer than two chains go down from the hips")
    arm_chains = [_longest_chain(children, c) for c in children[chest]]
    arm_dir = [rest[ch[-1]] - rest[chest] for ch in arm_chains]
    arms = sorted(range(len(arm_chains)), key=lambda i: abs(arm_dir[i] @ up) / max(np.linalg.norm(arm_dir[i]), 1e-12))
    arms = arms[:2]  # the neck points up, the arms out (A- or T-pose)
    leg_chains = [[hips, *chains[i]] for i in legs]
    leg_joints = [_limb(rest, c) for c in leg_chains]
    arm_joints = [_limb(rest, [chest, *arm_chains[i]]) for i in arms]
    left = _left_axis(rest, up, leg_chains, leg_joints)
    joints: dict[str, int] = {}
    for names, found in ((("hip", "knee", "ankle"), leg_joints), (("shoulder", "elbow", "wrist"), arm_joints)):
        a, b = found
        if (rest[a[0]] - rest[b[0]]) @ left < 0:
            a, b = b, a
        if abs((rest[a[0]] - rest[b[0]]) @ left) < 1e-9:
            raise ValueError("no humanoid skeleton: left and right limbs sit at the same place in the rest pose")
        joints |= {f"l_{n}": j for n, j in zip(names, a, strict=True)} | {
            f"r_{n}": j for n, j in zip(names, b, strict=True)
        }
    return SkeletonMap(joints, "topology")


def _longest_chain(children: list[list[int]], start: int) -> list[int]:
    """The joints from ``start`` down to its deepest descendant, following the deepest child."""

    def depth(j: int) -> int:
        return 1 + max((depth(c) for c in children[j]), default=0)

    chain = [start]
    while children[chain[-1]]:
        chain.append(max(children[chain[-1]], key=depth))
    return chain


def _has_branch(children: list[list[int]], chain: list[int]) -> int:
    """How many joints of ``chain`` have three or more children (the chest: two arms and a neck)."""
    return sum(len(children[j]) >= 3 for j in chain)


def _limb(rest: np.ndarray, chain: list[int]) -> tuple[int, int, int]:
    """(root, middle, end) of a limb chain (its parent joint first): the consecutive pair of
    bones whose shorter is the longest, among the chain's first three starts (a collar or a hip
    offset bone is skipped; hands and toes lie beyond)."""
    if len(chain) < 4:
        raise ValueError("no humanoid skeleton: a limb chain has fewer than three joints")
    length = np.linalg.norm(np.diff(rest[chain], axis=0), axis=1)  # bone k: chain[k] -> chain[k + 1]
    starts = range(1, min(3, len(chain) - 2) + 1)  # the joint after the parent, or one further
    k = max(starts, key=lambda s: min(length[s], length[s + 1]) if s + 1 < len(length) else -1.0)
    return chain[k], chain[k + 1], chain[k + 2]


def _left_axis(rest: np.ndarray, up: np.ndarray, leg_chains: list[list[int]], leg_joints) -> np.ndarray:
    """The body's left (3,): up x forward, forward being the feet's toes (the joints after the
    ankles) where both have them, else the BVH / Blender convention, +X."""
    forward = np.zeros(3)
    for chain, (_, _, ankle) in zip(leg_chains, leg_joints, strict=True):
        after = chain.index(ankle) + 1
        if after >= len(chain):
            return np.array([1.0, 0.0, 0.0])
        forward += rest[chain[after]] - rest[ankle]
    forward -= (forward @ up) * up
    if np.linalg.norm(forward) < 1e-9:
        return np.array([1.0, 0.0, 0.0])
    return np.cross(up, forward / np.linalg.norm(forward))
