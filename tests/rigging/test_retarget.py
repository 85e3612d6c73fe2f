"""The retarget's maths (rigging/retarget.py, no Blender): onto Mixamo- and UE-named rigs in
other rest poses, facings and rolls, the target's limbs and spine point where the capture's do."""

import numpy as np
import pytest
from support.humanoid_rigs import humanoid_bones

from challencap_blender.core.io.motion import Motion
from challencap_blender.core.model.blender_space import ground_camera_matrix
from challencap_blender.core.model.skeleton import JOINT_INDEX, JOINT_NAMES, quat_to_rotmat
from challencap_blender.references import synthetic_motion as synthetic
from challencap_blender.rigging.bone_map import resolve_bone_map
from challencap_blender.rigging.retarget import (
    LIMB_AND_SPINE_BONES,
    ArmatureRest,
    bone_matrix,
    direction_errors,
    evaluate_pose,
    joints_of,
    retarget,
    source_motion,
)


@pytest.fixture(scope="module")
def motion(template):
    rng = np.random.default_rng(11)
    keys = synthetic.random_poses(rng, 6, fraction=0.6)
    theta = synthetic.smooth_motion(keys, 8)
    T = len(theta)
    root = synthetic.facing_camera(np.linspace(-0.8, 2.4, T))
    t = np.stack([np.linspace(-0.4, 0.4, T), np.full(T, 0.1), np.linspace(3.0, 3.8, T)], 1)
    quats = template.skeleton.angles_to_quats(theta, root)
    return Motion(quats=quats, root_t=t, conf=np.ones((T, 15)), fps=30.0, rest_joints=template.joints)


@pytest.fixture(scope="module")
def source(motion):
    return source_motion(motion, ground_camera_matrix(motion.joints3d(), 0.08), 0.08)


def test_bone_matrix_is_blenders_convention():
    # +Y along the bone; roll turns the bone's X about it; a bone straight down is half a turn about Z
    m = bone_matrix(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.0)
    assert np.allclose(m[:3, 1], [0, 0, 1]) and np.allclose(m[:3, 0], [1, 0, 0])
    r = bone_matrix(np.zeros(3), np.array([0.0, 0.0, 1.0]), np.pi / 2)
    assert np.allclose(r[:3, 1], [0, 0, 1]) and np.allclose(r[:3, 0], -m[:3, 2])
    assert np.allclose(bone_matrix(np.zeros(3), np.array([0.0, -1.0, 0.0]), 0.0)[:3, :3], np.diag([-1, -1, 1.0]))


def _retarget_onto(source, rows, spec):
    rest = ArmatureRest.from_bones(rows)
    bone_map = resolve_bone_map(spec, rest.names)
    result = retarget(source, rest, bone_map)
    basis = {b: quat_to_rotmat(result.quats[:, k]) for k, b in enumerate(result.bones)}
    heads, _ = evaluate_pose(rest, basis, result.root, result.root_location)
    joints, mask = joints_of(bone_map, rest, heads)
    return result, rest, joints, mask


@pytest.mark.parametrize(
    "naming,pose,facing", [("mixamo", "T", "+Y"), ("ue5", "A", "-Y"), ("mixamo", "A", "-Y"), ("ue5", "T", "+Y")]
)
def test_limbs_and_spine_follow_the_capture(source, motion, naming, pose, facing):
    result, rest, joints, mask = _retarget_onto(source, humanoid_bones(naming, pose, facing), "auto")
    assert mask.all()
    err = direction_errors(joints, motion.joints3d())
    assert np.nanmedian(err) <= 5.0 and np.nanpercentile(err, 95) <= 15.0, (np.nanmedian(err), np.nanmax(err))
    # in the target's own frame (placement: the capture's world turned to the target's facing)
    # the limbs and the spine (its chain shares the rotation and ends where the capture's does)
    # point exactly as the capture's
    facing = result.placement[:3, :3] / result.scale
    for _k, (p, c) in enumerate(LIMB_AND_SPINE_BONES):
        i, j = JOINT_INDEX[p], JOINT_INDEX[c]
        u = joints[:, j] - joints[:, i]
        v = (source.joints[:, j] - source.joints[:, i]) @ facing.T
        cos = np.sum(u * v, axis=1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        assert angle.max() < 1e-3, (p, c, angle.max())


def test_root_motion_is_scaled_by_the_legs_and_stands_on_the_targets_ground(source, motion):
    result, rest, joints, _ = _retarget_onto(source, humanoid_bones("mixamo", "T", "+Y"), "mixamo")
    src = source.rest_joints
    src_leg = np.linalg.norm(src[10] - src[9]) + np.linalg.norm(src[11] - src[10])
    assert result.scale == pytest.approx(0.84 / src_leg, rel=0.02)  # the table's legs: 0.42 + 0.42 m
    # the pelvis travels as the capture's, scaled and turned to the target's facing (+Y: half a turn)
    facing = result.placement[:3, :3] / result.scale
    assert np.allclose(facing[:2, :2], -np.eye(2), atol=0.1)
    travel = joints[:, JOINT_INDEX["pelvis"]] - joints[0, JOINT_INDEX["pelvis"]]
    src_travel = source.joints[:, JOINT_INDEX["pelvis"]] - source.joints[0, JOINT_INDEX["pelvis"]]
    assert np.abs(travel - result.scale * src_travel @ facing.T).max() < 1e-6
    # on the target's ground (its rest ankles less the scaled foot height), as high as the capture's
    up = facing[:, 2]
    feet = [rest.heads[rest.index(f"mixamorig:{side}Foot")] @ up for side in ("Left", "Right")]
    ground = min(feet) - result.scale * source.foot_height
    height = joints[:, JOINT_INDEX["pelvis"]] @ up - ground
    assert np.allclose(height, result.scale * source.joints[:, JOINT_INDEX["pelvis"], 2], atol=1e-6)


def test_placement_maps_the_capture_world_onto_the_target(source, motion):
    result, rest, joints, _ = _retarget_onto(source, humanoid_bones("ue5", "A", "+Y"), "ue5")
    P = result.placement
    pelvis = source.joints[:, JOINT_INDEX["pelvis"]] @ P[:3, :3].T + P[:3, 3]
    assert np.abs(pelvis - joints[:, JOINT_INDEX["pelvis"]]).max() < 1e-6
    assert np.allclose(P[:3, :3] @ P[:3, :3].T, result.scale**2 * np.eye(3))


@pytest.mark.parametrize("naming,pose,facing", [("mixamo", "T", "+Y"), ("ue5", "A", "-Y")])
def test_finger_curls_bend_the_rigs_fingers(source, naming, pose, facing):
    """--hands' curls on a rig with finger bones (whose rest fingers are bent): after the bake
    every driven joint of every finger bends by the curl, towards the palm, with the hand
    turned by the capture; the thumb's metacarpal stays as the rig has it."""
    from dataclasses import replace

    from support.humanoid_rigs import FINGER_NAMES

    from challencap_blender.core.detect.fingers import DRIVEN_CURLS, flexion_axes, palm_direction, signed_bends

    T = len(source.rotations)
    curls = np.random.default_rng(3).uniform(0.0, 1.5, (T, 2, 5, 3))
    curls[:5] = 0.0  # straight fingers: the rig's rest bend undone
    rows = humanoid_bones(naming, pose, facing, fingers=True)
    rest = ArmatureRest.from_bones(rows)
    bone_map = resolve_bone_map("auto", rest.names)
    assert len(bone_map.fingers) == 10
    result = retarget(replace(source, finger_curls=curls), rest, bone_map)
    basis = {b: quat_to_rotmat(result.quats[:, k]) for k, b in enumerate(result.bones)}
    heads, rotations = evaluate_pose(rest, basis, result.root, result.root_location)
    for s, side in enumerate("lr"):
        hand = heads[:, rest.index(bone_map.joints[f"{side}_wrist"][-1])]
        chains = []
        for finger in FINGER_NAMES:
            idx = [rest.index(b) for b in bone_map.fingers[f"{side}_{finger}"]]
            offset = rest.tails[idx[-1]] - rest.heads[idx[-1]]
            tail = heads[:, idx[-1]] + np.einsum(
                "tab,b->ta", rotations[:, idx[-1]] @ rest.matrices[idx[-1], :3, :3].T, offset
            )
            chains.append(np.stack([hand, *(heads[:, i] for i in idx), tail], axis=1))
        chains = np.stack(chains, axis=1)  # (T, 5, 5, 3), posed
        palm = palm_direction(chains[:, 1, 1] - chains[:, 1, 0], chains[:, 4, 1] - chains[:, 4, 0], side)
        bends = signed_bends(chains, flexion_axes(chains, palm))
        for f, finger in enumerate(FINGER_NAMES):
            for k in range(3):
                if DRIVEN_CURLS[finger][k]:
                    np.testing.assert_allclose(
                        bends[:, f, k], curls[:, s, f, k], atol=1e-6, err_msg=f"{side} {finger} {k}"
                    )
                else:  # the thumb's CMC: the rig's own, as at rest
                    assert np.ptp(bends[:, f, k]) < 1e-6
        # the hand itself turned with the capture (the fingers ride on it)
        assert np.ptp(palm, axis=0).max() > 0.1


def test_hands_and_feet_turn_on_the_target_as_the_capture_s(template, motion):
    """The solved wrists and ankles reach the target: each hand (foot) bone turns relative to its
    forearm (shin) by exactly the capture's wrist (ankle) rotation, whatever the rig's rest."""
    from dataclasses import replace

    from challencap_blender.core.model.skeleton import JOINT_DOF_START, PARENTS
    from challencap_blender.core.optimize.extremities import END_JOINT_INDICES, END_JOINTS

    sk = template.skeleton
    theta, root = sk.quats_to_angles(motion.quats)
    rng = np.random.default_rng(4)
    for j in END_JOINT_INDICES:
        dofs = JOINT_DOF_START[j] + np.arange(2)
        theta[:, dofs] = rng.uniform(0.7 * sk.lower[dofs], 0.7 * sk.upper[dofs], (len(theta), 2))
    turned = replace(motion, quats=sk.angles_to_quats(theta, root))
    source = source_motion(turned, ground_camera_matrix(turned.joints3d(), 0.08), 0.08)
    expected = np.degrees(2 * np.arccos(np.clip(np.abs(turned.quats[:, END_JOINT_INDICES, 0]), 0, 1)))
    assert expected.mean() > 10.0
    for naming, pose, facing in (("mixamo", "T", "+Y"), ("ue5", "A", "-Y")):
        result, rest, _, _ = _retarget_onto(source, humanoid_bones(naming, pose, facing), "auto")
        bone_map = resolve_bone_map("auto", rest.names)
        basis = {b: quat_to_rotmat(result.quats[:, k]) for k, b in enumerate(result.bones)}
        _, rotations = evaluate_pose(rest, basis, result.root, result.root_location)
        for n, joint in enumerate(END_JOINTS):
            end = rest.index(bone_map.joints[joint][0])
            parent = rest.index(bone_map.joints[JOINT_NAMES[PARENTS[JOINT_INDEX[joint]]]][-1])
            delta = lambda b, rotations=rotations, rest=rest: rotations[:, b] @ rest.matrices[b, :3, :3].T  # noqa: E731
            relative = delta(end) @ np.swapaxes(delta(parent), -1, -2)
            angle = np.degrees(np.arccos(np.clip((np.trace(relative, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
            np.testing.assert_allclose(angle, expected[:, n], atol=1e-4, err_msg=f"{naming} {joint}")
