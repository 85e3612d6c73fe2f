"""Baking a capture onto other armatures in Blender (blender/retarget.py): a generated Rigify
rig (its FK controls, the DEF bones following), Mixamo- and UE-named rigs built from a bone
table, the Rig Template armature (its rest is the scan's pose); clear errors for bad input."""

import numpy as np
import pytest

pytestmark = pytest.mark.blender
bpy = pytest.importorskip("bpy")

from support.humanoid_rigs import build_in_blender, humanoid_bones  # noqa: E402

from challencap_blender.blender.bake import STASH_TRACK  # noqa: E402
from challencap_blender.blender.retarget import retarget_motion  # noqa: E402
from challencap_blender.core.io.motion import Motion  # noqa: E402
from challencap_blender.references import synthetic_motion as synthetic  # noqa: E402
from challencap_blender.rigging.retarget import direction_errors, joints_of  # noqa: E402


@pytest.fixture(scope="module")
def motion(template):
    rng = np.random.default_rng(5)
    theta = synthetic.smooth_motion(synthetic.random_poses(rng, 5, fraction=0.6), 6)
    T = len(theta)
    root = synthetic.facing_camera(np.linspace(-0.6, 2.0, T))
    t = np.stack([np.linspace(-0.3, 0.3, T), np.full(T, 0.15), np.linspace(3.2, 3.6, T)], 1)
    quats = template.skeleton.angles_to_quats(theta, root)
    return Motion(quats=quats, root_t=t, conf=np.ones((T, 15)), fps=24.0, rest_joints=template.joints)


def _posed_heads(arm, names, T):
    scene = bpy.context.scene
    out = []
    for f in range(1, T + 1):
        scene.frame_set(f)
        out.append([np.array(arm.pose.bones[n].head) for n in names])
    return np.array(out)


def _proof(arm, motion, keys, bone_map):
    from challencap_blender.blender.retarget import armature_rest

    rest = armature_rest(arm)
    heads = _posed_heads(arm, rest.names, len(motion))
    joints, mask = joints_of(bone_map, rest, heads)
    err = direction_errors(joints, motion.joints3d())
    return err, heads, rest


@pytest.fixture(scope="module")
def rigify_blend(tmp_path_factory):
    """A .blend holding a Rigify rig generated from Blender's human metarig, and the rig's name."""
    from support.humanoid_rigs import enable_rigify

    bpy.ops.wm.read_homefile(use_empty=True)
    enable_rigify()
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    rig = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o.name != "metarig")
    path = tmp_path_factory.mktemp("rigify") / "character.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path, rig.name


@pytest.fixture
def rigify_rig(rigify_blend):
    bpy.ops.wm.open_mainfile(filepath=str(rigify_blend[0]))
    return bpy.data.objects[rigify_blend[1]]


def test_rigify_fk_controls_follow_and_the_deform_bones_follow_them(rigify_rig, motion):
    arm = rigify_rig
    old = bpy.data.actions.new("animators_own")
    arm.animation_data_create().action = old
    action, keys, bone_map = retarget_motion(arm, motion, "auto", name="capture")
    assert bone_map.name == "rigify" and "torso" in keys.bones and "upper_arm_fk.L" in keys.bones
    assert arm.animation_data.action == action and old.use_fake_user
    assert arm.animation_data.nla_tracks[STASH_TRACK].strips[0].action == old
    err, heads, rest = _proof(arm, motion, keys, bone_map)
    assert np.nanmedian(err) <= 5.0 and np.nanpercentile(err, 95) <= 15.0, (np.nanmedian(err), np.nanmax(err))
    # the limbs are in FK (keyed), so the deforming bones sit on the FK controls
    for side in "LR":
        assert arm.pose.bones[f"upper_arm_parent.{side}"]["IK_FK"] == 1.0
        for part in ("upper_arm", "forearm", "thigh", "shin"):
            fk, deform = rest.index(f"{part}_fk.{side}"), rest.index(f"DEF-{part}.{side}")
            assert np.abs(heads[:, fk] - heads[:, deform]).max() < 1e-4, part


def test_rigify_fingers_curl_as_captured(rigify_rig, motion):
    """--hands' curls keyed on Rigify's finger FK controls: the deforming finger bones bend by
    the captured curls, towards the palm, the thumb's base as the rig has it."""
    from dataclasses import replace

    from challencap_blender.core.detect.fingers import DRIVEN_CURLS, FINGERS, flexion_axes, palm_direction, signed_bends

    T = len(motion)
    curls = np.random.default_rng(8).uniform(0.0, 1.4, (T, 2, 5, 3))
    curls[0] = 0.0  # straight fingers
    captured = replace(motion, extras={**motion.extras, "finger_curls": curls})
    arm = rigify_rig
    _, keys, bone_map = retarget_motion(arm, captured, "rigify")
    assert "f_index.01.L" in keys.bones and "thumb.01.L" not in keys.bones
    scene = bpy.context.scene
    for f in range(1, T + 1):
        scene.frame_set(f)
        for s, side in enumerate("LR"):
            hand = np.array(arm.pose.bones[f"hand_fk.{side}"].head)
            chains = []
            for finger in FINGERS:
                bones = [
                    arm.pose.bones[f"DEF-{'thumb' if finger == 'thumb' else 'f_' + finger}.0{k}.{side}"]
                    for k in (1, 2, 3)
                ]
                chains.append([hand, *(np.array(b.head) for b in bones), np.array(bones[-1].tail)])
            chains = np.array(chains)
            palm = palm_direction(chains[1, 1] - chains[1, 0], chains[4, 1] - chains[4, 0], side.lower())
            bends = signed_bends(chains, flexion_axes(chains, palm))
            driven = np.array([DRIVEN_CURLS[finger] for finger in FINGERS])
            err = np.degrees(np.abs(bends - curls[f - 1, s]))[driven]
            assert err.max() < 1.0, (f, side, err.max())


@pytest.mark.parametrize("naming,pose,facing", [("mixamo", "T", "+Y"), ("ue5", "A", "-Y")])
def test_bone_table_rigs_follow_the_capture_as_the_maths_says(motion, naming, pose, facing):
    from challencap_blender.core.model.skeleton import quat_to_rotmat
    from challencap_blender.rigging.retarget import evaluate_pose

    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = build_in_blender(humanoid_bones(naming, pose, facing))
    arm.location = (3.0, -1.0, 0.0)  # anywhere: the bake works in armature space
    action, keys, bone_map = retarget_motion(arm, motion, "auto")
    assert bone_map.name == naming
    err, heads, rest = _proof(arm, motion, keys, bone_map)
    assert np.nanmedian(err) <= 5.0 and np.nanpercentile(err, 95) <= 15.0, (np.nanmedian(err), np.nanmax(err))
    basis = {b: quat_to_rotmat(keys.quats[:, k]) for k, b in enumerate(keys.bones)}
    expected, _ = evaluate_pose(rest, basis, keys.root, keys.root_location)
    assert np.abs(heads - expected).max() < 1e-4  # Blender evaluates the keys as the maths does
    assert bpy.context.scene.render.fps == 24 and bpy.context.scene.frame_end == len(motion)


def test_bad_armatures_and_maps_say_what_is_wrong(motion, tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    rows = [(f"bone{k}", None if k == 0 else f"bone{k - 1}", (0, 0, k), (0, 0, k + 1), 0.0) for k in range(4)]
    plain = build_in_blender(rows, "Plain")
    with pytest.raises(ValueError, match="no humanoid bones"):
        retarget_motion(plain, motion, "auto")
    mixamo = build_in_blender(humanoid_bones("mixamo"), "Mixamo")
    with pytest.raises(ValueError, match="root bone 'pelvis' is not on the armature"):
        retarget_motion(mixamo, motion, "ue5")
    from challencap_blender.rigging.bone_map import preset

    custom = preset("mixamo")
    custom.joints["l_knee"] = ["mixamorig:LeftKnee"]
    custom.save(tmp_path / "map.json")
    with pytest.raises(ValueError, match=r"none of the bones for l_knee \(mixamorig:LeftKnee\)"):
        retarget_motion(mixamo, motion, str(tmp_path / "map.json"))
    with pytest.raises(ValueError, match="not an armature"):
        retarget_motion(None, motion)
    assert mixamo.animation_data is None  # nothing was baked


def test_retarget_command_bakes_saves_and_exports(rigify_blend, motion, tmp_path, capsys):
    from challencap_blender.cli import main

    blend, rig = rigify_blend
    motion_file = motion.save(tmp_path / "take" / "motion.npz")
    out = tmp_path / "out"
    args = ["retarget", str(motion_file), "--blend", str(blend), "--armature", rig, "--out", str(out / "anim.blend")]
    extra = ["--fbx", str(out / "anim.fbx"), "--glb", str(out / "anim.glb"), "--bvh", str(out / "anim.bvh")]
    assert main(args + extra + ["--save-map", str(out / "map.json")]) == 0
    assert all((out / f).stat().st_size > 0 for f in ("anim.blend", "anim.fbx", "anim.glb", "anim.bvh", "map.json"))
    assert "rigify map" in capsys.readouterr().err
    bpy.ops.wm.open_mainfile(filepath=str(out / "anim.blend"))
    arm = bpy.data.objects[rig]
    assert arm.animation_data.action.name == "take"
    # the saved map bakes the same keys again
    assert main(args[:-1] + [str(out / "again.blend"), "--map", str(out / "map.json")]) == 0
    # bad input: clear errors, exit 2, nothing written
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    assert main(["retarget", str(tmp_path / "other.npz")] + args[2:]) == 2
    assert "not a ChallenCap motion file" in capsys.readouterr().err
    (tmp_path / "text.npz").write_text("hello")
    assert main(["retarget", str(tmp_path / "text.npz")] + args[2:]) == 2
    assert "not a ChallenCap motion file" in capsys.readouterr().err
    bad = args[:5] + ["NoSuchRig"] + args[6:-1] + [str(tmp_path / "x.blend")]
    assert main(bad) == 2
    assert "has no armature 'NoSuchRig'" in capsys.readouterr().err and not (tmp_path / "x.blend").exists()


def test_retarget_operator_bakes_onto_the_active_armature(motion, tmp_path):
    import challencap_blender

    bpy.ops.wm.read_factory_settings(use_empty=True)
    challencap_blender.register()
    try:
        arm = build_in_blender(humanoid_bones("ue5", "T", "-Y"), "Mannequin")
        bpy.context.view_layer.objects.active = arm
        path = motion.save(tmp_path / "jump" / "motion.npz")
        assert bpy.context.scene.challencap.bone_map == "auto"
        assert bpy.ops.challencap.retarget(filepath=str(path)) == {"FINISHED"}
        assert arm.animation_data.action.name == "jump"
        assert arm.pose.bones["thigh_l"].rotation_mode == "QUATERNION"
        bpy.context.scene.challencap.bone_map = "mixamo"  # the panel's map: wrong for this rig
        with pytest.raises(RuntimeError, match="root bone 'mixamorig:Hips' is not on the armature"):
            bpy.ops.challencap.retarget(filepath=str(path))  # reported as an error (ops raise it headless)
        assert arm.animation_data.action.name == "jump"  # nothing changed
    finally:
        challencap_blender.unregister()


@pytest.mark.slow
def test_rig_template_armature_deforms_the_scan_as_the_capture_template_does():
    """An armature made by Rig Template keeps the scan's pose (a T-pose here) as its rest; the
    bake applies the stored rest-to-scan rotations, so the scan deforms as the capture's own
    template (the scan unposed to the canonical rest) posed by the motion."""
    from support.synthetic_scans import make_scan

    from challencap_blender.blender.operators import apply_rig
    from challencap_blender.core.model.skeleton import rotation_from_covariance
    from challencap_blender.rigging.rig import rig_scan
    from challencap_blender.rigging.scan import normalize_scan

    bpy.ops.wm.read_factory_settings(use_empty=True)
    s = make_scan(dict(gender=0.5, age=0.5, muscle=0.5, weight=0.5, height=0.5, proportions=0.5), "T", voxel_size=0.013)
    mesh = bpy.data.meshes.new("performer")
    mesh.from_pydata(s.vertices.tolist(), [], s.faces.tolist())
    obj = bpy.data.objects.new("performer", mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = (2.0, 1.0, 0.0)
    bpy.context.view_layer.update()
    world = np.array([obj.matrix_world @ v.co for v in mesh.vertices])
    rig = rig_scan(normalize_scan(world, s.faces, units="m", up="z", source="performer"))
    arm = apply_rig(obj, rig)
    template = rig.template()
    rng = np.random.default_rng(3)
    theta = synthetic.smooth_motion(synthetic.random_poses(rng, 4, fraction=0.6), 4)
    T = len(theta)
    root = synthetic.facing_camera(np.linspace(-0.6, 2.0, T))
    t = np.stack([np.linspace(-0.3, 0.3, T), np.full(T, 0.15), np.linspace(3.2, 3.6, T)], 1)
    motion = Motion(template.skeleton.angles_to_quats(theta, root), t, np.ones((T, 15)), 24.0, template.joints)
    _, keys, bone_map = retarget_motion(arm, motion, "auto")
    assert bone_map.name == "ours" and keys.scale == pytest.approx(1.0, abs=0.01)
    expected = template.skin(motion.quats, motion.root_t)
    errors = []
    for f in range(1, T + 1, 3):
        bpy.context.scene.frame_set(f)
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        posed = evaluated.to_mesh()
        v = np.array([obj.matrix_world @ x.co for x in posed.vertices])
        evaluated.to_mesh_clear()
        a, b = v - v.mean(0), expected[f - 1] - expected[f - 1].mean(0)
        errors.append(np.linalg.norm(a @ rotation_from_covariance(a.T @ b).T - b, axis=1))
    errors = np.array(errors)
    # measured 8.3 mm mean, 15.6 mm p95 (without the rest-to-scan rotations: 63 / 248 mm)
    assert errors.mean() < 0.015 and np.percentile(errors, 95) < 0.03, (errors.mean(), np.percentile(errors, 95))


@pytest.mark.slow
@pytest.mark.skipif(
    bpy.app.version < (4, 0, 0),
    reason="Blender 3.4's Rigify cannot be enabled again in a session once a factory reset has disabled it "
    "(its register fails half way); the Rigify bakes above run on the rig generated once",
)
def test_capture_bakes_onto_the_animators_character(tmp_path):
    from support.humanoid_rigs import rigify_character

    from challencap_blender.cli import main

    rig = rigify_character(tmp_path / "character.blend")
    out = tmp_path / "capture"
    target = f"{tmp_path / 'character.blend'}:{rig}"
    assert main(["capture", "--demo", "--frames", "40:44", "--out", str(out), "--target", target, "--quiet"]) == 0
    checks = sorted(out.glob("check_0*.png"))
    assert len(checks) == 4 and all((out / f"capture.{ext}").stat().st_size > 0 for ext in ("fbx", "glb", "bvh"))
    import cv2

    still = cv2.imread(str(checks[0]))
    assert still.shape[:2] == (960, 540)  # half the demo video's size, the character drawn over it
    bpy.ops.wm.open_mainfile(filepath=str(out / "capture.blend"))
    arm = bpy.data.objects[rig]
    assert arm.animation_data.action is not None and bpy.data.objects["character"].parent == arm
    assert any(o.type == "CAMERA" for o in bpy.data.objects)
    provenance = Motion.load(out / "motion.npz").extras
    assert "template_foot_height" in provenance
    # a bare armature (no mesh to show): baked and exported, no check images
    bpy.ops.wm.read_factory_settings(use_empty=True)
    build_in_blender(humanoid_bones("mixamo"), "Bare")
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "bare.blend"))
    bare = tmp_path / "bare"
    target = f"{tmp_path / 'bare.blend'}:Bare"
    assert main(["capture", "--demo", "--frames", "40:44", "--out", str(bare), "--target", target, "--quiet"]) == 0
    assert not list(bare.glob("check_*.png")) and (bare / "capture.bvh").stat().st_size > 0


def test_a_pose_pinned_on_a_retargeted_rig_maps_back_through_the_bone_map(motion):
    """Pin on the animator's rig: its pose read back as the capture's (the bone directions
    within the retarget's own error, the pelvis where the capture had it), and a bend the
    animator adds on the rig's forearm reaches the pin's forearm."""
    from challencap_blender.blender.review import target_pose_on_frame
    from challencap_blender.core.model.skeleton import JOINT_INDEX

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    arm = build_in_blender(humanoid_bones("mixamo", "T", "+Y"))
    arm.location = (3.0, -1.0, 0.0)
    retarget_motion(arm, motion, "mixamo", frame_start=1, scene=scene)
    row = 4
    quats, root_t = target_pose_on_frame(arm, scene, row + 1, motion, row, "mixamo")
    skeleton = motion.skeleton
    pinned = skeleton.joints_from_quats(quats[None], root_t[None])
    err = direction_errors(pinned, motion.joints3d()[row : row + 1])
    assert np.nanmedian(err) <= 5.0 and np.nanmax(err) <= 8.0, err
    assert np.linalg.norm(root_t - motion.root_t[row]) < 0.05, (root_t, motion.root_t[row])

    def forearm(joints):
        d = joints[0, JOINT_INDEX["l_wrist"]] - joints[0, JOINT_INDEX["l_elbow"]]
        return d / np.linalg.norm(d)

    bone = arm.pose.bones["mixamorig:LeftForeArm"]
    bone.rotation_mode = "QUATERNION"
    bone.rotation_quaternion = tuple(np.array([np.cos(0.6), 0.0, 0.0, np.sin(0.6)]) * 1.0)  # the animator bends it
    bpy.context.view_layer.update()
    bent_quats, bent_root = target_pose_on_frame(arm, scene, row + 1, motion, row, "mixamo")
    bent = skeleton.joints_from_quats(bent_quats[None], bent_root[None])
    turned = np.degrees(np.arccos(np.clip(forearm(bent) @ forearm(pinned), -1, 1)))
    assert turned > 30.0, turned  # the pin follows the rig's new bend
    others = [JOINT_INDEX[j] for j in ("r_wrist", "l_knee", "r_ankle", "neck")]
    assert np.linalg.norm(bent[0, others] - pinned[0, others], axis=1).max() < 0.02  # and nothing else moved
