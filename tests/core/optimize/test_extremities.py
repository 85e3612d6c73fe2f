"""Wrists and ankles solved from mediapipe's hand and foot landmarks (core/optimize/extremities.py)."""

import numpy as np
import pytest

from challencap_blender.core.model.body import Template
from challencap_blender.core.model.camera import project_points
from challencap_blender.core.model.landmarks import load_landmark_regressor, posed_landmarks
from challencap_blender.core.model.skeleton import JOINT_DOF_START, NUM_JOINTS
from challencap_blender.core.optimize import extremities as ex
from challencap_blender.references.synthetic_motion import random_poses, smooth_motion

K = np.array([[1500.0, 0, 960], [0, 1500.0, 540], [0, 0, 1]])
END_DOFS = np.concatenate([JOINT_DOF_START[j] + np.arange(2) for j in ex.END_JOINT_INDICES])
OTHERS = [j for j in range(NUM_JOINTS) if j not in ex.END_JOINT_INDICES]


def _take(template, rng, T=120, reach=0.8):
    """A smooth motion whose wrists and ankles turn (within ``reach`` x their limits, or beyond
    for reach > 1), its true mediapipe landmarks (2D with visibility 1, and 3D), and the same
    motion with the end joints at rest (what the 15-joint fit gives)."""
    sk = template.skeleton
    keys = random_poses(rng, T // 15 + 2, 0.5, skeleton=sk)
    keys[:, END_DOFS] = rng.uniform(reach * sk.lower[END_DOFS], reach * sk.upper[END_DOFS], (len(keys), len(END_DOFS)))
    theta = smooth_motion(keys, 15)[:T]
    root = np.array([np.pi, 0.0, 0.0]) + 0.2 * np.sin(np.linspace(0, 3, T))[:, None]
    quats = sk.angles_to_quats(theta, root)
    root_t = np.tile([0.0, 0.0, 4.0], (T, 1))
    world = posed_landmarks(template, quats, root_t, load_landmark_regressor())
    landmarks = np.concatenate([project_points(world, K), np.ones((T, 33, 1))], axis=-1)
    at_rest = quats.copy()
    at_rest[:, ex.END_JOINT_INDICES] = [1.0, 0.0, 0.0, 0.0]
    return theta, quats, root_t, landmarks, world, at_rest


def _end_angles(skeleton, quats):
    return skeleton.quats_to_angles(quats)[0][:, END_DOFS]


def test_recovers_turning_hands_and_feet(template, rng):
    theta, quats, root_t, landmarks, world, at_rest = _take(template, rng)
    sk = template.skeleton
    weak_priors = ex.HandsFeetOptions(sigma_rest=3.0, sigma_inversion=3.0, lambda_world=0.5)
    offsets = ex.end_point_offsets(template)
    solved, evidence = ex.solve_end_joints(sk, at_rest, root_t, K, landmarks, world, offsets, weak_priors)
    err = np.degrees(np.abs(_end_angles(sk, solved) - theta[:, END_DOFS]))
    rest_err = np.degrees(np.abs(theta[:, END_DOFS]))
    # the feet's landmarks are rigid with the foot; the hand's blend a little of the forearm
    feet = slice(4, 8)
    assert np.median(err[:, feet]) < 2.5, np.median(err, 0)
    assert np.median(err) < 5.0 and np.median(err) < 0.3 * np.median(rest_err), (np.median(err), np.median(rest_err))
    np.testing.assert_array_equal(solved[:, OTHERS], at_rest[:, OTHERS])  # nothing else moves
    assert np.all(evidence > 0)


def test_the_defaults_turn_them_from_the_image_alone(template, rng):
    """With the shipped weights (the image only, pulled towards rest) and no world landmarks the
    hands and feet still turn most of the way."""
    theta, quats, root_t, landmarks, world, at_rest = _take(template, rng)
    sk = template.skeleton
    solved, _ = ex.solve_end_joints(sk, at_rest, root_t, K, landmarks, None, ex.end_point_offsets(template))
    err = np.degrees(np.abs(_end_angles(sk, solved) - theta[:, END_DOFS]))
    rest_err = np.degrees(np.abs(theta[:, END_DOFS]))
    shown = [0, 1, 2, 3, 4, 6]  # all but the ankles' inversion, which the defaults hold near rest
    assert np.median(err[:, shown]) < 0.4 * np.median(rest_err[:, shown]), np.median(err, 0)


def test_stays_inside_the_joint_limits(template, rng):
    theta, quats, root_t, landmarks, world, at_rest = _take(template, rng, reach=1.6)
    sk = template.skeleton
    solved, _ = ex.solve_end_joints(sk, at_rest, root_t, K, landmarks, world, ex.end_point_offsets(template))
    angles = _end_angles(sk, solved)
    assert np.all(angles >= sk.lower[END_DOFS] - 1e-6) and np.all(angles <= sk.upper[END_DOFS] + 1e-6)
    assert np.any(np.isclose(angles, sk.upper[END_DOFS]) | np.isclose(angles, sk.lower[END_DOFS]))


def test_unseen_hands_bridge_from_their_neighbours(template, rng):
    """Frames where the hands and feet are not seen take their angles from the frames around
    them (smoothness), not a jump to rest; with nothing seen at all they stay at rest."""
    theta, quats, root_t, landmarks, world, at_rest = _take(template, rng)
    sk = template.skeleton
    hidden = landmarks.copy()
    hidden[50:56, :, 2] = 0.0  # six frames unseen
    weak_priors = ex.HandsFeetOptions(sigma_rest=3.0, sigma_inversion=3.0)
    offsets = ex.end_point_offsets(template)
    solved, evidence = ex.solve_end_joints(sk, at_rest, root_t, K, hidden, world, offsets, weak_priors)
    assert np.all(evidence[50:56] == 0) and np.all(evidence[:50] > 0)
    err = np.degrees(np.abs(_end_angles(sk, solved)[50:56] - theta[50:56, END_DOFS]))
    assert np.median(err) < 0.5 * np.median(np.degrees(np.abs(theta[50:56, END_DOFS])))
    nothing = landmarks.copy()
    nothing[..., 2] = 0.0
    solved, _ = ex.solve_end_joints(sk, at_rest, root_t, K, nothing, world, ex.end_point_offsets(template))
    np.testing.assert_allclose(_end_angles(sk, solved), 0.0, atol=1e-6)


def test_default_offsets_are_anny_s_and_fit_any_template(template):
    """DEFAULT_BASIS_OFFSETS (for rigs and scans) still agree with the default body's regressed
    landmarks, left and right; a template without anny's topology gets them scaled to its limbs."""
    sk = template.skeleton
    offsets = ex.end_point_offsets(template)
    for joint in ex.END_JOINTS:
        coords = ex.basis_offsets(sk, joint, offsets[joint])
        np.testing.assert_allclose(coords, ex.DEFAULT_BASIS_OFFSETS[joint[2:]], atol=0.04, err_msg=joint)
    scaled = Template(template.vertices[:-1] * 1.2, np.zeros((0, 3), int), template.joints * 1.2, template.weights[:-1])
    other = ex.end_point_offsets(scaled)
    for joint in ex.END_JOINTS:
        np.testing.assert_allclose(other[joint], ex._from_basis(sk, joint, ex.DEFAULT_BASIS_OFFSETS[joint[2:]]) * 1.2)
        np.testing.assert_allclose(other[joint], offsets[joint] * 1.2, atol=0.04 * 1.2 * sk.bone_lengths.max())


def test_bad_landmarks_are_a_clear_error(template):
    sk = template.skeleton
    quats = np.tile([1.0, 0, 0, 0], (5, NUM_JOINTS, 1))
    with pytest.raises(ValueError, match=r"landmarks must be \(T, 33, 3\)"):
        ex.solve_end_joints(sk, quats, np.zeros((5, 3)), K, np.zeros((4, 33, 3)), None, ex.end_point_offsets(template))
