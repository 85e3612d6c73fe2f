"""Robust motion optimization (core/optimize/refine.py) and silhouettes (core/detect/silhouette.py)."""

from dataclasses import replace

import numpy as np
import pytest

from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.detect.silhouette import Silhouettes, SilhouetteWriter, masks_from_background
from challencap_blender.core.model.metrics import mpjpe
from challencap_blender.core.model.skeleton import OBSERVABLE_DOF, rotmat_to_rotvec, rotvec_to_rotmat
from challencap_blender.core.optimize.options import RefineOptions
from challencap_blender.core.optimize.refine import energy_terms, refine_motion
from challencap_blender.core.render.masks import render_masks
from challencap_blender.references import synthetic_motion as synthetic


def _scene(skeleton, rng, T, out_of_plane=0.2, yaw=0.3):
    theta = synthetic.smooth_motion(synthetic.frontal_poses(rng, T // 10 + 2, out_of_plane, skeleton), 10)[:T]
    rv = synthetic.facing_camera(np.linspace(0, yaw, T))
    t = np.array([0.0, 0.1, 3.5]) + np.linspace(0, 0.2, T)[:, None] * np.array([1.0, 0, 0.5])
    cam = synthetic.portrait_camera()
    quats = skeleton.angles_to_quats(theta, rv)
    return theta, rv, t, cam, quats


def _perturbed_take(skeleton, rng, T, yaw=0.3):
    """A synthetic take (_scene) with noisy keypoints and a wobbling, offset start: (joints
    (T, 15, 3), K, keypoints (T, 15, 2), confidence (T, 15), quats_hat, root_t start)."""
    theta, rv, t, cam, quats = _scene(skeleton, rng, T, yaw=yaw)
    joints = skeleton.joints_from_quats(quats, t)
    kp = cam.project(joints) + rng.normal(0, 2.0, (T, 15, 2))
    wobble = 0.15 * np.sin(np.arange(T)[:, None] / 6 + rng.uniform(0, 6, 30))
    quats_hat = skeleton.angles_to_quats(np.clip(theta + wobble, skeleton.lower, skeleton.upper), rv + 0.05)
    return joints, cam.K, kp, np.full((T, 15), 0.9), quats_hat, t + np.array([0.05, -0.04, 0.25])


@pytest.fixture(scope="module")
def small_scene(template):
    rng = np.random.default_rng(7)
    sk = template.skeleton
    theta, rv, t, cam, quats = _scene(sk, rng, 3)
    kp = cam.project(sk.joints_from_quats(quats, t))
    sil = render_masks(template.skin(quats, t), template.faces, cam.K, (cam.width, cam.height))
    pose = (
        np.clip(theta + rng.normal(0, 0.05, theta.shape), sk.lower, sk.upper),
        rv + rng.normal(0, 0.05, rv.shape),
        t + rng.normal(0, 0.03, t.shape),
    )
    quats_hat = sk.angles_to_quats(np.clip(theta + rng.normal(0, 0.05, theta.shape), sk.lower, sk.upper), rv + 0.02)
    return sk, cam, kp, np.full((3, 15), 0.9), sil, pose, quats_hat


def _moved(pose, k, eps):
    """The pose with parameter k (frame-major, 28 per frame) moved by eps."""
    theta, rv, t = (a.copy() for a in pose)
    frame, col = divmod(k, 28)
    if col < 3:
        d = np.zeros(3)
        d[col] = eps
        rv[frame] = rotmat_to_rotvec(rotvec_to_rotmat(d) @ rotvec_to_rotmat(rv[frame]))
    elif col < 6:
        t[frame, col - 3] += eps
    else:
        theta[frame, OBSERVABLE_DOF[col - 6]] += eps
    return theta, rv, t


@pytest.mark.parametrize("term", ["3d", "2d", "temporal", "silhouette", "world", "contact", "flight", "levels", "pin"])
def test_each_energy_gradient_matches_finite_differences(template, small_scene, term):
    sk, cam, kp, conf, sil, pose, quats_hat = small_scene
    # world landmarks: the true joints root-relative, bent a little
    world = cam.world_to_camera(sk.joints_from_quats(quats_hat, np.zeros((3, 3))))
    world = world + np.random.default_rng(3).normal(0, 0.03, world.shape)
    # feet in contact (some more than others) with a tilted ground plane below the body
    contacts = np.array([[0.9, 0.5, 0.2, 0.1], [0.8, 0.4, 0.7, 0.3], [0.6, 0.2, 0.9, 0.9]])
    n = np.array([0.1, -0.95, 0.2])
    n /= np.linalg.norm(n)
    ground = np.concatenate([n, [-n @ np.array([0.0, 0.9, 3.5])]])
    pin_quats, pin_t = np.full((3, 15, 4), np.nan), np.full((3, 3), np.nan)
    pin_quats[1], pin_t[1] = quats_hat[1], pose[2][1] + 0.05  # frame 1 pinned a little away
    seen = Observations(kp, conf, world=world, silhouettes=sil, contacts=contacts, pins=(pin_quats, pin_t))
    opts = RefineOptions(lambda_w=1.0, lambda_c=1.0, lambda_g=1.0, lambda_flight=1.0)
    if term in ("flight", "levels"):  # the world's terms: each heel on its own level, all 3 frames in flight
        from challencap_blender.core.optimize.world import WorldTerms

        heel_d = ground[3] + np.array([[0.0, 0.1], [0.3, 0.0], [0.0, 0.0]])
        ground = WorldTerms(n, heel_d, np.zeros(3, int) if term == "flight" else np.full(3, -1), 30.0)
        term = "contact" if term == "levels" else term
    terms = energy_terms(template, cam.K, quats_hat, seen, pose, opts, ground=ground)
    r, J = terms[term]
    assert np.abs(r).sum() > 0  # the check is not vacuous
    grad = 2 * J.T @ r
    eps = 1e-6
    fd = np.empty_like(grad)
    for k in range(len(grad)):
        # the silhouette boundary stays the one selected at ``pose`` (fixed correspondences)
        plus, minus = (
            energy_terms(template, cam.K, quats_hat, seen, _moved(pose, k, e), opts, pose, ground=ground)
            for e in (eps, -eps)
        )
        fd[k] = ((plus[term][0] ** 2).sum() - (minus[term][0] ** 2).sum()) / (2 * eps)
    np.testing.assert_allclose(grad, fd, atol=1e-6 * np.abs(fd).max())


def test_refinement_recovers_a_perturbed_ground_truth_motion(skeleton, rng):
    joints, K, kp, conf, quats_hat, t0 = _perturbed_take(skeleton, rng, 60)
    before = mpjpe(skeleton.joints_from_quats(quats_hat, t0), joints, root=None)
    result = refine_motion(skeleton, K, quats_hat, t0, Observations(kp, conf))
    after = mpjpe(skeleton.joints_from_quats(result.quats, result.root_t), joints, root=None)
    assert before > 0.25 and after < 0.2 * before, (before, after)
    aligned_before = mpjpe(skeleton.joints_from_quats(quats_hat, t0), joints)
    aligned_after = mpjpe(skeleton.joints_from_quats(result.quats, result.root_t), joints)
    assert aligned_after < 0.6 * aligned_before, (aligned_before, aligned_after)
    for name, (start, end) in result.energies.items():
        assert np.isfinite(start) and np.isfinite(end), name
    assert result.energies["2d"][1] < 0.1 * result.energies["2d"][0]


def test_pinned_poses_are_held_and_their_stretch_follows_while_the_rest_stays(skeleton, rng):
    """The truth pinned on two frames of a wrong stretch: those frames land on it, the stretch
    between them comes nearer the truth, and no frame beyond the pins' reach gets worse by 2 mm."""
    joints, K, kp, conf, quats_hat, t0 = _perturbed_take(skeleton, rng, 90)
    theta, rv, t, _, truth_quats = _scene(skeleton, np.random.default_rng(1234), 90)  # _perturbed_take's truth
    np.testing.assert_allclose(skeleton.joints_from_quats(truth_quats, t), joints, atol=1e-9)
    bad = slice(40, 52)
    quats_hat = quats_hat.copy()
    quats_hat[bad] = skeleton.angles_to_quats(np.clip(theta[bad] + 0.6, skeleton.lower, skeleton.upper), rv[bad])
    kp = kp.copy()
    conf = conf.copy()
    conf[bad] = 0.0  # the detector lost the stretch: only the pins can mend it
    seen = Observations(kp, conf, fps=30.0)
    plain = refine_motion(skeleton, K, quats_hat, t0, seen)
    pin_quats, pin_t = np.full((90, 15, 4), np.nan), np.full((90, 3), np.nan)
    for f in (42, 49):
        pin_quats[f], pin_t[f] = truth_quats[f], t[f]
    pinned = refine_motion(skeleton, K, quats_hat, t0, replace(seen, pins=(pin_quats, pin_t)))
    err = lambda r: np.linalg.norm(skeleton.joints_from_quats(r.quats, r.root_t) - joints, axis=-1).mean(1)  # noqa: E731
    e_plain, e_pinned = err(plain), err(pinned)
    assert e_pinned[[42, 49]].max() < 0.01, e_pinned[[42, 49]]
    assert e_pinned[bad].mean() < 0.5 * e_plain[bad].mean(), (e_plain[bad].mean(), e_pinned[bad].mean())
    far = np.r_[0:20, 72:90]  # beyond the 0.5 s reach of both pins: none worse by 2 mm
    assert (e_pinned[far] - e_plain[far]).max() < 0.002, (e_pinned[far] - e_plain[far]).max()


def test_long_takes_solved_in_windows_match_one_solve_and_stay_smooth_at_the_seams(skeleton, rng):
    """Takes longer than window_frames are solved in overlapping windows, cross-faded: within
    millimetres of one solve of every frame, no jump where windows meet, progress to the end."""
    from challencap_blender.core.optimize.refine import refine_windows

    T = 260
    joints, K, kp, conf, quats_hat, t0 = _perturbed_take(skeleton, rng, T, yaw=1.0)
    windows = refine_windows(T, 100, 32)
    assert windows[0][0] == 0 and windows[-1][1] == T and len(windows) == 4
    assert all(b[0] <= a[1] - 32 for a, b in zip(windows, windows[1:], strict=False))
    whole = refine_motion(skeleton, K, quats_hat, t0, Observations(kp, conf), RefineOptions(window_frames=0))
    seen = []
    windowed = refine_motion(
        skeleton, K, quats_hat, t0, Observations(kp, conf), RefineOptions(window_frames=100, window_overlap=32),
        progress=lambda d, n: seen.append((d, n)),
    )  # fmt: skip
    assert seen[-1][0] == seen[-1][1] and [d for d, _ in seen] == sorted(d for d, _ in seen)
    J_whole = skeleton.joints_from_quats(whole.quats, whole.root_t)
    J_win = skeleton.joints_from_quats(windowed.quats, windowed.root_t)
    np.testing.assert_allclose(windowed.quats, skeleton.angles_to_quats(windowed.theta, windowed.root_rotvec))
    assert np.linalg.norm(J_win - J_whole, axis=-1).max() < 0.005
    assert mpjpe(J_win, joints, root=None) < 1.05 * mpjpe(J_whole, joints, root=None)
    accel = np.linalg.norm(np.diff(J_win, 2, axis=0), axis=-1).max(1)
    accel_whole = np.linalg.norm(np.diff(J_whole, 2, axis=0), axis=-1).max(1)
    assert accel.max() < 1.1 * accel_whole.max()
    for k, (_start, end) in windowed.energies.items():
        assert abs(end - whole.energies[k][1]) < 0.1 * whole.energies[k][1] + 1e-6, k


def test_joint_limits_are_never_violated(skeleton, rng):
    T = 20
    theta, rv, t, cam, quats = _scene(skeleton, rng, T)
    # keypoints of a body bent far beyond its limits, and a network target beyond them too
    wild = theta.copy()
    wild[:, OBSERVABLE_DOF] = np.where(
        rng.random((T, len(OBSERVABLE_DOF))) < 0.5,
        skeleton.lower[OBSERVABLE_DOF] - 1.0,
        skeleton.upper[OBSERVABLE_DOF] + 1.0,
    )
    kp = cam.project(skeleton.joints_from_angles(wild, rv, t))
    quats_hat = skeleton.angles_to_quats(wild, rv)
    result = refine_motion(skeleton, cam.K, quats_hat, t, Observations(kp, np.full((T, 15), 0.95)))
    assert np.all(result.theta >= skeleton.lower - 1e-9) and np.all(result.theta <= skeleton.upper + 1e-9)
    back, _ = skeleton.quats_to_angles(result.quats)
    assert np.all(back[:, OBSERVABLE_DOF] >= skeleton.lower[OBSERVABLE_DOF] - 1e-6) and np.all(
        back[:, OBSERVABLE_DOF] <= skeleton.upper[OBSERVABLE_DOF] + 1e-6
    )


def test_silhouette_term_moves_a_shifted_model_back_onto_its_mask(template, rng):
    sk = template.skeleton
    T = 6
    theta, rv, t, cam, quats = _scene(sk, rng, T)
    t[:] = t[0]  # standing in place: E_T on the translation has nothing to smooth away
    sil = render_masks(template.skin(quats, t), template.faces, cam.K, (cam.width, cam.height))
    shift = np.array([0.06, -0.04, 0.0])
    # no keypoints at all: only the silhouette can tell where the body is
    options = RefineOptions(
        terms=("3d", "silhouette", "temporal"), pose_iterations=0, translation_iterations=12, silhouette_rounds=3
    )
    no_keypoints = np.zeros((T, 15))
    result = refine_motion(
        template,
        cam.K,
        quats,
        t + shift,
        Observations(cam.project(sk.joints_from_quats(quats, t)), no_keypoints, silhouettes=sil),
        options,
    )
    error = np.linalg.norm(result.root_t[:, :2] - t[:, :2], axis=1)  # in the image plane
    assert error.max() < 0.2 * np.linalg.norm(shift[:2]), error
    refit = render_masks(template.skin(result.quats, result.root_t), template.faces, cam.K, (cam.width, cam.height))
    shifted = render_masks(template.skin(quats, t + shift), template.faces, cam.K, (cam.width, cam.height))
    from challencap_blender.core.model.metrics import mask_iou

    assert mask_iou(refit.masks, sil.masks) > mask_iou(shifted.masks, sil.masks) + 10


def test_distorted_masks_are_undistorted_window_by_window_with_the_same_result(template, rng):
    """refine_motion undistorts the masks itself (one window at a time on long takes, so a take's
    masks are never held twice): the same motion as refining on masks undistorted beforehand."""
    sk = template.skeleton
    T = 8
    theta, rv, t, cam, quats = _scene(sk, rng, T)
    sil = render_masks(template.skin(quats, t), template.faces, cam.K, (cam.width, cam.height))
    kp = cam.project(sk.joints_from_quats(quats, t))
    dist = np.array([0.12, -0.05, 0.0, 0.0, 0.0])
    for window in (0, 4):
        o = RefineOptions(window_frames=window, window_overlap=4, pose_iterations=3, translation_iterations=2)
        seen = Observations(kp, np.full((T, 15), 0.9), silhouettes=sil)
        args = (template, cam.K, quats, t + 0.02)
        before = refine_motion(*args, replace(seen, silhouettes=sil.undistort(cam.K, dist)), o)
        inside = refine_motion(*args, replace(seen, distortion=dist), o)
        np.testing.assert_allclose(inside.quats, before.quats, atol=1e-12)
        np.testing.assert_allclose(inside.root_t, before.root_t, atol=1e-12)


def test_bad_input_is_a_clear_error(skeleton):
    K = synthetic.portrait_camera().K
    with pytest.raises(ValueError, match="same T"):
        refine_motion(
            skeleton, K, np.zeros((5, 15, 4)), np.zeros((4, 3)), Observations(np.zeros((5, 15, 2)), np.zeros((5, 15)))
        )
    with pytest.raises(ValueError, match="not one of"):
        RefineOptions(terms=("3d", "silhuette"))
    with pytest.raises(ValueError, match="lambda_t"):
        RefineOptions(lambda_t=-1)


def test_silhouettes_are_held_compressed_and_read_back_exactly(rng):
    """Masks are held as their boxes, bit-packed and compressed (an hour-long take's in tens of
    MB): every way in and out gives the same masks, widths that are no multiple of 8 included,
    and files written with full packed or unpacked masks still load."""
    masks = rng.uniform(size=(5, 7, 13)) < 0.3
    masks[2] = False
    sil = Silhouettes(masks, 0.5, (26, 14))
    assert sil.packed.shape == (5, 7, 2) and sil.shape == (5, 7, 13)
    np.testing.assert_array_equal(sil.masks, masks)
    np.testing.assert_array_equal(sil.frame(3), masks[3])
    assert sil.valid.tolist() == [True, True, False, True, True]
    np.testing.assert_array_equal(sil.subset(slice(1, 4)).masks, masks[1:4])
    np.testing.assert_array_equal(sil.rows_seen(), masks.any(axis=2))
    joined = Silhouettes.concatenate([sil.subset(slice(0, 2)), sil.subset(slice(2, 5))])
    np.testing.assert_array_equal(joined.masks, masks)
    back = Silhouettes.from_arrays(sil.arrays())
    np.testing.assert_array_equal(back.masks, masks)
    assert (back.scale, back.image_size, back.valid.tolist()) == (0.5, (26, 14), sil.valid.tolist())
    np.testing.assert_array_equal(sil.subset(np.array([4, 0, 3, 3])).masks, masks[[4, 0, 3, 3]])
    np.testing.assert_array_equal(sil.subset(sil.valid).masks, masks[sil.valid])
    old = {"sil_masks": masks, "sil_scale": 0.5, "sil_image_size": np.array([26, 14]), "sil_valid": sil.valid}
    np.testing.assert_array_equal(Silhouettes.from_arrays(old).masks, masks)
    old = {k: v for k, v in old.items() if k != "sil_masks"} | {"sil_packed": sil.packed, "sil_width": 13}
    np.testing.assert_array_equal(Silhouettes.from_arrays(old).masks, masks)
    writer = SilhouetteWriter(7, 13)
    for m in masks:
        writer.add(m if m.any() else None)
    np.testing.assert_array_equal(writer.build(0.5, (26, 14)).masks, masks)
    # a person-sized blob in a mostly empty frame costs a small fraction of its packed size
    yy, xx = np.mgrid[:256, :144]
    blob = np.repeat((((xx - 70) / 20) ** 2 + ((yy - 120) / 60) ** 2 <= 1)[None], 50, axis=0)
    held = Silhouettes(blob, 1.0, (144, 256))
    assert held.data.nbytes < 0.05 * held.packed.nbytes
    np.testing.assert_array_equal(held.frame(7), blob[7])
    assert Silhouettes.from_arrays({"keypoints": np.zeros(3)}) is None
    broken = sil.arrays() | {"sil_data": sil.data[::-1].copy()}
    with pytest.raises(ValueError, match="frame 0's silhouette is corrupt"):
        Silhouettes.from_arrays(broken).frame(0)
    with pytest.raises(ValueError, match="do not fit"):
        Silhouettes.from_arrays(sil.arrays() | {"sil_offsets": sil.offsets[:-1]})
    with pytest.raises(ValueError, match="packed masks"):
        Silhouettes(None, 0.5, (26, 14), packed=sil.packed, width=17)
    with pytest.raises(ValueError, match=r"\(T, h, w\)"):
        Silhouettes(masks[0], 0.5, (26, 14))


def test_silhouette_helpers_on_known_shapes(tmp_path):
    import cv2

    h, w = 120, 200
    disk = np.zeros((2, h, w), bool)
    yy, xx = np.mgrid[:h, :w]
    disk[0] = (xx - 100) ** 2 + (yy - 60) ** 2 <= 40**2
    sil = Silhouettes(disk, 1.0, (w, h))
    assert sil.valid.tolist() == [True, False]
    pts, ok = sil.contour_points(32)
    assert ok.tolist() == [True, False]
    radius = np.linalg.norm(pts[0] - [100, 60], axis=1)
    assert np.all(np.abs(radius - 40) < 1.5)
    dist = sil.distance_outside()
    assert dist[0, 60, 100] == 0 and abs(dist[0, 60, 160] - 20) < 1.0
    sil.save(tmp_path / "s.npz")
    back = Silhouettes.load(tmp_path / "s.npz")
    assert np.array_equal(back.masks, sil.masks) and back.scale == 1.0 and back.valid.tolist() == [True, False]
    # background subtraction finds a moving block on a static textured background
    rng = np.random.default_rng(0)
    background = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    path = tmp_path / "moving.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (w, h))
    for f in range(40):
        frame = background.copy()
        frame[30:90, 20 + 3 * f : 60 + 3 * f] = (20, 200, 20)
        writer.write(frame)
    writer.release()
    masks = masks_from_background(path, range(40))
    truth = np.zeros((h, w), bool)
    truth[30:90, 20 + 3 * 30 : 60 + 3 * 30] = True
    inter, union = (masks.masks[30] & truth).sum(), (masks.masks[30] | truth).sum()
    assert inter / union > 0.7


def test_a_large_mask_is_stored_as_averaging_every_pixel_would_store_it(rng):
    """downsample_mask samples a 1080 x 1920 probability mask down to twice the stored size
    before averaging: the same stored mask as averaging it all, to a few boundary pixels."""
    import cv2

    from challencap_blender.core.detect.silhouette import downsample_mask, mask_shape

    (h, w), _ = mask_shape((1080, 1920))
    for blur in (3, 12):  # a sharp-edged mask and one as soft as mediapipe's
        field = cv2.GaussianBlur((rng.random((24, 14)) > 0.5).astype(np.float32), (0, 0), 1.0)
        mask = cv2.GaussianBlur(cv2.resize(field, (1080, 1920)), (0, 0), blur)
        stored = downsample_mask(mask)
        exact = cv2.resize(mask, (w, h), interpolation=cv2.INTER_AREA) >= 0.5
        assert stored.shape == (h, w) == downsample_mask(mask[::2, ::2], image_size=(1080, 1920)).shape
        assert 0.1 < exact.mean() < 0.9
        assert (stored & exact).sum() / (stored | exact).sum() > 0.97
    small = rng.random((70, 42)) > 0.5  # under twice the stored size (40 x 24): averaged as before
    assert np.array_equal(downsample_mask(small, max_side=40), cv2.resize(small.astype(np.float32), (24, 40),
                          interpolation=cv2.INTER_AREA) >= 0.5)  # fmt: skip


def test_world_landmarks_pull_the_bones_to_their_directions_and_outliers_count_less(skeleton, rng):
    """E_W alone (with E_3D/E_T): the bones turn towards the world joints' directions; frames
    whose landmarks are wrong move the motion less than without the robust loss."""
    T = 20
    theta, rv, t, cam, quats = _scene(skeleton, rng, T)
    truth = skeleton.joints_from_quats(quats, t)  # camera frame
    wobble = 0.25 * np.sin(np.arange(T)[:, None] / 5 + rng.uniform(0, 6, 30))
    quats_hat = skeleton.angles_to_quats(np.clip(theta + wobble, skeleton.lower, skeleton.upper), rv)
    world = truth - truth[:, :1]
    kp, conf = cam.project(truth), np.full((T, 15), 0.9)
    opts = RefineOptions(lambda_w=10.0, terms=("3d", "temporal", "world"))
    before = mpjpe(skeleton.joints_from_quats(quats_hat, t), truth)
    result = refine_motion(skeleton, cam.K, quats_hat, t, Observations(kp, conf, world=world), opts)
    after = mpjpe(skeleton.joints_from_quats(result.quats, result.root_t), truth)
    assert after < 0.5 * before, (before, after)
    assert result.energies["world"][1] < 0.2 * result.energies["world"][0]
    # frames 8-11's landmarks turned 90 degrees (a wrong guess): with the Cauchy loss they pull
    # those frames off less than a plain least-squares E_W would
    from scipy.spatial.transform import Rotation

    bad = world.copy()
    bad[8:12] = Rotation.from_euler("y", 90, degrees=True).apply(world[8:12].reshape(-1, 3)).reshape(4, 15, 3)
    robust = refine_motion(skeleton, cam.K, quats_hat, t, Observations(kp, conf, world=bad), opts)
    plain_opts = RefineOptions(lambda_w=10.0, terms=("3d", "temporal", "world"), world_outlier=1e6)
    plain = refine_motion(skeleton, cam.K, quats_hat, t, Observations(kp, conf, world=bad), plain_opts)

    def err(r):
        return mpjpe(skeleton.joints_from_quats(r.quats, r.root_t)[8:12], truth[8:12])

    assert err(robust) < 0.8 * err(plain), (err(robust), err(plain))
    with pytest.raises(ValueError, match="world joints must be"):
        refine_motion(skeleton, cam.K, quats_hat, t, Observations(kp, conf, world=world[:5]), opts)


def test_feet_in_contact_stay_still_on_the_ground_plane(template, rng):
    """E_C with E_3D/E_T only: where the heels are in contact, a target motion whose ankles
    slide and float is pulled to still ankles at their rest height over a tilted ground; where
    the contact probability is 0 the term is off."""
    from challencap_blender.core.optimize.ground import ankle_heights

    sk = template.skeleton
    T = 20
    theta, rv, t, cam, quats = _scene(sk, rng, T, yaw=0.0)
    t = t + np.sin(np.arange(T) / 3)[:, None] * np.array([0.03, 0.02, 0.04])  # root wobble: ankles slide
    ankles = sk.joints_from_quats(quats, t)[:, [11, 14]]
    n = np.array([0.05, -0.97, 0.2])
    n /= np.linalg.norm(n)
    h = ankle_heights(template)
    ground = np.concatenate([n, [-float(np.median(ankles @ n - h))]])
    contacts = np.zeros((T, 4))
    contacts[:, [0, 2]] = 1.0
    kp, conf = cam.project(sk.joints_from_quats(quats, t)), np.zeros((T, 15))
    opts = RefineOptions(lambda_c=10.0, lambda_g=10.0, terms=("3d", "temporal", "contact"))

    def slide_and_height(r):
        a = sk.joints_from_quats(r.quats if hasattr(r, "quats") else r[0], r.root_t if hasattr(r, "root_t") else r[1])
        a = a[:, [11, 14]]
        return np.linalg.norm(np.diff(a, axis=0), axis=-1).mean(), np.abs(a @ n + ground[3] - h).mean()

    slide0, height0 = slide_and_height((quats, t))
    result = refine_motion(template, cam.K, quats, t, Observations(kp, conf, contacts=contacts), opts, ground=ground)
    slide1, height1 = slide_and_height(result)
    assert slide1 < 0.3 * slide0 and height1 < 0.3 * height0, (slide0, slide1, height0, height1)
    free = refine_motion(template, cam.K, quats, t, Observations(kp, conf, contacts=0 * contacts), opts, ground=ground)
    off = refine_motion(sk, cam.K, quats, t, Observations(kp, conf), RefineOptions(terms=("3d", "temporal")))
    np.testing.assert_allclose(free.root_t, off.root_t, atol=1e-9)
    with pytest.raises(ValueError, match="needs both"):
        refine_motion(sk, cam.K, quats, t, Observations(kp, conf, contacts=contacts), opts)
    with pytest.raises(ValueError, match="contacts must be"):
        refine_motion(sk, cam.K, quats, t, Observations(kp, conf, contacts=contacts[:3]), opts, ground=ground)


def test_smoothness_trades_jitter_for_following_the_keypoints(skeleton, rng):
    """--smoothness scales E_T (core/pipeline/options.py): on jittery keypoints a higher S gives a motion
    that accelerates less, a lower S one that follows the keypoints more closely; 0.5 keeps the
    chosen λ_T."""
    from dataclasses import replace

    from challencap_blender.core.model.metrics import acceleration_error
    from challencap_blender.core.pipeline.options import CaptureOptions, smoothness_factor, solver_options

    assert smoothness_factor(0.5) == 1.0 and smoothness_factor(0.0) == pytest.approx(0.01)
    assert smoothness_factor(1.0) == pytest.approx(100.0)
    with pytest.raises(ValueError, match="smoothness"):
        smoothness_factor(1.5)
    with pytest.raises(ValueError, match="smoothness"):
        CaptureOptions.from_dict({"smoothness": -0.1})
    default = CaptureOptions()
    refine, ends = solver_options(default)
    assert refine == default.optimization and ends == default.extremities
    smooth_refine, smooth_ends = solver_options(CaptureOptions.from_dict({"smoothness": 0.75}))
    assert smooth_refine.lambda_t == pytest.approx(10 * default.optimization.lambda_t)
    assert smooth_ends.sigma_step == pytest.approx(default.extremities.sigma_step / np.sqrt(10))

    T = 40
    theta, rv, t, cam, quats = _scene(skeleton, rng, T)
    joints = skeleton.joints_from_quats(quats, t)
    kp = cam.project(joints) + rng.normal(0, 6.0, (T, 15, 2))
    conf = np.full((T, 15), 0.9)
    results = {}
    for s in (0.25, 0.5, 0.75):
        opts = replace(RefineOptions(), lambda_t=RefineOptions().lambda_t * smoothness_factor(s))
        r = refine_motion(skeleton, cam.K, quats, t, Observations(kp, conf), opts)
        pred = skeleton.joints_from_quats(r.quats, r.root_t)
        reprojection = np.linalg.norm(cam.project(pred) - kp, axis=-1).mean()
        results[s] = (acceleration_error(pred, joints), reprojection)
    accel = [results[s][0] for s in (0.25, 0.5, 0.75)]
    follow = [results[s][1] for s in (0.25, 0.5, 0.75)]
    assert accel[0] > accel[1] > accel[2], results
    assert follow[0] < follow[1] < follow[2], results


def test_the_block_tridiagonal_solve_matches_a_dense_solve_and_rejects_indefinite_systems():
    """The LM step's block Cholesky against numpy's dense solve of the same (T n x T n) system,
    for one frame and many; a system that is not positive definite raises LinAlgError (the LM
    loop then raises its damping)."""
    from challencap_blender.core.optimize.solver import solve_block_tridiagonal

    rng = np.random.default_rng(11)
    for T, n in ((1, 5), (2, 3), (40, 7)):
        frame = np.arange(T * n) // n
        A = rng.normal(size=(T * n, T * n)) * (np.abs(np.subtract.outer(frame, frame)) <= 1)
        A = A + A.T + np.eye(T * n) * 2 * np.abs(A).sum(1).max()  # symmetric, diagonally dominant
        D = np.stack([A[t * n : (t + 1) * n, t * n : (t + 1) * n] for t in range(T)])
        B = np.zeros((T - 1, n, n))
        for t in range(T - 1):
            B[t] = A[t * n : (t + 1) * n, (t + 1) * n : (t + 2) * n]
        g = rng.normal(size=(T, n))
        x = solve_block_tridiagonal(D, B, g)
        np.testing.assert_allclose(x.ravel(), np.linalg.solve(A, g.ravel()), rtol=1e-10, atol=1e-12)
    D[3] = -np.eye(n)
    with pytest.raises(np.linalg.LinAlgError):
        solve_block_tridiagonal(D, B, g)


def _beside_in_child(queue):
    from challencap_blender.core.optimize import energies

    queue.put(energies.beside(energies.THREAD_FRAMES, sum, [1, 2, 3]).result(timeout=20))


def test_the_silhouette_thread_works_in_a_forked_child_too():
    """E_S runs on a second thread (energies.beside). A child forked after the parent made its
    thread (a process pool with fork) must get its own, not wait forever on the parent's."""
    import multiprocessing

    from challencap_blender.core.optimize import energies

    assert energies.beside(energies.THREAD_FRAMES, sum, [4, 5]).result(timeout=20) == 9
    assert energies.beside(energies.THREAD_FRAMES, sum, [4, 5]).result(timeout=20) == 9  # the same thread again
    assert energies.beside(1, sum, [4, 5]).result() == 9  # short solves stay on this thread
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_beside_in_child, args=(queue,))
    child.start()
    try:
        assert queue.get(timeout=30) == 6
    finally:
        child.join(30)
        if child.is_alive():
            child.kill()


def test_silhouette_terms_on_their_thread_are_the_same_as_inline(template, small_scene, monkeypatch):
    """E_S computed beside the other terms gives the very same residuals and Jacobians."""
    from challencap_blender.core.optimize import energies

    sk, cam, kp, conf, sil, pose, quats_hat = small_scene
    inline = energy_terms(template, cam.K, quats_hat, Observations(kp, conf, silhouettes=sil), pose, RefineOptions())
    monkeypatch.setattr(energies, "THREAD_FRAMES", 1)
    threaded = energy_terms(template, cam.K, quats_hat, Observations(kp, conf, silhouettes=sil), pose, RefineOptions())
    assert set(threaded) == set(inline) and "silhouette" in inline
    for name in inline:
        np.testing.assert_array_equal(threaded[name][0], inline[name][0])
        np.testing.assert_array_equal(threaded[name][1], inline[name][1])


def test_pin_weights_interpolate_between_close_pins_and_leave_the_rest_alone():
    """Between two pins at most ``bridge`` frames apart each frame takes a linear blend of their
    corrections (summing to 1); pins further apart, and frames beyond the outer pins, take none."""
    from challencap_blender.core.optimize.refine import pin_weights

    pinned = np.array([10, 16, 40])
    w = pin_weights(50, pinned, reach=0, bridge=10)
    np.testing.assert_allclose(w[pinned], np.eye(3))
    np.testing.assert_allclose(w[13], [0.5, 0.5, 0.0])
    np.testing.assert_allclose(w[11:16].sum(1), 1.0)
    np.testing.assert_allclose(w[11:16, 1], np.arange(1, 6) / 6)
    assert not w[np.r_[0:10, 17:40, 41:50]].any()  # 16 -> 40 is beyond the bridge
    faded = pin_weights(50, pinned, reach=4, bridge=10)
    np.testing.assert_allclose(faded[11:16], w[11:16])  # the bridge wins over the fade between its pins
    np.testing.assert_allclose(faded[[8, 18, 43]], [[0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.25]])
