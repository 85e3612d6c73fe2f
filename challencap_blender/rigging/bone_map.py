"""Which bones of an animator's armature the capture's 15 joints drive (issue 15, groundwork for
the retarget bake; no Blender here, so it is testable and shared by the CLI and the panel).

A bone map sends each capture joint (core.model.skeleton.JOINT_NAMES) to a chain of target bones that
share its rotation (e.g. our one ``spine`` joint onto Mixamo's Spine and Spine1), or to none (the
bone stays as the animator left it), and names the bone that carries the root motion. Presets
cover our own armature, Rigify's generated rig (its FK controls, so the animator keeps editing
with the controls Rigify shows; the DEF bones follow them), Mixamo and Unreal's mannequin;
``auto`` picks the preset whose bones the armature has most of. Custom maps are JSON.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field
from pathlib import Path

from ..core.model.skeleton import JOINT_NAMES

FORMAT = "challencap-bone-map/1"
FINGER_NAMES = ("thumb", "index", "middle", "ring", "pinky")  # core.detect.fingers.FINGERS
FINGER_KEYS = tuple(f"{s}_{f}" for s in "lr" for f in FINGER_NAMES)


def _sided(table: dict[str, list[str]], left: str, right: str) -> dict[str, list[str]]:
    """Expand ``{side}`` in a table of the left joints' bones into both sides' joints."""
    out = {}
    for joint, bones in table.items():
        if joint.startswith("x_"):
            out["l_" + joint[2:]] = [b.format(side=left) for b in bones]
            out["r_" + joint[2:]] = [b.format(side=right) for b in bones]
        else:
            out[joint] = bones
    return out


_LIMBS = ("x_shoulder", "x_elbow", "x_wrist", "x_hip", "x_knee", "x_ankle")

#: preset name -> (joint -> bone chain, root-motion bone)
PRESETS: dict[str, tuple[dict[str, list[str]], str]] = {
    "ours": (
        _sided(
            {"pelvis": ["pelvis"], "spine": ["spine"], "neck": ["neck"]}
            | dict(
                zip(
                    _LIMBS,
                    [
                        ["upper_arm{side}"],
                        ["forearm{side}"],
                        ["hand{side}"],
                        ["thigh{side}"],
                        ["shin{side}"],
                        ["foot{side}"],
                    ],
                    strict=False,
                )
            ),  # fmt: skip
            ".L",
            ".R",
        ),
        "pelvis",
    ),
    "rigify": (
        _sided(
            {"pelvis": ["torso"], "spine": ["spine_fk.002"], "neck": ["spine_fk.003"]}
            | dict(
                zip(
                    _LIMBS,
                    [
                        ["upper_arm_fk{side}"],
                        ["forearm_fk{side}"],
                        ["hand_fk{side}"],
                        ["thigh_fk{side}"],
                        ["shin_fk{side}"],
                        ["foot_fk{side}"],
                    ],
                    strict=False,
                )
            ),  # fmt: skip
            ".L",
            ".R",
        ),
        "torso",
    ),
    "mixamo": (
        _sided(
            {
                "pelvis": ["mixamorig:Hips"],
                "spine": ["mixamorig:Spine", "mixamorig:Spine1"],
                "neck": ["mixamorig:Spine2"],
            }  # fmt: skip
            | dict(
                zip(
                    _LIMBS,
                    [
                        ["mixamorig:{side}Arm"],
                        ["mixamorig:{side}ForeArm"],
                        ["mixamorig:{side}Hand"],
                        ["mixamorig:{side}UpLeg"],
                        ["mixamorig:{side}Leg"],
                        ["mixamorig:{side}Foot"],
                    ],
                    strict=False,
                )
            ),  # fmt: skip
            "Left",
            "Right",
        ),
        "mixamorig:Hips",
    ),
    "ue5": (
        _sided(
            {"pelvis": ["pelvis"], "spine": ["spine_01", "spine_02", "spine_03"], "neck": ["spine_04", "spine_05"]}
            | dict(
                zip(
                    _LIMBS,
                    [
                        ["upperarm{side}"],
                        ["lowerarm{side}"],
                        ["hand{side}"],
                        ["thigh{side}"],
                        ["calf{side}"],
                        ["foot{side}"],
                    ],
                    strict=False,
                )
            ),  # fmt: skip
            "_l",
            "_r",
        ),
        "pelvis",
    ),
}


#: per preset, each finger's three bones from the palm out (core/detect/fingers.py's curl joints: the
#: bend at each bone's head), left side with {side}; the thumb's first bone (its metacarpal)
#: is not driven (fingers.DRIVEN_CURLS)
_FINGER_TABLES: dict[str, tuple[dict[str, list[str]], str, str]] = {
    "rigify": (
        {"thumb": ["thumb.0{k}{side}"]} | {f: [f"f_{f}.0{{k}}{{side}}"] for f in ("index", "middle", "ring", "pinky")},
        ".L",
        ".R",
    ),
    "mixamo": (
        {f: [f"mixamorig:{{side}}Hand{f.title()}{{k}}"] for f in ("thumb", "index", "middle", "ring", "pinky")},
        "Left",
        "Right",
    ),
    "ue5": ({f: [f"{f}_0{{k}}{{side}}"] for f in ("thumb", "index", "middle", "ring", "pinky")}, "_l", "_r"),
}


def _finger_preset(name: str) -> dict[str, list[str]]:
    """{'l_index': [three bones], ...} of a preset (empty for one without fingers)."""
    if name not in _FINGER_TABLES:
        return {}
    table, left, right = _FINGER_TABLES[name]
    return {
        f"{s}_{finger}": [pattern[0].format(k=k, side=side) for k in (1, 2, 3)]
        for finger, pattern in table.items()
        for s, side in (("l", left), ("r", right))
    }


#: custom properties a preset sets on the armature while it bakes (Rigify: the limbs in FK, so
#: the deforming bones follow the FK controls the bake keys)
PRESET_PROPERTIES: dict[str, dict[str, dict[str, float]]] = {
    "rigify": {f"{limb}_parent.{side}": {"IK_FK": 1.0} for limb in ("upper_arm", "thigh") for side in "LR"},
}


@dataclass
class BoneMap:
    """joints: capture joint -> target bone chain (empty: not driven); root: the bone that takes
    the root motion; name: where it came from (a preset's name, or a file); properties: custom
    properties {bone: {name: value}} the bake sets and keys (Rigify's IK/FK switches)."""

    joints: dict[str, list[str]]
    root: str
    name: str = "custom"
    missing: list[str] = field(default_factory=list)  # bones the map names that the armature lacks
    properties: dict[str, dict[str, float]] = field(default_factory=dict)
    #: 'l_index' ... 'r_pinky' -> the finger's three bones from the palm out (--hands' curls)
    fingers: dict[str, list[str]] = field(default_factory=dict)

    def bones(self) -> list[str]:
        """Every bone the map drives (the root first)."""
        out = [self.root]
        for chain in self.joints.values():
            out += [b for b in chain if b not in out]
        return out

    def to_json(self) -> dict:
        out = {"format": FORMAT, "name": self.name, "root": self.root, "joints": self.joints}
        out |= {"properties": self.properties} if self.properties else {}
        return out | ({"fingers": self.fingers} if self.fingers else {})

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")


def preset(name: str) -> BoneMap:
    """A copy of a preset map ('ours', 'rigify', 'mixamo', 'ue5')."""
    if name not in PRESETS:
        raise ValueError(f"unknown bone map {name!r}: one of auto, {', '.join(PRESETS)}, or a .json file")
    joints, root = PRESETS[name]
    properties = {bone: dict(values) for bone, values in PRESET_PROPERTIES.get(name, {}).items()}
    return BoneMap(
        {j: list(joints.get(j, [])) for j in JOINT_NAMES},
        root,
        name,
        properties=properties,
        fingers=_finger_preset(name),
    )


def load_bone_map(path: str | Path) -> BoneMap:
    """A custom map saved by BoneMap.save (or written by hand: joints may be left out)."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable bone map ({exc})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ValueError(f"{path}: not a ChallenCap bone map ({FORMAT})")
    unknown = set(d.get("joints", {})) - set(JOINT_NAMES)
    if unknown:
        raise ValueError(
            f"{path}: unknown capture joints {', '.join(sorted(unknown))} (known: {', '.join(JOINT_NAMES)})"
        )
    joints = {j: [str(b) for b in d.get("joints", {}).get(j, [])] for j in JOINT_NAMES}
    try:
        properties = {str(b): {str(k): float(v) for k, v in p.items()} for b, p in d.get("properties", {}).items()}
    except (AttributeError, TypeError, ValueError):
        raise ValueError(f"{path}: 'properties' must map bone -> {{property: number}}") from None
    fingers = d.get("fingers", {})
    if not isinstance(fingers, dict) or any(
        k not in FINGER_KEYS or not isinstance(v, list) or len(v) != 3 for k, v in fingers.items()
    ):
        raise ValueError(f"{path}: 'fingers' must map {', '.join(FINGER_KEYS[:2])}, ... to three bones each")
    fingers = {k: [str(b) for b in v] for k, v in fingers.items()}
    return BoneMap(
        joints, str(d.get("root") or ""), d.get("name", Path(path).stem), properties=properties, fingers=fingers
    )


def detect_preset(bone_names) -> str | None:
    """The preset whose bones the armature (its bone names) has most of, if it has at least
    three quarters of them; None for an armature no preset recognises."""
    names = set(bone_names)
    best, share = None, 0.0
    for key in PRESETS:
        wanted = preset(key).bones()
        found = sum(b in names for b in wanted) / len(wanted)
        if found > share:
            best, share = key, found
    return best if share >= 0.75 else None


def resolve_bone_map(spec: str | BoneMap, bone_names) -> BoneMap:
    """The map for an armature with these bone names: ``spec`` is 'auto', a preset's name, a
    .json file or a BoneMap (copied). Clear errors: no humanoid bones recognised (auto), a map whose root or limbs'
    bones the armature lacks; bones of spine chains it lacks are dropped (their rotation goes
    to the chain's other bones), listed in ``missing``."""
    names = set(bone_names)
    if isinstance(spec, BoneMap):
        return _resolve(copy.deepcopy(spec), names)
    if spec == "auto":
        found = detect_preset(names)
        if found is None:
            raise ValueError(
                "no humanoid bones recognised on this armature (tried the presets "
                f"{', '.join(PRESETS)}); pass --map MAP.json naming its bones"
            )
        spec = found
    return _resolve(load_bone_map(spec) if str(spec).endswith(".json") else preset(spec), names)


def _resolve(bone_map: BoneMap, names: set[str]) -> BoneMap:
    if bone_map.root not in names:
        raise ValueError(f"bone map {bone_map.name!r}: the root bone {bone_map.root!r} is not on the armature")
    lost = []
    for joint, chain in bone_map.joints.items():
        kept = [b for b in chain if b in names]
        lost += [b for b in chain if b not in names]
        if chain and not kept:
            raise ValueError(
                f"bone map {bone_map.name!r}: the armature has none of the bones for {joint} ({', '.join(chain)})"
            )
        bone_map.joints[joint] = kept
    bone_map.missing = lost
    bone_map.properties = {b: p for b, p in bone_map.properties.items() if b in names}
    # fingers are optional: a finger whose three bones the armature lacks is not driven
    bone_map.fingers = {k: v for k, v in bone_map.fingers.items() if all(b in names for b in v)}
    return bone_map
