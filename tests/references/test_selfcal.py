"""Self-calibration from the performer: synthetic views of a performance, posed from their
shared keypoints and scaled by the body's bone lengths, land where the cameras were."""

import numpy as np
import pytest
from support import reference_sessions as sessions

from challencap_blender.core.model.camera import Camera
from challencap_blender.references.selfcal import self_calibrate


def test_views_are_posed_from_the_performer_and_scaled_by_its_bones(skeleton):
    cams = list(sessions.cameras().values())
    quats, root = sessions.performance(skeleton)
    joints = skeleton.joints_from_quats(quats, root)
    rng = np.random.default_rng(7)
    kp = np.stack([c.project(joints) for c in cams], 1) + rng.normal(scale=1.0, size=(len(joints), 3, 15, 2))
    conf = np.ones(kp.shape[:3])
    unposed = [Camera(K=c.K, width=c.width, height=c.height, name=c.name) for c in cams]
    posed, error = self_calibrate(unposed, kp, conf, skeleton.bone_lengths)
    assert error < 2.0, error
    first = cams[0]
    for truth, found in zip(cams[1:], posed[1:], strict=True):
        R_rel = truth.R @ first.R.T
        t_rel = truth.t - R_rel @ first.t
        angle = np.degrees(np.arccos(np.clip((np.trace(found.R.T @ R_rel) - 1) / 2, -1, 1)))
        assert angle < 1.0, angle
        where, true_where = -found.R.T @ found.t, -R_rel.T @ t_rel  # the camera's position in the first's frame
        assert np.linalg.norm(where - true_where) < 0.02 * np.linalg.norm(true_where), (where, true_where)


def test_views_that_share_too_few_keypoints_cannot_be_posed(skeleton):
    cams = list(sessions.cameras().values())[:2]
    kp = np.zeros((10, 2, 15, 2))
    conf = np.ones((10, 2, 15))
    conf[:, 1] = 0.0
    with pytest.raises(ValueError, match="self-calibration failed: cam_b shares 0 confident joints"):
        self_calibrate(cams, kp, conf, skeleton.bone_lengths)
