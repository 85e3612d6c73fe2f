import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from challencap_blender.core.fit.bridge import angular_velocity, bridge_rotations


def _spin(rate: float, frames: int, axis=(1.0, 0.0, 0.0), start=(0.1, -0.2, 0.05)) -> np.ndarray:
    """Root rotation vectors (frames, 3) of a body turning at ``rate`` rad a frame about ``axis``
    (world axes), from the orientation ``start``."""
    axis = np.asarray(axis) / np.linalg.norm(axis)
    turn = Rotation.from_rotvec(np.outer(rate * np.arange(frames), axis))
    return (turn * Rotation.from_rotvec(start)).as_rotvec()


def _angle_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (Rotation.from_rotvec(a) * Rotation.from_rotvec(b).inv()).magnitude()


@pytest.mark.parametrize("rate", [0.25, -0.3])
def test_a_flip_lost_upside_down_still_turns_over(rate):
    """A 360-degree-a-second-and-more spin whose middle 14 frames are lost: the turn over the gap
    (3.5-4.2 rad) is longer than pi, so the shortest rotation goes back the other way."""
    truth = _spin(rate, 40)
    fitted = np.ones(40, bool)
    fitted[13:27] = False
    bridged = bridge_rotations(truth, fitted)
    assert np.degrees(_angle_error(bridged, truth)).max() < 2.0
    shortest = Slerp(np.flatnonzero(fitted), Rotation.from_rotvec(truth[fitted]))(np.arange(40)).as_rotvec()
    assert np.degrees(_angle_error(shortest, truth)).max() > 90.0  # what the fit did before
    np.testing.assert_array_equal(bridged[fitted], truth[fitted])


def test_a_body_that_hardly_turns_takes_the_short_way():
    rng = np.random.default_rng(0)
    truth = _spin(0.01, 30, axis=(0.0, 1.0, 0.2))
    noisy = (Rotation.from_rotvec(rng.normal(0, 0.01, (30, 3))) * Rotation.from_rotvec(truth)).as_rotvec()
    fitted = np.ones(30, bool)
    fitted[10:20] = False
    bridged = bridge_rotations(noisy, fitted)
    shortest = Slerp(np.flatnonzero(fitted), Rotation.from_rotvec(noisy[fitted]))(np.arange(30)).as_rotvec()
    assert np.degrees(_angle_error(bridged, shortest)).max() < 3.0


def test_two_whole_turns_in_a_gap_are_kept():
    truth = _spin(0.5, 40, axis=(0.0, 0.0, 1.0))  # a pirouette: 12.5 rad over the 25-frame gap
    fitted = np.ones(40, bool)
    fitted[8:33] = False
    bridged = bridge_rotations(truth, fitted)
    assert np.degrees(_angle_error(bridged, truth)).max() < 2.0


def test_ends_are_held_and_angular_velocity_reads_the_fitted_side():
    truth = _spin(0.2, 20)
    fitted = np.zeros(20, bool)
    fitted[5:15] = True
    bridged = bridge_rotations(truth, fitted)
    np.testing.assert_allclose(bridged[:5], np.repeat(truth[5:6], 5, 0))
    np.testing.assert_allclose(bridged[15:], np.repeat(truth[14:15], 5, 0))
    rotations = Rotation.from_rotvec(truth)
    np.testing.assert_allclose(angular_velocity(rotations, fitted, 5, +1), [0.2, 0, 0], atol=1e-9)
    np.testing.assert_allclose(angular_velocity(rotations, fitted, 5, -1), 0.0)  # nothing fitted before it
    assert (bridge_rotations(truth, np.zeros(20, bool)) == truth).all()
