"""FBX mocap through Blender (blender/mocap_fbx.py): a Mixamo-named animated armature written by
Blender's FBX exporter reads back, through the BVH Blender writes of it, as the capture joints
its bones' heads are; a session with FBX mocap builds its marker references; an FBX without an
armature says so."""

import numpy as np
import pytest

pytestmark = pytest.mark.blender
bpy = pytest.importorskip("bpy")

from support.humanoid_rigs import build_in_blender, humanoid_bones  # noqa: E402

from challencap_blender.blender.export import export_fbx  # noqa: E402
from challencap_blender.blender.mocap_fbx import convert_session_fbx  # noqa: E402
from challencap_blender.core.model.skeleton import JOINT_INDEX  # noqa: E402
from challencap_blender.references.synth import load_source  # noqa: E402

BONES = {"l_hip": "LeftUpLeg", "l_knee": "LeftLeg", "l_ankle": "LeftFoot", "r_hip": "RightUpLeg", "r_knee": "RightLeg",
         "l_shoulder": "LeftArm", "l_elbow": "LeftForeArm", "r_wrist": "RightHand"}  # fmt: skip
FRAMES = 36


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A session folder of one FBX file (an animated Mixamo armature), and the bones' world heads
    (T, bones, 3) Z up over its frames."""
    from mathutils import Euler

    folder = tmp_path_factory.mktemp("fbx-session")
    arm = build_in_blender(humanoid_bones("mixamo"), "Mocap")
    bpy.ops.object.mode_set(mode="POSE")
    scene = bpy.context.scene
    scene.render.fps = 30
    scene.frame_start, scene.frame_end = 1, FRAMES
    for f in range(1, FRAMES + 1):
        for name, axis in (("LeftUpLeg", 0), ("RightLeg", 0), ("LeftArm", 2), ("LeftForeArm", 1)):
            bone = arm.pose.bones[f"mixamorig:{name}"]
            bone.rotation_mode = "XYZ"
            angles = [0.0, 0.0, 0.0]
            angles[axis] = 0.03 * f
            bone.rotation_euler = Euler(angles)
            bone.keyframe_insert("rotation_euler", frame=f)
        arm.location = (0.02 * f, 0.0, 0.0)
        arm.keyframe_insert("location", frame=f)
    bpy.ops.object.mode_set(mode="OBJECT")
    heads = []
    for f in range(1, FRAMES + 1):
        scene.frame_set(f)
        heads.append([np.array(arm.matrix_world @ arm.pose.bones[f"mixamorig:{b}"].head) for b in BONES.values()])
    export_fbx(folder / "flip.fbx", arm, None)
    bpy.data.objects.remove(arm)
    return folder, np.array(heads)


def test_an_fbx_armature_reads_back_as_its_bones(tmp_path, session):
    folder, heads = session
    converted = convert_session_fbx(folder, tmp_path, in_background=True)
    assert list(converted) == [str(folder / "flip.fbx")]
    joints, conf, fps, name = load_source(bvh=converted[str(folder / "flip.fbx")])
    assert fps == pytest.approx(30.0, rel=1e-4) and conf.all() and len(joints) == FRAMES
    y_up = heads @ np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]).T  # Blender's Z up -> Y up
    got = joints[:, [JOINT_INDEX[j] for j in BONES]]
    # the file's own placement (the FBX preset's axes) may turn the whole body about the vertical
    offset = got.mean((0, 1)) - y_up.mean((0, 1))
    errors = np.linalg.norm(got - offset - y_up, axis=-1)
    assert errors.max() < 0.02, errors.max(axis=0)


def test_a_session_of_fbx_mocap_builds_and_an_fbx_without_armature_says_so(tmp_path, session):
    from challencap_blender.training.dataset import TakeSet
    from challencap_blender.training.sessions import build_session

    folder, _ = session
    report = build_session(folder, tmp_path / "refs", mocap_bvh=convert_session_fbx(folder, tmp_path, True))
    assert report["mocap"] == ["flip.fbx"] and report["views"] == []
    assert len(TakeSet.load(tmp_path / "refs" / "takes.npz").markers) > 0
    with pytest.raises(ValueError, match="FBX mocap is read through Blender"):
        build_session(folder, tmp_path / "refs2")
    empty = tmp_path / "empty"
    empty.mkdir()
    cube = bpy.data.objects.new("Prop", bpy.data.meshes.new("Prop"))
    bpy.context.scene.collection.objects.link(cube)
    export_fbx(empty / "prop.fbx", cube, None)
    bpy.data.objects.remove(cube)
    with pytest.raises(ValueError, match="prop.fbx: no animated armature"):
        convert_session_fbx(empty, tmp_path, in_background=True)
