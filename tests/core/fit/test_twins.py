import numpy as np
import pytest

from challencap_blender.core.fit import monocular
from challencap_blender.core.fit.options import FitOptions
from challencap_blender.core.fit.solver import Views, levenberg_marquardt
from challencap_blender.core.fit.twins import choose_twin_path, turn_limb_to_twin
from challencap_blender.core.model.camera import project_points
from challencap_blender.core.model.depth_twins import LIMB_CHAINS
from challencap_blender.core.model.skeleton import DOF_NAMES, NUM_DOF
from challencap_blender.references import synthetic_motion as synthetic

T = 60


def _walk_towards_the_camera(skeleton):
    """(R, t, theta) of legs and arms swinging in depth, facing the camera: every limb crosses
    the image plane twice a stride, where its depth twins meet."""
    phase = 2 * np.pi * np.arange(T) / 30.0
    theta = np.zeros((T, NUM_DOF))
    for side, sign in (("l_", 1.0), ("r_", -1.0)):
        theta[:, DOF_NAMES.index(side + "hip.x")] = -0.5 * sign * np.sin(phase)
        theta[:, DOF_NAMES.index(side + "knee.hinge")] = 0.5 + 0.3 * np.cos(phase)
        theta[:, DOF_NAMES.index(side + "shoulder.x")] = 0.5 * sign * np.sin(phase)
        theta[:, DOF_NAMES.index(side + "elbow.hinge")] = 0.8
        theta[:, DOF_NAMES.index(side + "shoulder.z")] = 0.3
    theta = np.clip(theta - skeleton.rest_bend * (np.abs(skeleton.rest_bend) > 0), skeleton.lower, skeleton.upper)
    root = synthetic.facing_camera(np.zeros(T))
    t = np.stack([np.zeros(T), np.full(T, 0.1), np.linspace(3.6, 3.0, T)], 1)
    return root, t, theta


@pytest.fixture
def take(skeleton):
    from challencap_blender.core.model.skeleton import rotvec_to_rotmat

    root, t, theta = _walk_towards_the_camera(skeleton)
    cam = synthetic.portrait_camera()
    K = cam.K
    kp = project_points(skeleton.joints_from_angles(theta, root, t), K)[:, None]
    conf = np.ones((T, 1, 15))
    views = Views(np.eye(3)[None], np.zeros((1, 3)), K[[0, 1], [0, 1]][None], K[[0, 1], [2, 2]][None])
    opts = FitOptions(twin_limbs=True)
    # the truth as a fit finds it: at the energy's minimum nearest the true pose (the pose prior
    # moves it by millimetres), so that a twin is not cheaper than the truth for being a fit
    truth = levenberg_marquardt(views, skeleton, (rotvec_to_rotmat(root), t, theta), kp, conf, opts, 50)
    return views, kp, conf, opts, truth


def _reprojection_px(state, views, rows):
    return float((np.linalg.norm(state.err[rows], axis=-1) * views.f[0, 0]).mean())


def _limb_error(state, truth, limb, rows):
    joints = list(LIMB_CHAINS[limb])
    rel = lambda s: s.pivots[rows][:, joints] - s.pivots[rows][:, :1]  # noqa: E731
    return float(np.linalg.norm(rel(state) - rel(truth), axis=-1).mean())


def test_a_leg_planted_on_its_twin_is_put_back(skeleton, take):
    views, kp, conf, opts, truth = take
    # the left leg swinging away from the camera, planted on its twin (swinging towards it) for
    # half a stride: each frame alone cannot tell, the take's path can
    rows = np.flatnonzero(np.sin(2 * np.pi * np.arange(T) / 30.0) < -0.7)
    rows = rows[rows < 30]
    fitted = truth.subset(np.arange(T))
    start = (truth.R[rows], truth.t[rows], turn_limb_to_twin(skeleton, truth.subset(rows), "left_leg", "both"))
    fitted.put(rows, levenberg_marquardt(views, skeleton, start, kp[rows], conf[rows], opts, 20))
    assert _reprojection_px(fitted, views, rows) < 8.0  # a twin: the camera sees it (nearly) alike
    assert _limb_error(fitted, truth, "left_leg", rows) > 0.1  # ... but it is 10+ cm off in 3D
    chosen, took = choose_twin_path(views, skeleton, kp, conf, fitted, None, opts)
    assert _limb_error(chosen, truth, "left_leg", rows) < 0.02
    assert took[rows, 1 + list(LIMB_CHAINS).index("left_leg")].mean() > 0.9
    assert not took[:, 0].any()  # no body twin was offered


def test_a_body_turned_round_in_depth_is_rejected(skeleton, take):
    views, kp, conf, opts, truth = take
    rows = np.arange(20, 40)
    flip = np.diag([1.0, 1.0, -1.0])
    fitted = truth.subset(np.arange(T))
    fitted.put(rows, levenberg_marquardt(
        views, skeleton, (flip @ truth.R[rows] @ flip, truth.t[rows], truth.theta[rows]), kp[rows], conf[rows], opts, 0
    ))  # fmt: skip
    rel = lambda j: j - j[:, :1]  # noqa: E731
    error = lambda s: np.linalg.norm(rel(s.pivots[rows]) - rel(truth.pivots[rows]), axis=-1).mean()  # noqa: E731
    assert error(fitted) > 0.03
    chosen, took = monocular._twin_path(views, skeleton, kp, conf, fitted, opts, None)
    assert took[rows, 0].mean() >= 0.85
    assert error(chosen) < 0.6 * error(fitted)
    everywhere = np.linalg.norm(rel(chosen.pivots) - rel(truth.pivots), axis=-1).mean(-1)
    # where the fit was right, a twin it took is one the camera and the limits cannot tell
    assert np.median(everywhere) < 0.01


def test_the_path_only_takes_what_the_camera_cannot_tell_apart(skeleton, take):
    views, kp, conf, opts, truth = take
    chosen, took = choose_twin_path(views, skeleton, kp, conf, truth.subset(np.arange(T)), None, opts)
    per_frame = lambda s: (np.linalg.norm(s.err[:, 0], axis=-1) * views.f[0, 0]).mean(-1)  # noqa: E731
    assert (per_frame(chosen) < per_frame(truth) + 2.0).all()
    assert took.shape == (T, 5) and not took[:, 0].any()
