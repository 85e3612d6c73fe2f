import numpy as np
import pytest
from support.paths import DATA

from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.fit.monocular import fit_monocular, fit_multiview, triangulate
from challencap_blender.core.fit.options import FitOptions
from challencap_blender.core.model.camera import project_points
from challencap_blender.references import synthetic_motion as synthetic


def root_aligned_mpjpe(a, b):
    return float(np.linalg.norm((a - a[:, :1]) - (b - b[:, :1]), axis=-1).mean())


def _frontal_sequence(skeleton, rng, T=120):
    keys = synthetic.frontal_poses(rng, T // 15 + 2)
    theta = synthetic.smooth_motion(keys, 15)[:T]
    yaw = np.interp(np.arange(T), np.arange(len(keys)) * 15, rng.uniform(-0.3, 0.3, len(keys)))
    root = synthetic.facing_camera(yaw)
    t = np.stack([np.linspace(-0.2, 0.2, T), np.full(T, 0.1), np.linspace(2.6, 3.2, T)], 1)
    return skeleton.joints_from_angles(theta, root, t), theta


def test_monocular_fit_recovers_frontal_motion(skeleton, rng):
    joints, _ = _frontal_sequence(skeleton, rng)
    cam = synthetic.portrait_camera()
    kp = project_points(joints, cam.K) + rng.normal(0, 2.0, joints.shape[:2] + (2,))
    result = fit_monocular(skeleton, cam.K, Observations(kp, np.ones(joints.shape[:2])))
    fitted = skeleton.joints_from_angles(result.theta, result.root_rotvec, result.root_t)
    assert root_aligned_mpjpe(fitted, joints) < 0.025
    # the absolute position is right too (depth from the template's bone lengths)
    assert np.abs(fitted[:, 0] - joints[:, 0]).mean() < 0.08
    assert result.fitted.all()
    quats = result.quats(skeleton)
    assert quats.shape == (len(joints), 15, 4)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-9)


def test_monocular_fit_of_unrelated_frames_from_cold_starts(skeleton, rng):
    theta = synthetic.frontal_poses(rng, 60)
    root = synthetic.facing_camera(rng.uniform(-0.3, 0.3, 60))
    t = np.stack([rng.uniform(-0.3, 0.3, 60), rng.uniform(-0.2, 0.2, 60), rng.uniform(2.5, 3.5, 60)], 1)
    joints = skeleton.joints_from_angles(theta, root, t)
    cam = synthetic.portrait_camera()
    kp = project_points(joints, cam.K) + rng.normal(0, 2.0, joints.shape[:2] + (2,))
    result = fit_monocular(skeleton, cam.K, Observations(kp, np.ones((60, 15))), FitOptions(keyframe_step=1))
    fitted = skeleton.joints_from_angles(result.theta, result.root_rotvec, result.root_t)
    assert root_aligned_mpjpe(fitted, joints) < 0.025


def test_fit_respects_joint_limits_and_ignores_unconfident_joints(skeleton, rng):
    from challencap_blender.core.model.skeleton import JOINT_INDEX

    joints, _ = _frontal_sequence(skeleton, rng, T=30)
    cam = synthetic.portrait_camera()
    kp = project_points(joints, cam.K)
    conf = np.ones((30, 15))
    wrist = JOINT_INDEX["l_wrist"]
    kp[:, wrist] += 400.0  # a wild detection ...
    conf[:, wrist] = 0.1  # ... that the detector itself doubts
    result = fit_monocular(skeleton, cam.K, Observations(kp, conf))
    assert np.all(result.theta >= skeleton.lower - 1e-12) and np.all(result.theta <= skeleton.upper + 1e-12)
    fitted = skeleton.joints_from_angles(result.theta, result.root_rotvec, result.root_t)
    others = [j for j in range(15) if j != wrist]
    reproj = np.linalg.norm(project_points(fitted, cam.K)[:, others] - kp[:, others], axis=-1)
    assert reproj.mean() < 2.0


def test_frames_without_a_person_are_interpolated_and_flagged(skeleton, rng):
    joints, _ = _frontal_sequence(skeleton, rng, T=40)
    cam = synthetic.portrait_camera()
    kp = project_points(joints, cam.K)
    conf = np.ones((40, 15))
    conf[10:14] = 0.0
    result = fit_monocular(skeleton, cam.K, Observations(kp, conf))
    assert not result.fitted[10:14].any() and result.fitted[:10].all() and result.fitted[14:].all()
    fitted = skeleton.joints_from_angles(result.theta, result.root_rotvec, result.root_t)
    assert np.isfinite(fitted).all()
    # interpolated pelvis lies between its neighbours
    assert np.linalg.norm(fitted[12, 0] - joints[12, 0]) < 0.1


def test_fit_with_nobody_is_a_clear_error(skeleton):
    with pytest.raises(ValueError, match="nobody to fit"):
        fit_monocular(skeleton, synthetic.portrait_camera().K, Observations(np.zeros((5, 15, 2)), np.zeros((5, 15))))
    with pytest.raises(ValueError, match=r"\(T, 15, 2\)"):
        fit_monocular(skeleton, synthetic.portrait_camera().K, Observations(np.zeros((5, 14, 2)), np.zeros((5, 14))))


def test_multiview_fit_is_accurate(skeleton, rng):
    cams = synthetic.ring_of_cameras(4)
    theta = synthetic.random_poses(rng, 40)  # general poses: no frontal restriction needed
    root = synthetic.facing_camera(rng.uniform(-np.pi, np.pi, 40))
    t = np.stack([rng.uniform(-0.2, 0.2, 40), np.zeros(40), rng.uniform(2.8, 3.2, 40)], 1)
    joints = skeleton.joints_from_angles(theta, root, t)
    kp = np.stack([c.project(joints) for c in cams], 1) + rng.normal(0, 2.0, (40, 4, 15, 2))
    conf = np.ones((40, 4, 15))
    conf[:, 1, 5] = 0.0  # one view misses a wrist: the others still see it
    result = fit_multiview(skeleton, cams, kp, conf)
    fitted = skeleton.joints_from_angles(result.theta, result.root_rotvec, result.root_t)
    assert root_aligned_mpjpe(fitted, joints) < 0.010
    assert np.linalg.norm(fitted - joints, axis=-1).mean() < 0.010
    assert np.all(result.theta >= skeleton.lower - 1e-12) and np.all(result.theta <= skeleton.upper + 1e-12)
    # triangulation on its own agrees with the truth to a few mm
    pts, views = triangulate(cams, kp, conf)
    assert views[:, 5].min() == 3
    assert np.nanmean(np.linalg.norm(pts - joints, axis=-1)) < 0.01


def test_solving_in_blocks_changes_nothing(skeleton, rng):
    """Long videos are solved in blocks of max_batch problems (bounded memory): same answer."""
    joints, _ = _frontal_sequence(skeleton, rng, T=30)
    cam = synthetic.portrait_camera()
    kp = project_points(joints, cam.K) + rng.normal(0, 2.0, joints.shape[:2] + (2,))
    whole = fit_monocular(skeleton, cam.K, Observations(kp, np.ones((30, 15))))
    blocks = fit_monocular(skeleton, cam.K, Observations(kp, np.ones((30, 15))), FitOptions(max_batch=7))
    np.testing.assert_allclose(blocks.theta, whole.theta, atol=1e-10)
    np.testing.assert_allclose(blocks.root_t, whole.root_t, atol=1e-10)


def test_fitting_in_windows_changes_nothing(skeleton, rng):
    """Long takes are fitted in overlapping windows (bounded memory): each window keeps only
    frames its neighbour sweeps cannot reach past, so the answer is the whole take's, gaps
    across a window's edge and a ragged last window included."""
    from challencap_blender.core.fit.monocular import fit_windows

    joints, _ = _frontal_sequence(skeleton, rng, T=150)
    cam = synthetic.portrait_camera()
    kp = project_points(joints, cam.K) + rng.normal(0, 2.0, joints.shape[:2] + (2,))
    conf = np.ones((150, 15))
    conf[52:61] = 0.0  # nobody across the first window's edge
    conf[::17, 3] = 0.0  # a keypoint the detector drops now and then
    whole = fit_monocular(skeleton, cam.K, Observations(kp, conf), FitOptions(window_frames=0))
    windows = fit_windows(int(whole.fitted.sum()), 48, 8, align=4)
    assert len(windows) > 3
    kept = np.concatenate([np.arange(a, b) for _, _, a, b in windows])
    np.testing.assert_array_equal(kept, np.arange(whole.fitted.sum()))  # the kept ranges tile the take
    for first, last, keep_first, keep_last in windows:
        assert first % 4 == 0 and first <= keep_first - min(8, keep_first) and last >= min(keep_last + 8, len(kept))
    windowed = fit_monocular(skeleton, cam.K, Observations(kp, conf), FitOptions(window_frames=48))
    for name in ("theta", "root_rotvec", "root_t", "cost", "fitted"):
        np.testing.assert_allclose(getattr(windowed, name), getattr(whole, name), atol=1e-10, err_msg=name)


def test_offset_keypoints_have_exact_jacobians_and_are_fitted_as_defined(template, rng):
    """Keypoints carried rigidly by the parent bones (the detector's definitions,
    core.model.landmarks.keypoint_offsets): pose_jacobian with the joints as pivots matches finite
    differences, and a fit told the offsets recovers a motion whose keypoints are those points
    better than one that takes them for the joints."""
    from challencap_blender.core.model.kinematics import POSE_PARAMS, fk_with_axes, offset_points, pose_jacobian
    from challencap_blender.core.model.landmarks import keypoint_offsets
    from challencap_blender.core.model.skeleton import OBSERVABLE_DOF, rotvec_to_rotmat

    sk = template.skeleton
    offsets = keypoint_offsets(template, joints=None)
    assert offsets.shape == (15, 3) and 0.005 < np.abs(offsets).max() < 0.1
    theta = np.clip(rng.normal(0, 0.4, (1, 30)), sk.lower, sk.upper)
    R, t = rotvec_to_rotmat(rng.normal(0, 1, (1, 3))), rng.normal(0, 1, (1, 3))

    def points(R, t, theta):
        pos, _, glob = fk_with_axes(sk, R, t, theta, rotations=True)
        return offset_points(pos, glob, offsets)

    pos, axes, glob = fk_with_axes(sk, R, t, theta, rotations=True)
    J = pose_jacobian(offset_points(pos, glob, offsets), axes, t, pos)[0]
    eps = 1e-6
    for k in range(POSE_PARAMS):
        d = np.zeros(POSE_PARAMS)
        d[k] = eps
        th = theta.copy()
        th[0, OBSERVABLE_DOF] += d[6:]
        moved = points(rotvec_to_rotmat(d[None, :3]) @ R, t + d[3:6], th)[0]
        np.testing.assert_allclose((moved - points(R, t, theta)[0]) / eps, J[..., k], atol=1e-5)
    cam = synthetic.portrait_camera()
    T = 40
    keys = synthetic.frontal_poses(rng, T // 10 + 2)
    theta = synthetic.smooth_motion(keys, 10)[:T]
    root = synthetic.facing_camera(np.zeros(T))
    t = np.tile([0.0, 0.1, 3.0], (T, 1))
    p, _, g = fk_with_axes(sk, rotvec_to_rotmat(root), t, theta, rotations=True)
    kp = project_points(offset_points(p, g, offsets), cam.K)
    with_offsets = fit_monocular(sk, cam.K, Observations(kp, np.ones((T, 15))), keypoint_offsets=offsets)
    plain = fit_monocular(sk, cam.K, Observations(kp, np.ones((T, 15))))
    err = lambda r: root_aligned_mpjpe(sk.joints_from_angles(r.theta, r.root_rotvec, r.root_t), p)  # noqa: E731
    assert err(with_offsets) < 0.5 * err(plain), (err(with_offsets), err(plain))


def test_world_landmarks_choose_the_right_depth_twin(skeleton, rng):
    """Poses turned out of the image plane, seen by one camera, where the 2D cost can hardly
    tell a torso from its depth twin: mediapipe-like world joints (the truth, root-relative, a
    little noisy) steer the choice. World joints mirrored in depth steer it the wrong way (so the
    cue is used), the true ones do no harm, and without world joints nothing changes."""
    from challencap_blender.core.model.metrics import mpjpe

    T = 30
    theta = synthetic.smooth_motion(synthetic.random_poses(rng, T // 10 + 2, 0.4, skeleton=skeleton), 10)[:T]
    root = synthetic.facing_camera(np.linspace(-1.2, 1.2, T))
    t = np.tile([0.0, 0.1, 3.0], (T, 1))
    joints = skeleton.joints_from_angles(theta, root, t)
    cam = synthetic.portrait_camera()
    kp = project_points(joints, cam.K) + rng.normal(0, 1.0, (T, 15, 2))
    world = joints - joints[:, :1] + rng.normal(0, 0.02, joints.shape)
    mirrored = world * np.array([1.0, 1.0, -1.0])

    def err(options, w=None):
        r = fit_monocular(skeleton, cam.K, Observations(kp, np.ones((T, 15)), world=w), options)
        return mpjpe(skeleton.joints_from_angles(r.theta, r.root_rotvec, r.root_t), joints)

    plain = err(FitOptions(world_choice=0.0))
    assert err(FitOptions(world_choice=1.0), world) <= plain + 1e-3
    assert err(FitOptions(world_choice=1.0), mirrored) > plain + 0.01
    assert err(FitOptions(world_choice=1.0)) == plain


def test_world_landmarks_vote_on_each_limbs_start(skeleton, rng):
    """Cold starts (every frame a keyframe) on general poses: each limb's start is chosen with the
    world joints' bone directions too (``world_limbs``). The true ones (a little noisy) do no
    harm; ones mirrored in depth steer the limbs wrong (so the vote is used; the torso's twin
    vote is off); without world joints nothing changes."""
    from challencap_blender.core.model.metrics import mpjpe

    T = 40
    theta = synthetic.random_poses(rng, T, 0.6, skeleton=skeleton)
    joints = skeleton.joints_from_angles(
        theta, synthetic.facing_camera(rng.uniform(-0.5, 0.5, T)), np.tile([0, 0.1, 3.0], (T, 1))
    )
    cam = synthetic.portrait_camera()
    kp = project_points(joints, cam.K) + rng.normal(0, 1.0, (T, 15, 2))
    world = joints - joints[:, :1] + rng.normal(0, 0.02, joints.shape)
    mirrored = world * np.array([1.0, 1.0, -1.0])

    def err(world_limbs, w=None):
        opts = FitOptions(world_choice=0.0, world_limbs=world_limbs, keyframe_step=1, sweeps=0)
        r = fit_monocular(skeleton, cam.K, Observations(kp, np.ones((T, 15)), world=w), opts)
        return mpjpe(skeleton.joints_from_angles(r.theta, r.root_rotvec, r.root_t), joints)

    plain = err(0.0)
    assert err(1.0, world) <= plain + 1e-3
    assert err(1.0, mirrored) > plain + 0.005
    assert err(1.0) == plain


def test_frames_the_keypoints_barely_see_do_not_break_the_fit(template):
    """Eight real frames (a held-out take rendered and seen by mediapipe) whose keypoints are
    all but unconfident once stopped the cold start's solver with a singular matrix; now they fit."""

    from challencap_blender.core.model.landmarks import keypoint_offsets

    d = np.load(DATA / "unseen_frames_fit.npz")
    fit = fit_monocular(
        template.skeleton,
        d["K"],
        Observations(d["keypoints"].astype(float), d["conf"].astype(float), world=d["world"].astype(float)),
        keypoint_offsets=keypoint_offsets(template),
    )
    assert np.isfinite(fit.quats(template.skeleton)).all() and np.isfinite(fit.root_t).all()
