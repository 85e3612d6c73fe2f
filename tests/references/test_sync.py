"""Synchronizing unsynchronized views from the performer's motion: known offsets, whole and
sub-frame, are found from each view's keypoint speed; views of different motions are refused."""

import numpy as np
import pytest

from challencap_blender.core.model.camera import Camera
from challencap_blender.references.sync import find_offset, motion_signal, synchronize


def _performance(rng, T=240):
    """(T, 15, 3) a performer's joints wandering smoothly (m, a camera 4 m away looks at them)."""
    from scipy.ndimage import gaussian_filter1d

    upright = [
        (0, 0),
        (0, -0.25),
        (0, -0.5),
        (0.18, -0.5),
        (0.45, -0.5),
        (0.7, -0.5),
        (-0.18, -0.5),
        (-0.45, -0.5),
        (-0.7, -0.5),
        (0.1, 0),
        (0.1, 0.45),
        (0.1, 0.85),
        (-0.1, 0),
        (-0.1, 0.45),
        (-0.1, 0.85),
    ]  # y down
    base = np.array([[x, y, 4.0] for x, y in upright])[None]
    motion = gaussian_filter1d(rng.normal(scale=0.3, size=(T, 15, 3)), 6, axis=0)
    return base + motion


def _view(joints, yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    centre = np.array([0.0, 0.0, 4.0])
    cam = Camera(K=np.array([[1400.0, 0, 960], [0, 1400.0, 540], [0, 0, 1]]), width=1920, height=1080,
                 R=R, t=centre - R @ centre)  # fmt: skip
    return cam.project(joints)


def _rolled(pixels, angle):
    c, s = np.cos(angle), np.sin(angle)
    return (pixels - [960, 540]) @ np.array([[c, -s], [s, c]]).T + [960, 540]


def _window(values, first, length):
    """values[first : first + length], ``first`` fractional (linear in time)."""
    t = first + np.arange(length)
    flat = values.reshape(len(values), -1)
    out = np.stack([np.interp(t, np.arange(len(values)), flat[:, k]) for k in range(flat.shape[1])], 1)
    return out.reshape(length, *values.shape[1:])


@pytest.mark.parametrize("offset", [0.0, 17.0, -23.0, 9.4, -4.7])
def test_a_known_offset_is_found_to_a_fraction_of_a_frame(offset, rng):
    """Two phones started by hand: each films a window of one performance; the second's frame f
    shows the first's frame f + offset."""
    joints = _performance(rng, 300)
    ref = _window(_view(joints, 0.0), 40, 220)
    other = _window(_view(joints, 1.2), 40 + offset, 220)
    noisy = other + rng.normal(scale=1.0, size=other.shape)  # a detector's pixel jitter
    rolled = _rolled(noisy, 0.3)  # a phone held a little tilted
    signals = [motion_signal(ref, np.ones(ref.shape[:2]), 60.0), motion_signal(rolled, np.ones(noisy.shape[:2]), 60.0)]
    found = synchronize(signals, 60.0, max_lag_seconds=1.0)
    assert found[0].frames == 0.0
    assert abs(found[1].frames - offset) < 0.1, (found[1], offset)
    assert found[1].correlation > 0.9


def test_unconfident_joints_do_not_count_and_different_motions_are_refused(rng):
    joints = _performance(rng)
    kp = _view(joints, 0.5)
    conf = np.ones(kp.shape[:2])
    wild = kp.copy()
    wild[::7, 3] += 500.0  # a joint jumping about on frames where the detector doubts it
    conf_wild = conf.copy()
    conf_wild[::7, 3] = 0.0
    np.testing.assert_allclose(motion_signal(wild, conf_wild, 60.0), motion_signal(kp, conf, 60.0), atol=2e-3)
    unrelated = _view(_performance(np.random.default_rng(99)), 0.5)
    with pytest.raises(ValueError, match="cannot find the views' offset"):
        find_offset(motion_signal(kp, conf, 60.0), motion_signal(unrelated, conf, 60.0), max_lag=60)
