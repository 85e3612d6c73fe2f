"""Bridging the frames a fit could not see with the body's momentum, not the shortest rotation.

Between two fitted frames a and b the root's rotation R_b R_a^T is reached by any turn of
angle phi + 2 pi k about its axis; the shortest (k = 0, a slerp) is what a body does only when
it hardly turns. A tumbling body carries its angular velocity through the gap: the turn chosen
is the one whose mean angular velocity over the gap is nearest the mean of the angular
velocities measured on both sides of it (net turns over up to ``span`` fitted frames each), so
a backflip whose inverted frames were lost still turns over, and a slow body still takes the
short way. A fit's root jitters (tens of degrees a frame on a cartwheel's weak frames), and a
wrong extra turn is far worse than a missed one, so the long way is taken only where both sides
measure a spin (MIN_SIDE_FRAMES each), agree on it (within AGREE_DEG and a factor
AGREE_RATIO) and it ends nearer the long way by a quarter turn or more.
Along the chosen turn the angle follows a cubic Hermite curve whose end slopes are those
measured velocities, so the spin flows into and out of the gap. Before the first and after the
last fitted frame the rotation is held.

Shapes: rotation vectors (T, 3) rad (axis times angle), ``fitted`` (T,) bool, per frame.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: fitted frames on each side of a gap whose rotation measures the angular velocity
MOMENTUM_SPAN = 5
#: the fewest fitted frames on a side for its spin to count
MIN_SIDE_FRAMES = 3
#: the two sides' spins agree within this angle (deg) and this ratio of their rates
AGREE_DEG = 45.0
AGREE_RATIO = 2.0
#: most extra whole turns considered in one gap
MAX_TURNS = 2


def _runs(fitted: np.ndarray) -> list[tuple[int, int]]:
    """(a, b) of each gap: a and b fitted, every frame between them not."""
    idx = np.flatnonzero(fitted)
    return [(int(a), int(b)) for a, b in zip(idx[:-1], idx[1:], strict=True) if b - a > 1]


def angular_velocity(rotations: Rotation, fitted: np.ndarray, frame: int, side: int, span: int = MOMENTUM_SPAN):
    """The angular velocity (3,) rad per frame (world axes, R_next R^T as a rotation vector) at
    fitted ``frame``, from the contiguous fitted frames on its ``side`` (-1 before, +1 after),
    up to ``span`` of them; zeros where there are none."""
    other = frame
    while 0 <= other + side < len(fitted) and fitted[other + side] and abs(other + side - frame) < span:
        other += side
    if abs(other - frame) + 1 < MIN_SIDE_FRAMES:
        return np.zeros(3)
    first, last = (other, frame) if side < 0 else (frame, other)
    return (rotations[last] * rotations[first].inv()).as_rotvec() / (last - first)


def _spins_agree(before: np.ndarray, after: np.ndarray) -> bool:
    """Whether both sides measured a spin (3,) rad/frame and they agree (AGREE_DEG, AGREE_RATIO)."""
    a, b = float(np.linalg.norm(before)), float(np.linalg.norm(after))
    if a < 1e-6 or b < 1e-6 or max(a, b) > AGREE_RATIO * min(a, b):
        return False
    return float(before @ after) / (a * b) >= np.cos(np.radians(AGREE_DEG))


def _hermite(u: np.ndarray, slope0: float, slope1: float) -> np.ndarray:
    """s(u) from 0 to 1 over u in [0, 1] with ds/du = slope0 at 0 and slope1 at 1."""
    u2, u3 = u * u, u * u * u
    return (-2 * u3 + 3 * u2) + (u3 - 2 * u2 + u) * slope0 + (u3 - u2) * slope1


def bridge_rotations(rotvecs: np.ndarray, fitted: np.ndarray, span: int = MOMENTUM_SPAN) -> np.ndarray:
    """Root rotation vectors (T, 3) rad with every gap between fitted frames (``fitted`` (T,)
    bool) bridged by the turn the angular velocity on both sides asks for (module docstring),
    and held before the first and after the last fitted frame; fitted rows are kept as given."""
    rotvecs = np.asarray(rotvecs, float)
    fitted = np.asarray(fitted, bool)
    out = rotvecs.copy()
    idx = np.flatnonzero(fitted)
    if not len(idx):
        return out
    out[: idx[0]] = rotvecs[idx[0]]
    out[idx[-1] + 1 :] = rotvecs[idx[-1]]
    rotations = Rotation.from_rotvec(rotvecs)
    for a, b in _runs(fitted):
        frames = b - a
        before = angular_velocity(rotations, fitted, a, -1, span)
        after = angular_velocity(rotations, fitted, b, +1, span)
        expected = 0.5 * (before + after) * frames  # the turn momentum carries over the gap
        step = (rotations[b] * rotations[a].inv()).as_rotvec()
        phi = float(np.linalg.norm(step))
        axis = step / phi if phi > 1e-9 else (expected / max(np.linalg.norm(expected), 1e-12))
        if not np.isfinite(axis).all() or np.linalg.norm(axis) < 0.5:
            axis = np.array([1.0, 0.0, 0.0])
        angle = phi
        if _spins_agree(before, after):
            turns = phi + 2 * np.pi * np.arange(-MAX_TURNS, MAX_TURNS + 1)
            miss = np.linalg.norm(turns[:, None] * axis - expected, axis=1)
            best = int(np.argmin(miss))
            if miss[best] + np.pi / 2 <= miss[MAX_TURNS]:  # the long way, by a quarter turn or more
                angle = float(turns[best])
        u = np.arange(1, frames) / frames
        if abs(angle) > 1e-9:  # the end slopes: each side's spin about the axis, as a share of the turn
            slope0 = np.clip(float(before @ axis) * frames / angle, 0.0, 3.0)
            slope1 = np.clip(float(after @ axis) * frames / angle, 0.0, 3.0)
            s = _hermite(u, slope0, slope1)
        else:
            s = u
        out[a + 1 : b] = (Rotation.from_rotvec(np.outer(s * angle, axis)) * rotations[a]).as_rotvec()
    return out


__all__ = ["MOMENTUM_SPAN", "angular_velocity", "bridge_rotations"]
