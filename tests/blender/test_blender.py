"""Blender glue, headless (bpy module): rig, bake round trip, actions kept, exports re-imported."""

import numpy as np
import pytest

pytestmark = pytest.mark.blender
bpy = pytest.importorskip("bpy")

from challencap_blender.blender.armature import BONES, WEIGHT_STEPS, build_rig  # noqa: E402
from challencap_blender.blender.bake import STASH_TRACK, action_fcurves, bake_motion, set_scene_timing  # noqa: E402
from challencap_blender.blender.capture_scene import template_foot_height  # noqa: E402
from challencap_blender.blender.export import export_bvh, export_fbx, export_gltf  # noqa: E402
from challencap_blender.core.io.motion import Motion  # noqa: E402
from challencap_blender.core.model.blender_space import ground_camera_matrix  # noqa: E402
from challencap_blender.core.model.camera import camera_to_blender_world  # noqa: E402
from challencap_blender.references import synthetic_motion as synthetic  # noqa: E402

FPS = 30.0


@pytest.fixture
def empty_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


@pytest.fixture(scope="module")
def motion(template):
    rng = np.random.default_rng(7)
    skeleton = template.skeleton
    keys = synthetic.random_poses(rng, 5, fraction=0.5)
    theta = synthetic.smooth_motion(keys, 10)  # 41 frames
    T = len(theta)
    root = synthetic.facing_camera(np.linspace(-0.5, 2.0, T))
    t = np.stack([np.linspace(-0.3, 0.3, T), np.full(T, 0.2), np.linspace(3.0, 3.6, T)], 1)
    quats = skeleton.angles_to_quats(theta, root)
    return Motion(
        quats=quats,
        root_t=t,
        conf=np.ones((T, 15)),
        fps=FPS,
        rest_joints=template.joints,
        K=synthetic.portrait_camera().K,
    )


def _world_joints(motion, template):
    cam = ground_camera_matrix(motion.joints3d(), template_foot_height(template))
    return cam, camera_to_blender_world(motion.joints3d(), cam)


def _heads(arm, names, frames, scene):
    out = []
    for f in frames:
        scene.frame_set(int(f))
        out.append([np.array(arm.matrix_world @ arm.pose.bones[n].head) for n in names])
    return np.array(out)


def test_baked_armature_reproduces_the_motion(empty_scene, template, motion):
    arm, mesh = build_rig(template)
    cam, expected = _world_joints(motion, template)
    action = bake_motion(arm, motion, cam, name="clip")
    assert all(pb.rotation_mode == "QUATERNION" for pb in arm.pose.bones)
    heads = _heads(arm, BONES, range(1, len(motion) + 1), empty_scene)
    assert np.abs(heads - expected).max() < 1e-3
    assert empty_scene.render.fps == 30 and (empty_scene.frame_start, empty_scene.frame_end) == (1, len(motion))
    assert action.name == "clip" and action.use_fake_user
    # whole F-curves: 15 bones x 4 quaternion channels + root location, one key per frame, LINEAR
    fcurves = action_fcurves(arm)
    assert len(fcurves) == 63
    for fc in fcurves:
        assert len(fc.keyframe_points) == len(motion)
        assert {k.interpolation for k in fc.keyframe_points} == {"LINEAR"}
    # quaternion keys are hemisphere-continuous
    for bone in BONES:
        q = np.array(
            [
                [
                    fcurves.find(f'pose.bones["{bone}"].rotation_quaternion', index=c).keyframe_points[t].co[1]
                    for c in range(4)
                ]
                for t in range(len(motion))
            ]
        )
        assert (np.sum(q[1:] * q[:-1], axis=1) > 0).all()


def test_vertex_groups_weight_every_vertex_to_one(empty_scene, template):
    arm, mesh = build_rig(template)
    assert [g.name for g in mesh.vertex_groups] == list(BONES)
    sums = np.zeros(len(mesh.data.vertices))
    counts = np.zeros(len(mesh.data.vertices), int)
    for v in mesh.data.vertices:
        for g in v.groups:
            sums[v.index] += g.weight
            counts[v.index] += 1
    assert (counts > 0).all()
    np.testing.assert_allclose(sums, 1.0, atol=1e-6)
    # quantized to 1/WEIGHT_STEPS, within half a step of the template's weights
    w = np.zeros_like(template.weights)
    for v in mesh.data.vertices[:500]:
        for g in v.groups:
            w[v.index, g.group] = g.weight
    assert np.abs(w[:500] - template.weights[:500]).max() <= 1.0 / WEIGHT_STEPS
    assert mesh.parent == arm and mesh.modifiers["ChallenCap Armature"].object == arm


def test_baking_twice_keeps_every_action(empty_scene, template, motion):
    arm, _ = build_rig(template)
    cam, expected = _world_joints(motion, template)
    first = bake_motion(arm, motion, cam, name="clip")
    second = bake_motion(arm, motion, cam, name="clip")
    assert first.name == "clip" and second.name != "clip" and second.name.startswith("clip")
    assert arm.animation_data.action == second
    assert first.name in bpy.data.actions and first.use_fake_user
    stash = arm.animation_data.nla_tracks[STASH_TRACK]
    assert stash.mute and any(s.action == first for s in stash.strips)
    # the new action drives the armature, the stashed one does not interfere
    heads = _heads(arm, BONES, [1, len(motion)], empty_scene)
    assert np.abs(heads - expected[[0, -1]]).max() < 1e-3


def test_baking_onto_an_armature_with_its_own_action_keeps_it(empty_scene, template, motion):
    arm, _ = build_rig(template)
    handmade = bpy.data.actions.new("handmade")
    arm.animation_data_create().action = handmade
    arm.keyframe_insert("location", frame=1)
    cam, _ = _world_joints(motion, template)
    bake_motion(arm, motion, cam, name="clip")
    assert "handmade" in bpy.data.actions and bpy.data.actions["handmade"].use_fake_user


def test_fractional_frame_rates(empty_scene):
    set_scene_timing(empty_scene, 29.97, 1, 100)
    assert empty_scene.render.fps == 30
    assert empty_scene.render.fps / empty_scene.render.fps_base == pytest.approx(29.97)


def _reimport(importer, path, fps=None):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    if fps is not None:
        scene.render.fps = int(fps)
    importer(filepath=str(path))
    arms = [o for o in scene.objects if o.type == "ARMATURE"]
    assert len(arms) == 1
    return scene, arms[0]


@pytest.fixture(scope="module")
def exported(tmp_path_factory, template, motion):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    arm, mesh = build_rig(template)
    cam, expected = _world_joints(motion, template)
    bake_motion(arm, motion, cam, name="clip")
    out = tmp_path_factory.mktemp("exports")
    paths = {
        "fbx": export_fbx(out / "c.fbx", arm, mesh, "unity"),
        "fbx_unreal": export_fbx(out / "u.fbx", arm, mesh, "unreal"),
        "glb": export_gltf(out / "c.glb", arm, mesh),
        "bvh": export_bvh(out / "c.bvh", arm, scene.frame_start, scene.frame_end),
    }
    return paths, expected


SAMPLES = [0, 13, 27, 40]


#: Blender 3.4's own glTF and BVH importers, which the round trips read back with, fail on the
#: Python 3.11 and numpy it runs on (Debian's build): np.bool, open(..., 'rU'); the exports
#: themselves are written by its exporters as on 4.2+
OLD_IMPORTERS = pytest.mark.skipif(
    bpy.app.version < (3, 6, 0), reason="Blender < 3.6's glTF/BVH importers break on Python 3.11 + numpy 1.24+"
)


@OLD_IMPORTERS
def test_gltf_round_trip(exported, motion):
    paths, expected = exported
    scene, arm = _reimport(bpy.ops.import_scene.gltf, paths["glb"], fps=FPS)
    action = arm.animation_data.action
    start, end = (int(round(v)) for v in action.frame_range)
    assert end - start + 1 == len(motion)
    heads = _heads(arm, BONES, [start + s for s in SAMPLES], scene)
    assert np.abs(heads - expected[SAMPLES]).max() < 1e-3


@OLD_IMPORTERS
def test_bvh_round_trip(exported, motion):
    paths, expected = exported
    text = paths["bvh"].read_text()
    assert f"Frames: {len(motion)}" in text
    frame_time = float(text.split("Frame Time:")[1].split()[0])
    assert 1.0 / frame_time == pytest.approx(FPS, rel=1e-4)
    scene, arm = _reimport(
        lambda filepath: bpy.ops.import_anim.bvh(
            filepath=filepath, update_scene_fps=True, update_scene_duration=True, axis_forward="Y", axis_up="Z"
        ),
        paths["bvh"],
    )
    # BVH stores the frame time with 6 decimals (0.033333 s)
    assert scene.render.fps / scene.render.fps_base == pytest.approx(FPS, rel=1e-4)
    start = scene.frame_start
    heads = _heads(arm, BONES, [start + s for s in SAMPLES], scene)
    assert np.abs(heads - expected[SAMPLES]).max() < 1e-3


@pytest.mark.parametrize("which", ["fbx", "fbx_unreal"])
def test_fbx_round_trip(exported, motion, which):
    paths, expected = exported
    scene, arm = _reimport(bpy.ops.import_scene.fbx, paths[which])
    assert scene.render.fps / scene.render.fps_base == pytest.approx(FPS)
    action = arm.animation_data.action
    start, end = (int(round(v)) for v in action.frame_range)
    assert end - start + 1 == len(motion)
    assert sorted(b.name for b in arm.data.bones) == sorted(BONES)  # no leaf bones
    heads = _heads(arm, BONES, [start + s for s in SAMPLES], scene)
    assert np.abs(heads - expected[SAMPLES]).max() < 5e-3


def test_our_bvh_reads_back_as_a_reference(exported, motion):
    """The references' BVH reader recovers the exported joints (Blender writes Z up, metres)."""
    from challencap_blender.references.bvh import load_bvh, to_capture_joints

    paths, expected = exported
    bvh = load_bvh(paths["bvh"], scale=1.0, up="z")
    assert bvh.fps == pytest.approx(FPS, rel=1e-4) and len(bvh.positions) == len(motion)
    joints, conf = to_capture_joints(bvh)
    assert (conf == 1).all()
    to_y_up = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    truth = expected @ to_y_up.T
    # the spine of other rigs is not ours: the reader derives it as mid pelvis-neck
    truth[:, 1] = 0.5 * (truth[:, 0] + truth[:, 2])
    np.testing.assert_allclose(joints, truth, atol=1e-3)


def test_the_trust_is_a_curve_and_its_doubtful_stretches_are_markers_to_jump_between(empty_scene, template, motion):
    from dataclasses import replace

    from challencap_blender.blender.review import MARKER_PREFIX, TRUST_PROPERTY, CHALLENCAP_OT_doubtful_frame, report_of

    T = len(motion)
    trust = np.full(T, 0.9)
    trust[5:9] = [0.4, 0.2, 0.3, 0.45]  # worst at row 6: scene frame 7
    trust[30] = 0.1  # scene frame 31
    scored = replace(motion, extras={"trust": trust})
    arm, _ = build_rig(template)
    cam, _ = _world_joints(motion, template)
    empty_scene.timeline_markers.new("a note of the animator's", frame=3)
    bake_motion(arm, scored, cam, name="clip")
    curve = next(fc for fc in action_fcurves(arm) if fc.data_path == f'["{TRUST_PROPERTY}"]')
    np.testing.assert_allclose([curve.evaluate(f) for f in range(1, T + 1)], trust, atol=1e-6)
    ours = sorted((m.frame, m.name) for m in empty_scene.timeline_markers if m.name.startswith(MARKER_PREFIX))
    assert ours == [(7, f"{MARKER_PREFIX} 0.20"), (31, f"{MARKER_PREFIX} 0.10")]
    report = report_of(arm)
    assert report["doubtful_seconds"] == round(5 / FPS, 2) and len(report["doubtful_stretches"]) == 2

    bpy.utils.register_class(CHALLENCAP_OT_doubtful_frame)
    try:
        empty_scene.frame_set(1)
        assert bpy.ops.challencap.doubtful_frame(direction="NEXT") == {"FINISHED"} and empty_scene.frame_current == 7
        assert bpy.ops.challencap.doubtful_frame(direction="NEXT") == {"FINISHED"} and empty_scene.frame_current == 31
        assert bpy.ops.challencap.doubtful_frame(direction="NEXT") == {"CANCELLED"} and empty_scene.frame_current == 31
        assert (
            bpy.ops.challencap.doubtful_frame(direction="PREVIOUS") == {"FINISHED"} and empty_scene.frame_current == 7
        )
    finally:
        bpy.utils.unregister_class(CHALLENCAP_OT_doubtful_frame)

    bake_motion(arm, replace(motion, extras={"trust": np.full(T, 0.9)}), cam, name="clip")  # Refine Again: all trusted
    assert [m.name for m in empty_scene.timeline_markers] == ["a note of the animator's"]


def test_a_pinned_pose_reads_back_as_the_captures_and_is_kept_for_refine_again(empty_scene, template, motion, tmp_path):
    from dataclasses import replace

    from challencap_blender.blender.capture_op import CAPTURE_DIR_PROP
    from challencap_blender.blender.review import PIN_MARKER, CHALLENCAP_OT_pin, pose_on_frame
    from challencap_blender.core.io.pins import load_pins
    from challencap_blender.core.model.blender_space import motion_camera_matrix

    captured = replace(motion, frame_indices=np.arange(100, 100 + len(motion)),
                       extras={"template_foot_height": np.float64(template_foot_height(template))})  # fmt: skip
    camera = motion_camera_matrix(captured, template_foot_height(template))
    arm, _ = build_rig(template)
    bake_motion(arm, captured, camera, name="clip")
    quats, root_t = pose_on_frame(arm, empty_scene, 8, camera)  # row 7
    sign = np.sign((quats * captured.quats[7]).sum(-1, keepdims=True))
    np.testing.assert_allclose(quats * sign, captured.quats[7], atol=1e-5)
    np.testing.assert_allclose(root_t, captured.root_t[7], atol=1e-5)

    captured.save(tmp_path / "motion.npz")
    arm[CAPTURE_DIR_PROP] = str(tmp_path)
    bpy.context.view_layer.objects.active = arm
    bpy.utils.register_class(CHALLENCAP_OT_pin)
    try:
        empty_scene.frame_set(8)
        arm.pose.bones["forearm.L"].rotation_quaternion = (0.8, 0.6, 0.0, 0.0)  # the animator bends the elbow
        assert bpy.ops.challencap.pin() == {"FINISHED"}
        pins = load_pins(tmp_path / "pins.json")
        assert list(pins) == [107]
        assert not np.allclose(np.abs((pins[107][0] * captured.quats[7]).sum(-1)), 1.0, atol=1e-4)  # the new bend
        assert [m.frame for m in empty_scene.timeline_markers if m.name == PIN_MARKER] == [8]
        assert bpy.ops.challencap.pin(clear=True) == {"FINISHED"}
        assert load_pins(tmp_path / "pins.json") == {} and not any(
            m.name == PIN_MARKER for m in empty_scene.timeline_markers
        )
    finally:
        bpy.utils.unregister_class(CHALLENCAP_OT_pin)
