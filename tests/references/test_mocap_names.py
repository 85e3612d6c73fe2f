"""Mocap skeletons in every common naming, and in none: each convention's file (written here) is
matched by its own table, any other naming by the hierarchy, and a skeleton that is no humanoid
is a clear error."""

import numpy as np
import pytest
from support.bvh_files import hierarchy_lines

from challencap_blender.core.model.skeleton import JOINT_INDEX
from challencap_blender.references.bvh import load_bvh, to_capture_joints
from challencap_blender.references.mocap_names import CONVENTIONS, skeleton_map

#: (role, parent role, offset cm): a full humanoid, collars, a hip offset bone (CMU's LHipJoint),
#: toes and a finger; roles a naming lacks are folded into their parent (the child keeps its place)
TREE = [
    ("hips", None, (0, 95, 0)), ("spine", "hips", (0, 10, 0)), ("chest", "spine", (0, 30, 0)),
    ("neck", "chest", (0, 18, 0)), ("head", "neck", (0, 10, 0)),
    ("l_collar", "chest", (4, 14, 0)), ("l_shoulder", "l_collar", (14, 0, 0)), ("l_elbow", "l_shoulder", (28, 0, 0)),
    ("l_wrist", "l_elbow", (25, 0, 0)), ("l_finger", "l_wrist", (8, 0, 0)),
    ("r_collar", "chest", (-4, 14, 0)), ("r_shoulder", "r_collar", (-14, 0, 0)),
    ("r_elbow", "r_shoulder", (-28, 0, 0)), ("r_wrist", "r_elbow", (-25, 0, 0)), ("r_finger", "r_wrist", (-8, 0, 0)),
    ("l_hipjoint", "hips", (0, 0, 0)), ("l_hip", "l_hipjoint", (9, -6, 0)), ("l_knee", "l_hip", (0, -42, 0)),
    ("l_ankle", "l_knee", (0, -40, 0)), ("l_toe", "l_ankle", (0, -6, 14)),
    ("r_hipjoint", "hips", (0, 0, 0)), ("r_hip", "r_hipjoint", (-9, -6, 0)), ("r_knee", "r_hip", (0, -42, 0)),
    ("r_ankle", "r_knee", (0, -40, 0)), ("r_toe", "r_ankle", (0, -6, 14)),
]  # fmt: skip
LIMBS = [f"{s}_{j}" for s in "lr" for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")]


def _sided(table, left, right):
    out = {}
    for role, name in table.items():
        if role.startswith("x_"):
            out["l_" + role[2:]], out["r_" + role[2:]] = (None, None) if name is None else (
                name.format(s=left), name.format(s=right))  # fmt: skip
        else:
            out[role] = name
    return out


NAMINGS = {  # convention -> role -> the file's name (None: the naming has no such joint)
    "MotionBuilder/HumanIK": _sided({"hips": "Hips", "spine": "Spine", "chest": "Spine1", "neck": "Neck",
        "head": "Head", "x_collar": "{s}Shoulder", "x_shoulder": "{s}Arm", "x_elbow": "{s}ForeArm",
        "x_wrist": "{s}Hand", "x_finger": "{s}HandIndex1", "x_hipjoint": None, "x_hip": "{s}UpLeg",
        "x_knee": "{s}Leg", "x_ankle": "{s}Foot", "x_toe": "{s}ToeBase"}, "Left", "Right"),
    "Mixamo": _sided({"hips": "mixamorig:Hips", "spine": "mixamorig:Spine", "chest": "mixamorig:Spine2",
        "neck": "mixamorig:Neck", "head": "mixamorig:Head", "x_collar": "mixamorig:{s}Shoulder",
        "x_shoulder": "mixamorig:{s}Arm", "x_elbow": "mixamorig:{s}ForeArm", "x_wrist": "mixamorig:{s}Hand",
        "x_finger": "mixamorig:{s}HandIndex1", "x_hipjoint": None, "x_hip": "mixamorig:{s}UpLeg",
        "x_knee": "mixamorig:{s}Leg", "x_ankle": "mixamorig:{s}Foot", "x_toe": "mixamorig:{s}ToeBase"},
        "Left", "Right"),
    "CMU": _sided({"hips": "Hips", "spine": "LowerBack", "chest": "Spine1", "neck": "Neck", "head": "Neck1",
        "x_collar": "{s}Shoulder", "x_shoulder": "{s}Arm", "x_elbow": "{s}ForeArm", "x_wrist": "{s}Hand",
        "x_finger": "{s}Fingers", "x_hipjoint": "{s[0]}HipJoint", "x_hip": "{s}UpLeg", "x_knee": "{s}Leg",
        "x_ankle": "{s}Foot", "x_toe": "{s}ToeBase"}, "Left", "Right"),
    "CMU ASF": _sided({"hips": "root", "spine": "lowerback", "chest": "thorax", "neck": "lowerneck",
        "head": "head", "x_collar": "{s}clavicle", "x_shoulder": "{s}humerus", "x_elbow": "{s}radius",
        "x_wrist": "{s}wrist", "x_finger": "{s}hand", "x_hipjoint": "{s}hipjoint", "x_hip": "{s}femur",
        "x_knee": "{s}tibia", "x_ankle": "{s}foot", "x_toe": "{s}toes"}, "l", "r"),
    "Motion Analysis": _sided({"hips": "Hips", "spine": "Ab", "chest": "Chest", "neck": "Neck", "head": "Head",
        "x_collar": "{s}Collar", "x_shoulder": "{s}Shoulder", "x_elbow": "{s}Elbow", "x_wrist": "{s}Wrist",
        "x_finger": None, "x_hipjoint": None, "x_hip": "{s}Hip", "x_knee": "{s}Knee", "x_ankle": "{s}Ankle",
        "x_toe": "{s}Toes"}, "Left", "Right"),
    "3ds Max Biped": _sided({"hips": "Bip01 Pelvis", "spine": "Bip01 Spine", "chest": "Bip01 Spine1",
        "neck": "Bip01 Neck", "head": "Bip01 Head", "x_collar": "Bip01 {s} Clavicle",
        "x_shoulder": "Bip01 {s} UpperArm", "x_elbow": "Bip01 {s} Forearm", "x_wrist": "Bip01 {s} Hand",
        "x_finger": "Bip01 {s} Finger0", "x_hipjoint": None, "x_hip": "Bip01 {s} Thigh", "x_knee": "Bip01 {s} Calf",
        "x_ankle": "Bip01 {s} Foot", "x_toe": "Bip01 {s} Toe0"}, "L", "R"),
    "Rokoko": _sided({"hips": "Hips", "spine": "Spine1", "chest": "Spine4", "neck": "Neck", "head": "Head",
        "x_collar": "{s}Shoulder", "x_shoulder": "{s}Arm", "x_elbow": "{s}ForeArm", "x_wrist": "{s}Hand",
        "x_finger": "{s}FingerIndex1", "x_hipjoint": None, "x_hip": "{s}Thigh", "x_knee": "{s}Shin",
        "x_ankle": "{s}Foot", "x_toe": "{s}Toe"}, "Left", "Right"),
    "Xsens MVN": _sided({"hips": "Pelvis", "spine": "L5", "chest": "T8", "neck": "Neck", "head": "Head",
        "x_collar": "{s}Shoulder", "x_shoulder": "{s}UpperArm", "x_elbow": "{s}ForeArm", "x_wrist": "{s}Hand",
        "x_finger": None, "x_hipjoint": None, "x_hip": "{s}UpperLeg", "x_knee": "{s}LowerLeg", "x_ankle": "{s}Foot",
        "x_toe": "{s}Toe"}, "Left", "Right"),
    "Rigify DEF": _sided({"hips": "DEF-spine", "spine": "DEF-spine.001", "chest": "DEF-spine.003",
        "neck": "DEF-spine.004", "head": "DEF-spine.006", "x_collar": "DEF-shoulder{s}",
        "x_shoulder": "DEF-upper_arm{s}", "x_elbow": "DEF-forearm{s}", "x_wrist": "DEF-hand{s}",
        "x_finger": "DEF-f_index.01{s}", "x_hipjoint": None, "x_hip": "DEF-thigh{s}", "x_knee": "DEF-shin{s}",
        "x_ankle": "DEF-foot{s}", "x_toe": "DEF-toe{s}"}, ".L", ".R"),
    "Unreal Engine": _sided({"hips": "pelvis", "spine": "spine_01", "chest": "spine_03", "neck": "neck_01",
        "head": "head", "x_collar": "clavicle{s}", "x_shoulder": "upperarm{s}", "x_elbow": "lowerarm{s}",
        "x_wrist": "hand{s}", "x_finger": "index_01{s}", "x_hipjoint": None, "x_hip": "thigh{s}", "x_knee": "calf{s}",
        "x_ankle": "foot{s}", "x_toe": "ball{s}"}, "_l", "_r"),
}  # fmt: skip


def write_bvh(path, names, turn=0.0, frames=6):
    """A BVH (cm, Y up) of TREE with ``names`` (role -> name or None), its rest pose turned
    ``turn`` radians about the vertical (0: facing +Z), the hips swaying; returns it with each
    named role's index in the file."""
    c, s = np.cos(turn), np.sin(turn)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    parent_of = {role: parent for role, parent, _ in TREE}
    offset = {role: rot @ np.array(off, float) if parent else np.array(off, float) for role, parent, off in TREE}

    def named_parent(role):
        p = parent_of[role]
        while p is not None and names.get(p) is None:
            offset[role] = offset[role] + offset[p]  # a missing joint: its child keeps its place
            p = parent_of[p]
        return p

    kept = [role for role, _, _ in TREE if names.get(role) is not None]
    parents = {role: named_parent(role) for role in kept}
    children = {role: [c for c in kept if parents[c] == role] for role in kept}
    lines, order = hierarchy_lines("hips", children, names, offset)
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.033333"]
    for t in range(frames):
        lines.append(" ".join(["0", "95", str(t), "0", str(3 * t), "0"] + ["0 0 0"] * (len(order) - 1)))
    path.write_text("\n".join(lines) + "\n")
    return path, {role: i for i, role in enumerate(order)}


@pytest.mark.parametrize("convention", sorted(NAMINGS))
def test_each_naming_convention_is_matched_by_its_own_table(convention, tmp_path):
    path, index = write_bvh(tmp_path / "take.bvh", NAMINGS[convention])
    bvh = load_bvh(path)
    found = skeleton_map(bvh.names, bvh.parents, bvh.rest)
    assert found.method == convention and convention in found.describe()
    assert found.joints == {joint: index[joint] for joint in LIMBS}
    joints, conf = to_capture_joints(bvh)
    assert conf.all()
    np.testing.assert_allclose(joints[0, JOINT_INDEX["l_knee"]], bvh.positions[0, index["l_knee"]])
    np.testing.assert_allclose(joints[:, JOINT_INDEX["pelvis"]],
                               0.5 * (bvh.positions[:, index["l_hip"]] + bvh.positions[:, index["r_hip"]]))  # fmt: skip


def test_every_convention_has_a_written_file_here():
    assert set(CONVENTIONS) == set(NAMINGS)


@pytest.mark.parametrize("convention", ["Motion Analysis", "CMU", "Unreal Engine"])
@pytest.mark.parametrize("turn", [0.0, np.pi, 0.5 * np.pi])
def test_any_other_naming_is_read_from_the_hierarchy_left_and_right_from_the_toes(convention, turn, tmp_path):
    """The same skeletons with meaningless names, facing any way: the hierarchy finds every limb,
    collars and hip offset bones skipped, left and right told apart by where the toes point."""
    names = {role: (None if name is None else f"bone{i:02d}") for i, (role, name) in
             enumerate(NAMINGS[convention].items())}  # fmt: skip
    path, index = write_bvh(tmp_path / "odd.bvh", names, turn=turn)
    bvh = load_bvh(path)
    found = skeleton_map(bvh.names, bvh.parents, bvh.rest)
    assert found.method == "topology" and "hierarchy" in found.describe()
    assert found.joints == {joint: index[joint] for joint in LIMBS}


def test_a_skeleton_that_is_no_humanoid_is_a_clear_error(tmp_path):
    snake = {role: None for role, _, _ in TREE} | {"hips": "a", "spine": "b", "chest": "c", "neck": "d", "head": "e"}
    path, _ = write_bvh(tmp_path / "snake.bvh", snake)
    bvh = load_bvh(path)
    with pytest.raises(ValueError, match="no humanoid skeleton"):
        to_capture_joints(bvh)
    legs_only = {role: f"j{i}" for i, (role, _, _) in enumerate(TREE) if "collar" not in role and "shoulder" not in
                 role and "elbow" not in role and "wrist" not in role and "finger" not in role}  # fmt: skip
    path, _ = write_bvh(tmp_path / "legs.bvh", legs_only)
    with pytest.raises(ValueError, match="no humanoid skeleton"):
        to_capture_joints(load_bvh(path))


def test_save_bvh_reads_back_to_the_same_joints(tmp_path, template):
    """A capture-skeleton motion written by save_bvh loads (load_bvh, its naming found) to the
    joints the skeleton's FK gives, to a micrometre, at its frame rate."""
    from challencap_blender.references.bvh import save_bvh

    rng = np.random.default_rng(3)
    skeleton = template.skeleton
    T = 12
    quats = rng.normal(size=(T, 15, 4))
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    root_t = rng.normal(size=(T, 3)) + [0, 1, 3]
    path = save_bvh(tmp_path / "motion.bvh", skeleton, quats, root_t, 25.0)
    loaded = load_bvh(path)
    truth = skeleton.joints_from_quats(quats, root_t)
    assert loaded.fps == pytest.approx(25.0, rel=1e-6)
    assert np.abs(loaded.positions - truth).max() < 1e-5
    joints, _ = to_capture_joints(loaded)
    limbs = [i for i in range(15) if i not in (0, 1, 2)]
    assert np.abs(joints[:, limbs] - truth[:, limbs]).max() < 1e-5
