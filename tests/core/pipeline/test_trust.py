"""Frame trust: its cues, its model and the doubtful stretches."""

import numpy as np
import pytest

from challencap_blender.core.io.motion import Motion
from challencap_blender.core.model.camera import project_points
from challencap_blender.core.pipeline.trust import (
    TRUST_FEATURES,
    TrustModel,
    capture_report,
    doubtful_stretches,
    fit_trust_model,
    frame_trust,
    load_trust_model,
    report_line,
    trust_features,
)
from challencap_blender.references import synthetic_motion as synthetic


@pytest.fixture(scope="module")
def seen_motion(template):
    """A smooth motion whose keypoints are its own joints projected, fully confident."""
    rng = np.random.default_rng(3)
    skeleton = template.skeleton
    theta = synthetic.smooth_motion(synthetic.random_poses(rng, 4, fraction=0.4), 15)
    T = len(theta)
    quats = skeleton.angles_to_quats(theta, synthetic.facing_camera(np.zeros(T)))
    root_t = np.tile([0.0, 0.2, 3.5], (T, 1))
    K = synthetic.portrait_camera().K
    kp = project_points(skeleton.joints_from_quats(quats, root_t), K)
    return Motion(quats=quats, root_t=root_t, conf=np.ones((T, 15)), fps=30.0, rest_joints=template.joints, K=K,
                  keypoints2d=kp, keypoints_conf=np.ones((T, 15)), frame_indices=np.arange(T))  # fmt: skip


def test_doubtful_stretches_join_short_gaps_and_name_their_worst_frame():
    trust = np.array([0.9, 0.4, 0.3, 0.9, 0.2, 0.9, 0.9, 0.9, 0.1, 0.9])
    assert doubtful_stretches(trust) == [(1, 4, 4), (8, 8, 8)]
    assert doubtful_stretches(trust, gap=0) == [(1, 2, 2), (4, 4, 4), (8, 8, 8)]
    assert doubtful_stretches(np.full(5, 0.8)) == []


def test_the_cues_see_a_frame_that_does_not_reproject_or_was_not_fitted(seen_motion):
    T = len(seen_motion)
    kp = seen_motion.keypoints2d.copy()
    kp[10] += 80.0  # the detections of frame 10 far from the motion
    fitted = np.ones(T, bool)
    fitted[20] = False
    m = Motion(**{**seen_motion.__dict__, "keypoints2d": kp, "extras": {"fitted": fitted}})
    f = trust_features(m)
    assert f.shape == (T, len(TRUST_FEATURES)) and np.isfinite(f).all()
    reprojection, not_fitted = f[:, 0], f[:, TRUST_FEATURES.index("not fitted")]
    assert reprojection[10] > 10 * np.delete(reprojection, 10).max()
    assert not_fitted[20] == 1 and not_fitted.sum() == 1


def test_a_fitted_model_round_trips_and_ranks_frames_by_the_cue_it_learnt(seen_motion):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, len(TRUST_FEATURES)))
    wrong = x[:, 0] + 0.3 * rng.normal(size=400) > 1.0  # wrong where the reprojection cue is high
    model = fit_trust_model(x, wrong)
    again = TrustModel.from_dict(model.to_dict())
    np.testing.assert_allclose(again.trust(x), model.trust(x))
    assert model.weights[0] > 0 and ((model.trust(x) < 0.5) == wrong).mean() > 0.9
    with pytest.raises(ValueError, match="features"):
        TrustModel.from_dict({**model.to_dict(), "features": ["something else"]})


def test_the_shipped_model_trusts_a_frame_that_reprojects_more_than_one_that_does_not(seen_motion):
    kp = seen_motion.keypoints2d.copy()
    kp[10] += 150.0
    m = Motion(**{**seen_motion.__dict__, "keypoints2d": kp})
    trust = frame_trust(m, load_trust_model())
    assert ((trust >= 0) & (trust <= 1)).all()
    assert trust[10] < np.delete(trust, 10).min()


def test_the_report_counts_what_the_capture_found(seen_motion):
    trust = np.full(len(seen_motion), 0.9)
    trust[4:7] = 0.2
    extras = {"trust": trust, "identity_switches": np.array([12]), "flight_phases": np.array([[2, 5]]),
              "support_levels": np.zeros((2, 2))}  # fmt: skip
    report = capture_report(Motion(**{**seen_motion.__dict__, "extras": extras}))
    assert report["doubtful_stretches"] == [[4, 6, 4]] and report["doubtful_seconds"] == 0.1
    assert (report["identity_switches"], report["flight_phases"], report["support_levels"]) == (1, 1, 2)
    assert report_line(report).startswith("0.1 s doubtful in 1 stretches (frames 4-6)")


@pytest.mark.slow
def test_the_demo_capture_keeps_its_trust_and_says_its_review(demo_run):
    m = Motion.load(demo_run.out / "motion.npz")
    trust = np.asarray(m.extras["trust"])
    assert trust.shape == (len(m),) and ((trust >= 0) & (trust <= 1)).all()
    assert any(line.startswith("review: ") for line in demo_run.stderr.splitlines())
