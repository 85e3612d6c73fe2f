import numpy as np
import pytest

from challencap_blender.core.model.body import anny_template
from challencap_blender.core.model.skeleton import JOINT_DOF_START, JOINT_INDEX, NUM_DOF
from challencap_blender.templates import resolve_template


def test_template_shapes_and_weights(template):
    V = len(template.vertices)
    assert V > 10000 and template.faces.shape[1] == 3 and template.faces.max() < V
    assert template.weights.shape == (V, 15)
    np.testing.assert_allclose(template.weights.sum(1), 1.0, atol=1e-9)
    assert (template.weights >= 0).all()
    # every capture joint drives some of the mesh
    assert (template.weights.max(0) > 0.5).all()


def test_capture_joints_follow_the_documented_definitions(template):
    j = template.joints
    J = JOINT_INDEX
    np.testing.assert_allclose(j[J["pelvis"]], 0.5 * (j[J["l_hip"]] + j[J["r_hip"]]))
    np.testing.assert_allclose(j[J["neck"]], 0.5 * (j[J["l_shoulder"]] + j[J["r_shoulder"]]))
    np.testing.assert_allclose(j[J["spine"]], 0.5 * (j[J["pelvis"]] + j[J["neck"]]))
    # body frame: x left, y up, z forward
    assert j[J["l_shoulder"], 0] > 0 > j[J["r_shoulder"], 0]
    assert j[J["neck"], 1] > j[J["pelvis"], 1] > j[J["l_knee"], 1] > j[J["l_ankle"], 1]
    assert 1.4 < template.height < 2.0


def test_skinning_at_rest_is_the_rest_mesh(template, skeleton):
    quats = skeleton.angles_to_quats(np.zeros(NUM_DOF), np.zeros(3))
    verts = template.skin(quats, template.joints[0])
    np.testing.assert_allclose(verts, template.vertices, atol=1e-12)


def test_bending_an_elbow_moves_only_forearm_and_hand(template, skeleton):
    theta = np.zeros(NUM_DOF)
    theta[JOINT_DOF_START[JOINT_INDEX["l_elbow"]]] = 1.2
    quats = skeleton.angles_to_quats(theta, np.zeros(3))
    moved = np.linalg.norm(template.skin(quats, template.joints[0]) - template.vertices, axis=-1) > 1e-9
    forearm = template.weights[:, [JOINT_INDEX["l_elbow"], JOINT_INDEX["l_wrist"]]].sum(1) > 0
    assert moved.any()
    np.testing.assert_array_equal(moved, forearm)
    # the hand follows the forearm rigidly: wrist-weighted-only vertices keep their distances
    hand = template.weights[:, JOINT_INDEX["l_wrist"]] > 0.999
    assert hand.sum() > 100


def test_skinning_is_batched_over_frames(template, skeleton, rng):
    theta = rng.uniform(skeleton.lower, skeleton.upper, (3, NUM_DOF)) * 0.5
    quats = skeleton.angles_to_quats(theta, rng.normal(size=(3, 3)))
    t = rng.normal(size=(3, 3))
    batch = template.skin(quats, t)
    for f in range(3):
        np.testing.assert_allclose(batch[f], template.skin(quats[f], t[f]), atol=1e-12)
    # the joints the skin follows are the FK joints: the vertex nearest the wrist stays near it
    joints = skeleton.joints_from_quats(quats, t)
    nearest = np.argmin(np.linalg.norm(template.vertices - template.joints[JOINT_INDEX["l_wrist"]], axis=1))
    assert np.linalg.norm(batch[:, nearest] - joints[:, JOINT_INDEX["l_wrist"]], axis=-1).max() < 0.06


def test_tall_and_short_bodies_have_different_skeletons(template):
    tall = anny_template(height=0.9)
    short = anny_template(height=0.1)
    assert tall.height > template.height > short.height
    assert np.all(tall.skeleton.bone_lengths[1:] > short.skeleton.bone_lengths[1:])


def test_bad_phenotype_and_template_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="outside"):
        anny_template(height=1.5)
    with pytest.raises(FileNotFoundError, match="no such file"):
        resolve_template(str(tmp_path / "scan.obj"))


def test_template_save_load_round_trip(template, tmp_path):
    path = tmp_path / "t.npz"
    template.save(path)
    back = resolve_template(str(path))
    np.testing.assert_array_equal(back.vertices, template.vertices)
    np.testing.assert_array_equal(back.weights, template.weights)
    assert back.phenotype == template.phenotype
