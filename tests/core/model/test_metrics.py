import numpy as np
import pytest

from challencap_blender.core.model import metrics
from challencap_blender.core.model.skeleton import rotvec_to_rotmat


def test_mpjpe_hand_checked():
    ref = np.zeros((2, 15, 3))
    pred = ref.copy()
    pred[:, 3] = [0.03, 0.04, 0.0]  # 5 cm on one joint of 15
    assert metrics.mpjpe(pred, ref) == pytest.approx(0.05 / 15)
    # a shift of everything is invisible root-aligned, not absolute
    assert metrics.mpjpe(ref + 1.0, ref) == pytest.approx(0.0)
    assert metrics.mpjpe(ref + [0.3, 0.4, 0], ref, root=None) == pytest.approx(0.5)


def test_pa_mpjpe_removes_similarity_transforms(rng):
    ref = rng.normal(size=(5, 15, 3))
    R = rotvec_to_rotmat(rng.normal(size=(5, 3)))
    pred = 1.7 * ref @ np.swapaxes(R, 1, 2) + rng.normal(size=(5, 1, 3))
    assert metrics.pa_mpjpe(pred, ref) == pytest.approx(0.0, abs=1e-9)
    assert metrics.mpjpe(pred, ref) > 0.1
    # a reflection is not a rotation: it stays an error
    assert metrics.pa_mpjpe(ref * [-1, 1, 1], ref) > 0.05


def test_pck_counts_joints_within_a_torso_fraction():
    ref = np.zeros((1, 15, 3))
    ref[0, 2] = [0, 0.5, 0]  # neck 0.5 m above the pelvis: torso = 0.5
    pred = ref.copy()
    pred[0, 5] += [0.2, 0, 0]  # 0.4 torso off: inside @0.5, outside @0.3
    pred[0, 8] += [0.3, 0, 0]  # 0.6 torso off: outside both
    assert metrics.pck(pred, ref, 0.5) == pytest.approx(100 * 14 / 15)
    assert metrics.pck(pred, ref, 0.3) == pytest.approx(100 * 13 / 15)


def test_acceleration_foot_sliding_and_iou():
    t = np.arange(10.0)
    ref = np.zeros((10, 15, 3))
    ref[..., 0] = t[:, None]  # constant velocity: no acceleration
    jitter = ref.copy()
    jitter[5, :, 0] += 0.1
    assert metrics.acceleration_error(ref, ref) == 0.0
    # the error (0.1 at frame 5) has second differences +0.1, -0.2, +0.1 among 8 frames
    assert metrics.acceleration_error(jitter, ref) == pytest.approx((0.1 + 0.2 + 0.1) / 8)
    walk = np.zeros((4, 15, 3))
    walk[:, 2] = [0, 1, 0]  # neck up: up = +y
    walk[:, 11, 0] = [0, 0.01, 0.02, 0.02]  # left ankle slides 1 cm twice while planted
    still = np.zeros((4, 15, 3))
    still[:, 14, 0] = [0.0, 0.001, 0.01, 0.012]  # the right ankle: a step of 9 mm between 1 and 2
    assert metrics.still_ankles(still).tolist() == [[False, False], [True, True], [True, False], [True, True]]
    contact = np.array([[True, True]] * 4)
    assert metrics.foot_sliding(walk, contact) == pytest.approx((0.01 + 0.01 + 0 + 0 + 0 + 0) / 6)
    a = np.zeros((1, 4, 4), bool)
    b = a.copy()
    a[0, :2] = True
    b[0, 1:3] = True
    assert metrics.mask_iou(a, b) == pytest.approx(100 * 4 / 12)


def test_one_euro_smooths_noise_and_follows_a_step():
    from challencap_blender.core.model.filters import one_euro, one_euro_quats

    rng = np.random.default_rng(0)
    # a still signal: the noise is smoothed away (a 0.5 Hz first-order low-pass keeps ~1/4 of it)
    clean = np.full((300, 1), 0.7)
    noisy = clean + rng.normal(scale=0.05, size=clean.shape)
    smooth = one_euro(noisy, 30.0, min_cutoff=0.5)
    assert np.abs(smooth - clean)[30:].mean() < 0.4 * np.abs(noisy - clean)[30:].mean()
    # a step: a large beta follows it faster than none
    step = np.r_[np.zeros(30), np.ones(30)][:, None]
    slow, fast = one_euro(step, 30.0, 0.5, 0.0), one_euro(step, 30.0, 0.5, 10.0)
    assert fast[35, 0] > slow[35, 0] + 0.1
    # quaternions: unit, sign flips in the input don't matter
    q = rng.normal(size=(40, 15, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.cumsum(q * 0.05, 0) + np.array([1.0, 0, 0, 0])
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    signs = rng.choice([-1.0, 1.0], (40, 15, 1))
    a, b = one_euro_quats(q, 30.0), one_euro_quats(q * signs, 30.0)
    np.testing.assert_allclose(np.linalg.norm(a, axis=-1), 1.0)
    np.testing.assert_allclose(np.abs((a * b).sum(-1)), 1.0, atol=1e-9)
    with pytest.raises(ValueError):
        one_euro(noisy, 30.0, min_cutoff=0.0)


def test_body_turn_is_the_angle_of_the_whole_body_rotation(rng):
    from scipy.spatial.transform import Rotation

    from challencap_blender.core.model.metrics import body_turn
    from challencap_blender.core.model.skeleton import JOINT_INDEX

    rest = rng.normal(size=(15, 3))
    angles = np.radians([0.0, 30.0, 90.0, 135.0, 180.0])
    turned = np.stack([Rotation.from_rotvec([a, 0.0, 0.0]).apply(rest) + [1.0, 2.0, 3.0] for a in angles])
    np.testing.assert_allclose(body_turn(turned, np.repeat(rest[None], len(angles), 0)), angles, atol=1e-9)
    # a pose change of the limbs alone does not turn the body
    bent = rest.copy()
    bent[JOINT_INDEX["l_wrist"]] += [0.2, 0.3, 0.1]
    assert body_turn(bent[None], rest[None])[0] < 1e-6
