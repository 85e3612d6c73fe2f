import json

import numpy as np
import pytest

from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.fit.shape import (
    SHAPE_BONES,
    ShapeFitOptions,
    body_summary,
    fit_phenotype,
    unfitted_phenotype_json,
)
from challencap_blender.core.model.body import PHENOTYPES, anny_template
from challencap_blender.core.model.camera import project_points
from challencap_blender.core.model.landmarks import posed_keypoints
from challencap_blender.core.pipeline.options import CaptureOptions
from challencap_blender.core.pipeline.stages import fits_shape
from challencap_blender.references.synthetic_motion import random_poses

K = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])
#: a performer unlike anny's average: long-legged, slim, tall
TRUE_BODY = dict(gender=0.8, age=0.5, muscle=0.4, weight=0.2, height=0.9, proportions=0.9)


def _clip(rng, body, frames=30):
    """A body's motion seen by K: quats (T, 15, 4), root_t (T, 3), its keypoints (T, 15, 2) px
    (exact), and its root-relative keypoints (T, 15, 3) as world landmarks."""
    skeleton = body.skeleton
    theta = random_poses(rng, frames, 0.4, skeleton=skeleton)
    rotvec = np.tile([np.pi, 0.0, 0.0], (frames, 1)) + rng.normal(scale=0.3, size=(frames, 3))
    quats = skeleton.angles_to_quats(theta, rotvec)
    root_t = np.column_stack(
        [rng.normal(scale=0.3, size=frames), rng.normal(scale=0.1, size=frames), 4 + rng.normal(scale=0.3, size=frames)]
    )
    points = posed_keypoints(body, quats, root_t)
    return quats, root_t, project_points(points, K), points - points[:, :1]


def _proportions_error(fitted, true) -> float:
    a = np.array([np.linalg.norm(fitted.joints[i] - fitted.joints[j]) for i, j in SHAPE_BONES])
    b = np.array([np.linalg.norm(true.joints[i] - true.joints[j]) for i, j in SHAPE_BONES])
    return float(np.abs(a * b.sum() / a.sum() - b).mean())


def test_the_fit_recovers_a_performers_proportions_from_their_keypoints(template, rng):
    true = anny_template(**TRUE_BODY)
    quats, root_t, kp, _ = _clip(rng, true)
    conf = np.full(kp.shape[:2], 0.9)
    start_t = root_t * 0.9  # the earlier stages' depth is off with the wrong body
    # without the height held, exact keypoints give the body back, size included (anny's height
    # slider changes the proportions too)
    free = fit_phenotype(
        quats,
        start_t,
        Observations(kp, conf),
        K,
        options=ShapeFitOptions(iterations=4, sigma_prior=10.0, hold_height=False),
    )
    assert _proportions_error(free.template, true) < 0.05 * _proportions_error(template, true)
    assert abs(free.height - true.height) < 0.01
    assert free.reprojection_after < 0.05 * free.reprojection_before
    # the shipped settings (a strong prior: real detections say little): proportions closer,
    # the starting height kept
    fit = fit_phenotype(quats, start_t, Observations(kp, conf), K)
    assert _proportions_error(fit.template, true) < 0.9 * _proportions_error(template, true)
    assert abs(fit.height - template.height) < 0.01
    assert fit.reprojection_after < 0.5 * fit.reprojection_before
    assert set(fit.phenotype) == set(PHENOTYPES) and all(0 <= v <= 1 for v in fit.phenotype.values())
    assert fit.root_t.shape == root_t.shape
    record = json.loads(fit.to_json())
    assert record["fitted"] is True and abs(record["height_m"] - fit.template.height) < 1e-3
    assert "fitted to the clip" in body_summary(fit.to_json()) and f"{fit.height:.2f} m" in fit.summary()


def test_the_world_landmarks_bone_shares_tell_proportions_the_keypoints_miss(rng):
    """Where the keypoints say little (a few frames, much noise), the world landmarks' bone
    shares still pull the proportions towards the performer's."""
    true = anny_template(**TRUE_BODY)
    quats, root_t, kp, world = _clip(rng, true, frames=6)
    noisy = kp + rng.normal(scale=15.0, size=kp.shape)
    conf = np.full(kp.shape[:2], 0.9)
    blind = fit_phenotype(quats, root_t, Observations(noisy, conf), K, options=ShapeFitOptions(lambda_bones=0.0))
    told = fit_phenotype(
        quats, root_t, Observations(noisy, conf, world=world), K, options=ShapeFitOptions(lambda_bones=3.0)
    )
    assert _proportions_error(told.template, true) < 0.8 * _proportions_error(blind.template, true)


def test_the_prior_holds_the_starting_sliders_where_nothing_is_seen(rng):
    quats, root_t, kp, _ = _clip(rng, anny_template(), frames=12)
    start = dict.fromkeys(PHENOTYPES, 0.5) | {"gender": 0.2}
    fit = fit_phenotype(quats, root_t, Observations(kp, np.full(kp.shape[:2], 0.9)), K, start=start)
    assert abs(fit.phenotype["gender"] - 0.2) < 0.25
    with pytest.raises(ValueError, match="confident keypoints"):
        fit_phenotype(quats, root_t, Observations(kp, np.zeros(kp.shape[:2])), K)


def test_only_the_default_body_is_fitted_and_keep_shape_turns_it_off(template):
    assert fits_shape(template, CaptureOptions())
    assert not fits_shape(template, CaptureOptions.from_dict({"keep_shape": True}))
    assert not fits_shape(template, CaptureOptions.from_dict({"template": "rig.npz"}))
    record = json.loads(unfitted_phenotype_json(template))
    assert record["fitted"] is False and record["phenotype"] == template.phenotype
