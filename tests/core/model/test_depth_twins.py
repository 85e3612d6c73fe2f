import numpy as np
import pytest

from challencap_blender.core.model.camera import project_points
from challencap_blender.core.model.depth_twins import (
    LIMB_CHAINS,
    LIMB_TWINS,
    body_twin_frames,
    limb_twin_frames,
    mirror_body,
    mirror_limb,
)
from challencap_blender.core.model.skeleton import PARENTS
from challencap_blender.references import synthetic_motion as synthetic


@pytest.fixture
def joints(skeleton, rng):
    theta = synthetic.random_poses(rng, 50, skeleton=skeleton)
    root = synthetic.facing_camera(rng.uniform(-0.5, 0.5, 50))
    return skeleton.joints_from_angles(theta, root, np.tile([0.0, 0.1, 3.5], (50, 1)))


def _bones(j):
    return np.linalg.norm(j[:, 1:] - j[:, list(PARENTS[1:])], axis=-1)


def test_every_twin_keeps_the_bones_and_nearly_the_image(joints):
    K = synthetic.portrait_camera().K
    for limb in LIMB_CHAINS:
        for kind in LIMB_TWINS:
            twin = mirror_limb(joints, limb, kind)
            np.testing.assert_allclose(_bones(twin), _bones(joints), atol=1e-9)
            moved = np.linalg.norm(project_points(twin, K) - project_points(joints, K), axis=-1)
            assert np.median(moved) < 25.0  # px at 3.5 m: a depth twin, not another pose
    body = mirror_body(joints)
    np.testing.assert_allclose(_bones(body), _bones(joints), atol=1e-9)
    np.testing.assert_allclose(body[..., :2], joints[..., :2])


def test_a_limb_across_the_view_turns_its_knee_to_the_other_depth():
    joints = np.zeros((1, 15, 3))
    joints[0, :, 2] = 3.0
    a, m, e = LIMB_CHAINS["left_leg"]
    joints[0, a] = [0.1, 0.0, 3.0]
    joints[0, m] = [0.1, 0.4, 2.8]  # the knee 20 cm nearer the camera than its hip-ankle line
    joints[0, e] = [0.1, 0.8, 3.0]
    twin = mirror_limb(joints, "left_leg", "bend")
    np.testing.assert_allclose(twin[0, m], [0.1, 0.4, 3.2], atol=0.02)  # as far behind it (along its view ray)
    np.testing.assert_allclose(twin[0, [a, e]], joints[0, [a, e]])
    np.testing.assert_allclose(mirror_limb(twin, "left_leg", "bend"), joints, atol=1e-9)
    with pytest.raises(ValueError, match="bend"):
        mirror_limb(joints, "left_leg", "sideways")


def test_twin_frames_count_the_planted_twins_and_nothing_else(joints):
    planted = joints.copy()
    planted[10:20] = mirror_body(joints[10:20])
    bent = np.linalg.norm(mirror_limb(joints, "right_leg", "limb") - joints, axis=-1).max(-1) > 0.15
    rows = np.flatnonzero(bent)[:8]
    planted[rows] = mirror_limb(planted[rows], "right_leg", "limb")
    body = body_twin_frames(planted, joints)
    assert body[10:20].all() and not body[:10].any() and not body[20:].any()
    limbs = limb_twin_frames(planted, joints)
    right_leg = list(LIMB_CHAINS).index("right_leg")
    assert limbs[rows, right_leg].all()
    assert not limb_twin_frames(joints, joints).any()
