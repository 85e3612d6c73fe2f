"""mediapipe's landmarks on the template's surface (core/model/landmarks.py)."""

import numpy as np
import pytest

from challencap_blender.core.model import landmarks
from challencap_blender.core.model.landmarks import MEDIAPIPE_LANDMARK_NAMES, MEDIAPIPE_LANDMARKS
from challencap_blender.core.model.skeleton import JOINT_INDEX


def test_regressor_round_trips_and_fits_only_its_topology(template):
    reg = landmarks.load_landmark_regressor()
    assert reg.vertices.shape[0] == len(MEDIAPIPE_LANDMARK_NAMES) == 33
    np.testing.assert_allclose(reg.weights.sum(1), 1.0)
    assert (reg.weights >= 0).all()
    again = landmarks.LandmarkRegressor.from_dict(reg.to_dict())
    np.testing.assert_allclose(again.weights, reg.weights, atol=1e-6)
    assert landmarks.regressor_for(template) is not None
    small = type(template)(template.vertices[:100], np.zeros((0, 3), int), template.joints, template.weights[:100])
    assert landmarks.regressor_for(small) is None and landmarks.keypoint_regressor(small) is None


def test_landmarks_sit_where_the_detector_puts_them_on_the_rest_body(template):
    """At rest, each of the 12 joint landmarks lies within 8 cm of the template's joint of that
    name (mediapipe's hip is not anny's hip centre, but close); the left ones on the left."""
    reg = landmarks.load_landmark_regressor()
    rest = reg.apply(template.vertices)
    for joint, lm in MEDIAPIPE_LANDMARKS.items():
        assert np.linalg.norm(rest[lm] - template.joints[JOINT_INDEX[joint]]) < 0.08, joint
    for i, name in enumerate(MEDIAPIPE_LANDMARK_NAMES):
        if name.startswith("l_"):
            assert rest[i, 0] > 0, name  # body frame x = the subject's left


def test_posed_landmarks_follow_the_skinned_mesh(template, rng):
    from challencap_blender.references import synthetic_motion as synthetic

    sk = template.skeleton
    theta = synthetic.random_poses(rng, 3, 0.5, skeleton=sk)
    quats = sk.angles_to_quats(theta, rng.normal(0, 0.5, (3, 3)))
    t = rng.normal(0, 1, (3, 3))
    reg = landmarks.load_landmark_regressor()
    posed = landmarks.posed_landmarks(template, quats, t, reg)
    np.testing.assert_allclose(posed, reg.apply(template.skin(quats, t)), atol=1e-9)
    used, W = landmarks.keypoint_regressor(template)
    np.testing.assert_allclose(W.sum(1), 1.0)
    kp = np.einsum("jn,tna->tja", W, template.skin(quats, t)[:, used])
    J = JOINT_INDEX
    np.testing.assert_allclose(kp[:, J["pelvis"]], 0.5 * (posed[:, 23] + posed[:, 24]), atol=1e-9)
    np.testing.assert_allclose(kp[:, J["l_knee"]], posed[:, 25], atol=1e-9)
    with pytest.raises(FileNotFoundError, match="fit_landmark_regressor"):
        landmarks.load_landmark_regressor("/nonexistent.json")
