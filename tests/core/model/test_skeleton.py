import numpy as np
import pytest

from challencap_blender.core.model import skeleton as sk
from challencap_blender.core.model.skeleton import (
    DOF_LOWER,
    DOF_UPPER,
    JOINT_INDEX,
    MIRROR,
    NUM_DOF,
    Skeleton,
    hemisphere_continuous,
    rotvec_to_rotmat,
)


def _mirror_joint_perm():
    perm = []
    for name in sk.JOINT_NAMES:
        other = "r_" + name[2:] if name.startswith("l_") else "l_" + name[2:] if name.startswith("r_") else name
        perm.append(JOINT_INDEX[other])
    return np.array(perm)


def test_limits_table_is_the_papers_30_dof():
    assert NUM_DOF == 30
    assert np.all(DOF_LOWER < DOF_UPPER)
    for hinge in ("l_elbow", "r_elbow", "l_knee", "r_knee"):
        assert sk.JOINT_NUM_DOF[JOINT_INDEX[hinge]] == 1
    assert sk.JOINT_NUM_DOF[0] == 0 and sk.JOINT_NUM_DOF.sum() == 30
    # one table for both sides: left and right rows are identical
    for name, axis, lo, hi in sk.JOINT_LIMITS:
        if name.startswith("l_"):
            twin = [r for r in sk.JOINT_LIMITS if r[0] == "r_" + name[2:] and r[1] == axis]
            assert twin and twin[0][2:] == (lo, hi)


def test_zero_angles_give_the_rest_skeleton(skeleton, rng):
    R = rng.normal(size=3)
    t = np.array([0.1, -0.2, 3.0])
    joints = skeleton.joints_from_angles(np.zeros(NUM_DOF), R, t)
    expected = (skeleton.rest_joints - skeleton.rest_joints[0]) @ rotvec_to_rotmat(R).T + t
    np.testing.assert_allclose(joints, expected, atol=1e-12)


def test_bone_lengths_are_preserved_by_any_pose(skeleton, rng):
    theta = rng.uniform(DOF_LOWER, DOF_UPPER, (50, NUM_DOF))
    joints = skeleton.joints_from_angles(theta, rng.normal(size=(50, 3)), rng.normal(size=(50, 3)))
    lengths = np.linalg.norm(joints[:, 1:] - joints[:, list(sk.PARENTS[1:])], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(skeleton.bone_lengths[1:], lengths.shape), atol=1e-12)


def test_angles_quats_angles_round_trip_inside_limits(skeleton, rng):
    theta = rng.uniform(DOF_LOWER, DOF_UPPER, (2000, NUM_DOF))
    root = rng.normal(size=(2000, 3))
    quats = skeleton.angles_to_quats(theta, root)
    assert quats.shape == (2000, 15, 4)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-12)
    theta2, root2 = skeleton.quats_to_angles(quats)
    np.testing.assert_allclose(theta2, theta, atol=1e-9)
    np.testing.assert_allclose(rotvec_to_rotmat(root2), rotvec_to_rotmat(root), atol=1e-9)
    # and FK agrees between the two representations
    t = rng.normal(size=(2000, 3))
    np.testing.assert_allclose(
        skeleton.joints_from_quats(quats, t), skeleton.joints_from_angles(theta, root, t), atol=1e-12
    )


def test_hinges_bend_the_natural_way(skeleton):
    """+ elbow flexion folds the wrist forward (+z) towards the shoulder, + knee flexion folds
    the ankle backward towards the hip."""
    for hinge, child, sign in (
        ("l_elbow", "l_wrist", 1),
        ("r_elbow", "r_wrist", 1),
        ("l_knee", "l_ankle", -1),
        ("r_knee", "r_ankle", -1),
    ):
        grand = sk.PARENTS[JOINT_INDEX[hinge]]
        theta = np.zeros(NUM_DOF)
        theta[sk.JOINT_DOF_START[JOINT_INDEX[hinge]]] = 1.0
        rest = skeleton.joints_from_angles(np.zeros(NUM_DOF), np.zeros(3), np.zeros(3))
        bent = skeleton.joints_from_angles(theta, np.zeros(3), np.zeros(3))
        assert sign * (bent[JOINT_INDEX[child], 2] - rest[JOINT_INDEX[child], 2]) > 0.03
        reach = lambda j, child=child, grand=grand: np.linalg.norm(j[JOINT_INDEX[child]] - j[grand])  # noqa: E731
        assert reach(bent) < reach(rest) - 0.05


def test_mirrored_angles_give_the_mirrored_pose(template, rng):
    """Left and right share the limits table: the same angles on the mirrored body mirror the pose."""
    rest = template.joints - template.joints[0]
    perm = _mirror_joint_perm()
    symmetric = Skeleton(0.5 * (rest + (rest @ MIRROR.T)[perm]))
    theta = rng.uniform(DOF_LOWER, DOF_UPPER, (20, NUM_DOF))
    # swap left/right DoF columns
    names = list(sk.DOF_NAMES)
    swap = [names.index(n.replace("l_", "#").replace("r_", "l_").replace("#", "r_")) for n in names]
    joints = symmetric.joints_from_angles(theta, np.zeros((20, 3)), np.zeros((20, 3)))
    mirrored = symmetric.joints_from_angles(
        theta[:, swap]
        * np.where(np.isin(sk.DOF_JOINT, [0, 1, 2]) & np.isin([n[-1] for n in names], ["y", "z"]), -1.0, 1.0),
        np.zeros((20, 3)),
        np.zeros((20, 3)),
    )
    np.testing.assert_allclose(mirrored, (joints @ MIRROR.T)[:, perm], atol=1e-9)


def test_torch_forward_kinematics_matches_numpy_and_is_differentiable(skeleton, rng):
    torch = pytest.importorskip("torch")
    theta = rng.uniform(DOF_LOWER, DOF_UPPER, (8, NUM_DOF))
    quats = skeleton.angles_to_quats(theta, rng.normal(size=(8, 3)))
    t = rng.normal(size=(8, 3))
    q = torch.tensor(quats, requires_grad=True)
    joints = skeleton.forward(sk.quat_to_rotmat(q), torch.tensor(t))[0]
    np.testing.assert_allclose(joints.detach().numpy(), skeleton.joints_from_quats(quats, t), atol=1e-10)
    joints.sum().backward()
    assert torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0
    th = torch.tensor(theta)
    np.testing.assert_allclose(skeleton.local_rotations(th).numpy(), skeleton.local_rotations(theta), atol=1e-12)


def test_hemisphere_continuity_removes_sign_flips(rng):
    q = rng.normal(size=(100, 15, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    flipped = q * np.where(rng.random((100, 15, 1)) < 0.5, -1, 1)
    smooth = hemisphere_continuous(np.cumsum(flipped * 0.01, axis=0) + q[:1])
    assert np.all(np.sum(smooth[1:] * smooth[:-1], axis=-1) >= 0)


def test_skeleton_rejects_bad_rest_joints():
    with pytest.raises(ValueError, match="15, 3"):
        Skeleton(np.zeros((14, 3)))


def test_hinge_limits_are_anatomical_whatever_the_rest_bend(skeleton):
    """anny's rest pose bends the elbows ~40 deg: the limits still let the arm straighten and
    stop it from hyperextending, because the table's hinge zero is the straight limb."""
    bend = skeleton.rest_bend
    for hinge, parent, child in (("l_elbow", "l_shoulder", "l_wrist"), ("r_knee", "r_hip", "r_ankle")):
        d = sk.JOINT_DOF_START[JOINT_INDEX[hinge]]
        assert bend[d] > 0.05  # the template's rest limb is bent a little or a lot
        theta = np.zeros(NUM_DOF)
        theta[d] = -bend[d]  # straight
        assert skeleton.lower[d] <= theta[d] <= skeleton.upper[d]
        j = skeleton.joints_from_angles(theta, np.zeros(3), np.zeros(3))
        u = j[JOINT_INDEX[hinge]] - j[JOINT_INDEX[parent]]
        f = j[JOINT_INDEX[child]] - j[JOINT_INDEX[hinge]]
        assert np.dot(u, f) / np.linalg.norm(u) / np.linalg.norm(f) > 0.9999
        assert skeleton.lower[d] == pytest.approx(sk.DOF_LOWER[d] - bend[d])


def _bone_directions(joints):
    d = joints[:, 1:] - joints[:, list(sk.PARENTS[1:])]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def test_quats_from_joints_points_every_bone_like_the_positions(template, rng):
    """IK on bone directions: this skeleton's own poses come back with every bone's direction;
    another body's (other proportions) with every single-child bone's exact and the pelvis's
    and neck's children within a few degrees; non-finite frames give the rest pose."""
    from challencap_blender.core.model.body import anny_template
    from challencap_blender.references.synthetic_motion import random_poses

    ours = template.skeleton
    other = anny_template(height=0.9, weight=0.2, proportions=0.8).skeleton
    theta = random_poses(rng, 40)
    root, t = rng.normal(0, 1.0, (40, 3)), rng.normal(0, 1, (40, 3))
    for source_skeleton, single_deg, multi_deg in ((ours, 0.05, 0.2), (other, 0.05, 6.0)):
        source = source_skeleton.joints_from_angles(theta, root, t)
        source[5] = np.nan
        quats = ours.quats_from_joints(source)
        assert quats.shape == (40, 15, 4)
        np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-9)
        posed = ours.joints_from_quats(quats, np.zeros((40, 3)))
        ok = np.arange(40) != 5
        cos = (_bone_directions(posed) * _bone_directions(source)).sum(-1)[ok]
        angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))  # (39, 14) per bone (child joint j + 1)
        multi = [c - 1 for c in range(1, 15) if sum(p == sk.PARENTS[c] for p in sk.PARENTS) > 1]
        single = [b for b in range(14) if b not in multi]
        assert angle[:, single].max() < single_deg
        assert angle[:, multi].max() < multi_deg
        np.testing.assert_allclose(quats[5], np.tile([1.0, 0, 0, 0], (15, 1)), atol=1e-9)
        np.testing.assert_allclose(np.abs(quats[:, list(sk.LEAF_JOINTS), 0]), 1.0, atol=1e-9)
