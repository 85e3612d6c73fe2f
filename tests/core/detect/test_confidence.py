"""The calibrated keypoint confidence: its cues react to what they measure, the fit recovers a
known dependence and is calibrated, the shipped model loads and scores, the metrics are right."""

import json

import numpy as np
import pytest

from challencap_blender.core.detect.confidence import (
    CONFIDENCE_MODEL,
    FEATURES,
    NUM_FEATURES,
    ConfidenceModel,
    calibrated_confidence,
    confidence_features,
    fit_confidence_model,
)
from challencap_blender.core.detect.silhouette import Silhouettes
from challencap_blender.core.hybridnet.network import trained_confidence
from challencap_blender.core.model.metrics import expected_calibration_error, roc_auc
from challencap_blender.core.model.skeleton import JOINT_INDEX, LEFT_RIGHT_SWAP, NUM_JOINTS, swap_sides

F = {name: i for i, name in enumerate(FEATURES)}


def standing(T=20):
    """A still 2D person (T, 15, 2) px, torso 100 px, with world joints (T, 15, 3) m."""
    # pelvis, spine, neck, l_shoulder, l_elbow, l_wrist, r_shoulder, r_elbow, r_wrist, l_hip,
    # l_knee, l_ankle, r_hip, r_knee, r_ankle: x to the performer's left, y up, metres
    rest = np.array([[0, 1.0, 0], [0, 1.25, 0], [0, 1.5, 0], [0.18, 1.45, 0], [0.3, 1.2, 0], [0.35, 0.95, 0],
                     [-0.18, 1.45, 0], [-0.3, 1.2, 0], [-0.35, 0.95, 0], [0.1, 0.95, 0], [0.12, 0.5, 0],
                     [0.12, 0.08, 0], [-0.1, 0.95, 0], [-0.12, 0.5, 0], [-0.12, 0.08, 0]])  # fmt: skip
    kp = np.stack([400 + 200 * rest[:, 0], 600 - 200 * rest[:, 1]], -1)
    world = np.stack([rest[:, 0], -rest[:, 1], rest[:, 2] * 0], -1)
    world = world - world[JOINT_INDEX["pelvis"]]
    return np.repeat(kp[None], T, 0), np.repeat(world[None], T, 0)


@pytest.fixture(scope="module")
def person():
    kp, world = standing()
    vis = np.full(kp.shape[:2], 0.99)
    return kp, vis, world


def test_cues_react_to_a_jump_a_stretched_bone_a_point_off_the_mask_and_a_hidden_joint(person):
    kp, vis, world = person
    T = len(kp)
    base = confidence_features(kp, vis, world, np.zeros(T, bool))
    assert base.shape == (T, NUM_JOINTS, NUM_FEATURES) and np.isfinite(base).all()
    w = JOINT_INDEX["l_wrist"]
    moved = kp.copy()
    moved[10, w] += [120.0, 0.0]  # one frame's wrist jumps away: a temporal outlier and a long forearm
    f = confidence_features(moved, vis, world, np.zeros(T, bool))
    assert f[10, w, F["temporal_residual"]] > base[10, w, F["temporal_residual"]] + 2
    assert f[10, w, F["bone_vs_median"]] > base[10, w, F["bone_vs_median"]] + 0.3
    assert f[10, w, F["bone_vs_mirror"]] > base[10, w, F["bone_vs_mirror"]] + 0.3
    # 2D and 3D heads disagree on the moved wrist only
    assert f[10, w, F["world_in_plane_residual"]] > base[10, w, F["world_in_plane_residual"]] + 1
    # a mask that covers everything but that wrist
    masks = np.ones((T, 300, 200), bool)
    scale = 0.25
    x, y = np.round((moved[10, w] + 0.5) * scale - 0.5).astype(int)
    masks[10, y - 8 : y + 9, x - 8 : x + 9] = False
    sil = Silhouettes(masks, scale, (800, 1200))
    f = confidence_features(moved, vis, world, np.zeros(T, bool), sil)
    assert f[10, w, F["outside_mask"]] > 0.5 and f[9, w, F["outside_mask"]] == 0.0
    # the right elbow behind the torso and drawn over it: the occlusion cue
    e = JOINT_INDEX["r_elbow"]
    behind = kp.copy()
    behind[:, e] = kp[:, JOINT_INDEX["spine"]]
    w3 = world.copy()
    w3[:, e, 2] = 0.25
    f = confidence_features(behind, vis, w3, np.zeros(T, bool))
    assert (f[:, e, F["over_torso_and_behind"]] > 0.2).all()
    assert (f[:, JOINT_INDEX["l_elbow"], F["over_torso_and_behind"]] == 0).all()


def test_frames_without_a_person_have_no_features_and_zero_confidence(person):
    kp, vis, world = person
    vis = vis.copy()
    vis[5] = 0.0
    world = world.copy()
    world[5] = np.nan
    f = confidence_features(kp, vis, world, np.zeros(len(kp), bool))
    assert (f[5] == 0).all()
    c = calibrated_confidence(kp, vis, world, np.zeros(len(kp), bool))
    assert (c[5] == 0).all() and (c[4] > 0).all() and ((c >= 0) & (c <= 1)).all()


def test_the_fit_recovers_a_known_dependence_and_is_calibrated(rng):
    n = 4000
    features = rng.normal(size=(n, NUM_JOINTS, NUM_FEATURES))
    true_logit = 1.0 + 2.0 * features[..., F["visibility_logit"]] - 1.5 * features[..., F["temporal_residual"]]
    right = rng.random((n, NUM_JOINTS)) < 1 / (1 + np.exp(-true_logit))
    model = fit_confidence_model(features[:3000], right[:3000], l2=1e-4)
    s = model.slopes  # standardized features ~ the raw ones here
    assert np.allclose(s[:, F["visibility_logit"]], 2.0, atol=0.25)
    assert np.allclose(s[:, F["temporal_residual"]], -1.5, atol=0.25)
    assert np.abs(np.delete(s, [F["visibility_logit"], F["temporal_residual"]], axis=1)).max() < 0.25
    p = model.predict(features[3000:])
    assert expected_calibration_error(p.ravel(), right[3000:].ravel()) < 0.03
    best = roc_auc((1 / (1 + np.exp(-true_logit[3000:]))).ravel(), right[3000:].ravel())
    assert roc_auc(p.ravel(), right[3000:].ravel()) > best - 0.01


def test_the_model_round_trips_and_refuses_another_feature_list(tmp_path, rng):
    model = ConfidenceModel(
        rng.normal(size=NUM_JOINTS), rng.normal(size=(3, NUM_FEATURES)), rng.normal(size=NUM_FEATURES),
        rng.uniform(0.5, 2, NUM_FEATURES), {"note": "test"},
    )  # fmt: skip
    model.save(tmp_path / "c.json")
    back = ConfidenceModel.load(tmp_path / "c.json")
    x = rng.normal(size=(7, NUM_JOINTS, NUM_FEATURES))
    np.testing.assert_allclose(back.predict(x), model.predict(x))
    data = json.loads((tmp_path / "c.json").read_text())
    data["features"] = data["features"][:-1]
    (tmp_path / "d.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="confidence model for features"):
        ConfidenceModel.load(tmp_path / "d.json")


def test_the_shipped_model_is_fitted_on_renders_and_says_how_it_separates():
    meta = ConfidenceModel.load(CONFIDENCE_MODEL).meta
    assert meta["training_takes"] >= 50
    held_out = meta["held_out"]
    # better than chance on both questions, and calibrated
    assert held_out["auc_right_vs_wrong"] > 0.75 and held_out["auc_visible_vs_hidden"] > 0.5
    assert held_out["ece"] < 0.1


def test_mirrored_frames_swap_the_world_joints_labels(person):
    _, _, world = person
    flips = np.zeros(len(world), bool)
    flips[3] = True
    out = swap_sides(world, flips, LEFT_RIGHT_SWAP)
    np.testing.assert_array_equal(out[3], world[3][LEFT_RIGHT_SWAP])
    np.testing.assert_array_equal(out[4], world[4])


def test_roc_auc_and_calibration_error():
    assert roc_auc(np.array([0.1, 0.2, 0.8, 0.9]), np.array([False, False, True, True])) == 1.0
    assert roc_auc(np.array([0.5, 0.5]), np.array([True, False])) == 0.5
    assert np.isnan(roc_auc(np.array([0.5]), np.array([True])))
    p = np.array([0.25] * 4 + [0.75] * 4)
    y = np.array([1, 0, 0, 0, 1, 1, 1, 0], bool)
    assert expected_calibration_error(p, y) == pytest.approx(0.0)
    assert expected_calibration_error(np.full(4, 0.9), np.zeros(4, bool)) == pytest.approx(0.9)


def test_hybridnet_weights_say_which_confidence_they_were_trained_on():
    assert trained_confidence({"config": {"data": {"detector": "render", "confidence": "calibrated"}}}) == "calibrated"
    assert trained_confidence({"config": {"data": {"detector": "render"}}}) == "visibility"  # before the choice
    assert trained_confidence({"config": {"data": {"detector": "model", "confidence": "calibrated"}}}) == "visibility"
