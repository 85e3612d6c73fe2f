"""Augmenting reference joint trajectories (T, 15, 3), Y up, before retargeting: mirroring,
heading, speed, smooth time-warps, tumbling, and new motions made of two clips (splice, blend).
Body shape is augmented by retargeting onto templates of other phenotypes (retarget.py)."""

from __future__ import annotations

import numpy as np

from ..core.model.skeleton import LEFT_RIGHT_SWAP as _SWAP


def mirror(joints: np.ndarray, confidence: np.ndarray | None = None):
    """Left-right mirror image (x -> -x, left and right joints swapped)."""
    out = np.asarray(joints, dtype=np.float64)[:, _SWAP] * np.array([-1.0, 1.0, 1.0])
    return out if confidence is None else (out, np.asarray(confidence)[:, _SWAP])


def turn(joints: np.ndarray, heading: float) -> np.ndarray:
    """Rotate the whole motion by ``heading`` radians about the vertical (Y) axis."""
    c, s = np.cos(heading), np.sin(heading)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.asarray(joints, dtype=np.float64) @ R.T


def time_warp(
    joints: np.ndarray, speed: float = 1.0, wobble: float = 0.0, rng: np.random.Generator | None = None
) -> np.ndarray:
    """Resample in time: ``speed`` > 1 plays faster (fewer frames at the same fps); ``wobble``
    (0-0.5) adds a smooth random, strictly monotone warp, as a performer re-performing a clip
    would - so a re-performance never lines up with its marker reference."""
    src = np.asarray(joints, dtype=np.float64)
    T = len(src)
    if speed <= 0:
        raise ValueError(f"speed must be positive, got {speed}")
    if not 0.0 <= wobble <= 0.5:
        raise ValueError(f"wobble must be within [0, 0.5] (larger could run time backwards), got {wobble}")
    n = max(2, int(round((T - 1) / speed)) + 1)
    u = np.linspace(0.0, 1.0, n)
    if wobble:
        rng = rng or np.random.default_rng()
        k = np.arange(1, 4)
        amp = rng.uniform(-1, 1, 3) * wobble / (np.pi * k * 3)  # keeps the derivative > 0
        u = u + (amp[None] * np.sin(np.pi * k[None] * u[:, None])).sum(1)
    t = np.clip(u, 0.0, 1.0) * (T - 1)
    i0 = np.floor(t).astype(int).clip(0, T - 2)
    w = (t - i0)[:, None, None]
    return (1 - w) * src[i0] + w * src[i0 + 1]


def splice(first: np.ndarray, second: np.ndarray, seam: int, start: int, fade: int = 8, root: int = 0) -> np.ndarray:
    """One performance of two: ``first`` (T1, 15, 3) up to frame ``seam``, then ``second`` (T2, 15,
    3) from frame ``start`` on, carried along the floor (x, z) so its pelvis takes over where
    the first's is at the seam, and its heading turned onto the first's; over ``fade`` frames
    the poses (relative to the pelvis) cross-fade. Returns (seam + T2 - start, 15, 3)."""
    a = np.asarray(first, dtype=np.float64)[:seam]
    b = np.asarray(second, dtype=np.float64)[start:]
    if len(a) < 2 or len(b) < 2:
        raise ValueError(f"a splice needs 2+ frames of each clip, got {len(a)} and {len(b)}")

    def heading(x):  # the hips' facing about Y at one frame
        across = x[9] - x[12] if x.shape[0] > 12 else x[3] - x[6]
        return np.arctan2(across[0], across[2])

    b = turn(b - b[:1, root : root + 1], heading(a[-1]) - heading(b[0])) + b[:1, root : root + 1]
    shift = a[-1, root] - b[0, root]
    shift[1] = 0.0  # heights stay each clip's own
    b = b + shift
    fade = int(min(fade, len(a) - 1, len(b) - 1))
    if fade > 0:  # the last ``fade`` frames of a become a blend into b's first poses
        w = np.linspace(0.0, 1.0, fade + 2)[1:-1, None, None]
        rel_a = a[-fade:] - a[-fade:, root : root + 1]
        rel_b = b[:fade] - b[:fade, root : root + 1]
        a = a.copy()
        a[-fade:] = a[-fade:, root : root + 1] + (1 - w) * rel_a + w * rel_b
    return np.concatenate([a, b[1:]])


def blend(first: np.ndarray, second: np.ndarray, weight: float, root: int = 0) -> np.ndarray:
    """Two performances at once: both resampled to the shorter one's length, the poses relative
    to the pelvis mixed ``(1 - weight) * first + weight * second``, along the first's root path.
    (The bones' lengths shrink a little where the two poses differ; the retarget keeps only
    their directions.)"""
    a, b = np.asarray(first, dtype=np.float64), np.asarray(second, dtype=np.float64)
    n = min(len(a), len(b))
    a = time_warp(a, speed=(len(a) - 1) / max(n - 1, 1))[:n]
    b = time_warp(b, speed=(len(b) - 1) / max(n - 1, 1))[:n]
    rel = (1 - weight) * (a - a[:, root : root + 1]) + weight * (b - b[:, root : root + 1])
    return a[:, root : root + 1] + rel


def tumble(joints: np.ndarray, rate: float, rng: np.random.Generator, root: int = 0) -> np.ndarray:
    """Turn the whole body about its pelvis along a smooth random rotation path: a random start
    orientation, then an angular velocity of up to ``rate`` radians per frame about a slowly
    wandering axis (backflips and cartwheels turn ~0.2 rad a frame at 30 fps). Marker clips are
    mostly upright; tumbling shows the network inverted and rolling bodies doing every move."""
    from scipy.spatial.transform import Rotation

    src = np.asarray(joints, dtype=np.float64)
    T = len(src)
    n_keys = max(2, T // 20 + 2)
    axes = rng.normal(size=(n_keys, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    axes = np.cumsum(axes, axis=0)  # a random walk: the axis drifts instead of jumping
    axes /= np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-9)
    speed = rng.uniform(0.0, rate)
    omega = key_track(axes, T)
    omega *= speed / np.maximum(np.linalg.norm(omega, axis=1, keepdims=True), 1e-9)
    mats = rotation_path(Rotation.random(random_state=rng), omega).as_matrix()
    pelvis = src[:, root : root + 1]
    return pelvis + np.einsum("tab,tjb->tja", mats, src - pelvis)


def key_track(keys: np.ndarray, frames: int) -> np.ndarray:
    """(frames, D): linear interpolation between the K keys (K, D), spread evenly from the first
    frame to the last - a smooth random track from a few random keys."""
    keys = np.asarray(keys, dtype=np.float64)
    x = np.linspace(0, frames - 1, len(keys))
    return np.stack([np.interp(np.arange(frames), x, keys[:, d]) for d in range(keys.shape[1])], 1)


def rotation_path(start, omega: np.ndarray):
    """The scipy Rotation (T,) that starts at ``start`` and turns by the rotation vector
    ``omega[t]`` (T, 3), world frame, between frames t-1 and t (omega[0] is unused)."""
    from scipy.spatial.transform import Rotation

    path = [start]
    for t in range(1, len(omega)):
        path.append(Rotation.from_rotvec(omega[t]) * path[-1])
    return Rotation.concatenate(path)
