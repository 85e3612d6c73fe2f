"""The detector error model measures what it is given: apply known statistics to synthetic
multi-view detections, measure them back."""

import numpy as np
import pytest

from challencap_blender.core.model.skeleton import JOINT_INDEX
from challencap_blender.references import synthetic_motion as synthetic
from challencap_blender.references.detector_model import DetectorErrorModel, measure, visibility


@pytest.mark.parametrize("outliers", [0.0, 0.1])
def test_measure_recovers_the_statistics_it_was_given(skeleton, template, outliers):
    rng = np.random.default_rng(5)
    T = 150
    theta = synthetic.smooth_motion(synthetic.frontal_poses(rng, T // 15 + 2, skeleton=skeleton), 15)[:T]
    root = synthetic.facing_camera(np.linspace(0, 2 * np.pi, T))
    t = np.tile([0.0, 0.1, 3.0], (T, 1))
    joints = skeleton.joints_from_angles(theta, root, t)
    cams = synthetic.ring_of_cameras(4)
    truth = DetectorErrorModel(
        noise_std=np.full(15, 0.02),
        outlier_rate=np.full(15, outliers),
        outlier_scale=np.full(15, 0.5),
        dropout_visible=np.full(15, 0.02),
        dropout_occluded=np.full(15, 0.3),
        conf_hist_visible=np.r_[np.zeros(8), 0.3, 0.7],
        conf_hist_occluded=np.r_[np.zeros(4), np.ones(6) / 6],
        swap_rate={"arms": 0.0, "legs": 0.0},
    )
    kp, conf, torso = [], [], []
    verts = template.skin(skeleton.angles_to_quats(theta, root), t)
    vis = []
    for c in cams:
        true2d = c.project(joints)
        tor = np.linalg.norm(true2d[:, JOINT_INDEX["neck"]] - true2d[:, JOINT_INDEX["pelvis"]], axis=-1)
        v = visibility(c.world_to_camera(verts), c.world_to_camera(joints), c.K, (c.width, c.height))
        k, cf = truth.apply(true2d, v, tor, rng)
        kp.append(k), conf.append(cf), torso.append(tor), vis.append(v)
    kp, conf, torso, vis = (np.stack(x, 1) for x in (kp, conf, torso, vis))
    assert 0.02 < (~vis).mean() < 0.6  # turning around hides some joints from some cameras
    model = measure(cams, kp, conf, vis, torso)
    limbs = [JOINT_INDEX[n] for n in ("l_elbow", "r_knee", "l_wrist", "r_ankle")]
    assert np.all(np.abs(model.noise_std[limbs] / 0.02 - 1) < 0.15), model.noise_std[limbs]
    if outliers == 0.0:
        # false outliers come from frames where occlusion leaves two nearly opposite views for
        # the leave-one-out reference (its depth is then ill-conditioned)
        assert np.all(model.outlier_rate[limbs] < 0.15)
    else:
        assert np.all((model.outlier_rate[limbs] > 0.05) & (model.outlier_rate[limbs] < 0.3)), model.outlier_rate[limbs]
    assert model.dropout_occluded[limbs].mean() > 3 * model.dropout_visible[limbs].mean()
    assert model.conf_hist_visible[-2:].sum() > 0.95
    assert max(model.swap_rate.values()) < 0.03
    again = DetectorErrorModel.from_dict(model.to_dict())
    np.testing.assert_allclose(again.noise_std, model.noise_std)
    assert "l_elbow" in model.table()
