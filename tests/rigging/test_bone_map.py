"""Bone maps for the retarget bake (rigging/bone_map.py): presets, auto-detection, custom JSON."""

import pytest

from challencap_blender.core.model.skeleton import JOINT_NAMES
from challencap_blender.rigging.bone_map import PRESETS, BoneMap, detect_preset, load_bone_map, preset, resolve_bone_map

#: the FK controls and torso bones of a Rigify rig generated from the human metarig (bpy 5.0.1)
RIGIFY_BONES = ["root", "torso", "hips", "chest", "spine_fk", "spine_fk.001", "spine_fk.002", "spine_fk.003",
                "neck", "head"] + [f"{b}_fk.{s}" for b in ("upper_arm", "forearm", "hand", "thigh", "shin", "foot")
                                   for s in "LR"]  # fmt: skip
_MIXAMO_LIMBS = ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot")
MIXAMO_BONES = [f"mixamorig:{b}" for b in ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head")] + [
    f"mixamorig:{s}{b}" for s in ("Left", "Right") for b in _MIXAMO_LIMBS
]
UE5_BONES = ["root", "pelvis", "spine_01", "spine_02", "spine_03", "spine_04", "spine_05", "neck_01", "head"] + [
    f"{b}_{s}" for s in "lr" for b in ("clavicle", "upperarm", "lowerarm", "hand", "thigh", "calf", "foot", "ball")
]


@pytest.mark.parametrize(
    "bones, expected",
    [
        (RIGIFY_BONES, "rigify"),
        (MIXAMO_BONES, "mixamo"),
        (UE5_BONES, "ue5"),
        (preset("ours").bones(), "ours"),
    ],  # fmt: skip
)
def test_auto_recognises_each_preset_by_its_bone_names(bones, expected):
    assert detect_preset(bones) == expected
    m = resolve_bone_map("auto", bones)
    assert m.name == expected and set(m.joints) == set(JOINT_NAMES) and not m.missing
    assert all(m.joints[j] for j in JOINT_NAMES)  # every joint drives something on these rigs


def test_every_preset_maps_left_to_left_and_shares_spines_along_chains():
    for name in PRESETS:
        m = preset(name)
        for side, word in (("l_", ("L", "Left", "_l")), ("r_", ("R", "Right", "_r"))):
            for j in JOINT_NAMES:
                if j.startswith(side):
                    assert any(w in b for b in m.joints[j] for w in word), (name, j, m.joints[j])
    assert preset("mixamo").joints["spine"] == ["mixamorig:Spine", "mixamorig:Spine1"]


def test_bad_armatures_and_maps_get_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="no humanoid bones"):
        resolve_bone_map("auto", ["Bone", "Bone.001", "Cube"])
    with pytest.raises(ValueError, match="root bone"):
        resolve_bone_map("mixamo", RIGIFY_BONES)
    no_arm = [b for b in MIXAMO_BONES if "LeftForeArm" not in b]
    with pytest.raises(ValueError, match="l_elbow"):
        resolve_bone_map("mixamo", no_arm)
    with pytest.raises(ValueError, match="unknown bone map"):
        resolve_bone_map("maya", MIXAMO_BONES)
    # a spine chain short of a bone keeps the others and says which is missing
    short = [b for b in UE5_BONES if b != "spine_03"]
    m = resolve_bone_map("ue5", short)
    assert m.joints["spine"] == ["spine_01", "spine_02"] and m.missing == ["spine_03"]
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "challencap-bone-map/1", "joints": {"tail": ["Tail"]}, "root": "Hips"}')
    with pytest.raises(ValueError, match="unknown capture joints tail"):
        load_bone_map(bad)
    (tmp_path / "other.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a ChallenCap bone map"):
        load_bone_map(tmp_path / "other.json")


def test_a_custom_map_round_trips_through_json(tmp_path):
    m = preset("mixamo")
    m.joints["neck"] = []  # leave the chest to the animator
    m.name = "my_rig"
    m.save(tmp_path / "map.json")
    back = resolve_bone_map(str(tmp_path / "map.json"), MIXAMO_BONES)
    assert isinstance(back, BoneMap) and back.name == "my_rig" and back.joints["neck"] == []
    assert back.joints["l_knee"] == ["mixamorig:LeftLeg"] and back.root == "mixamorig:Hips"
