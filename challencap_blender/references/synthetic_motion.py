"""Synthetic ground truth for tests and benchmarks: plausible poses, smooth motions, cameras."""

from __future__ import annotations

import numpy as np

from ..core.model.camera import Camera
from ..core.model.skeleton import (
    DOF_LOWER,
    DOF_NAMES,
    DOF_UPPER,
    NUM_DOF,
    OBSERVABLE_DOF,
    _axis_rotmats,
    rotmat_to_rotvec,
)

#: In-plane (coronal) DoF ranges of "frontal" poses: arms and legs raised sideways, side bends,
#: moderate elbow / knee bends; every other DoF stays within +-out_of_plane.
FRONTAL_RANGES = {
    "l_shoulder.z": (-0.5, 1.5),
    "r_shoulder.z": (-0.5, 1.5),
    "l_hip.z": (-0.3, 0.6),
    "r_hip.z": (-0.3, 0.6),
    "l_elbow.hinge": (0.0, 1.2),
    "r_elbow.hinge": (0.0, 1.2),
    "l_knee.hinge": (0.0, 0.8),
    "r_knee.hinge": (0.0, 0.8),
    "spine.z": (-0.3, 0.3),
}


def frontal_poses(rng: np.random.Generator, n: int, out_of_plane: float = 0.0, skeleton=None) -> np.ndarray:
    """(n, 30) joint angles (relative to the rest pose) of frontal poses (FRONTAL_RANGES),
    inside ``skeleton``'s limits when given; leaf joints at rest."""
    theta = rng.uniform(-out_of_plane, out_of_plane, (n, NUM_DOF))
    for name, (lo, hi) in FRONTAL_RANGES.items():
        theta[:, DOF_NAMES.index(name)] = rng.uniform(lo, hi, n)
    lower, upper = (skeleton.lower, skeleton.upper) if skeleton is not None else (DOF_LOWER, DOF_UPPER)
    return _leaf_rest(np.clip(theta, lower, upper))


def random_poses(rng: np.random.Generator, n: int, fraction: float = 0.4, skeleton=None) -> np.ndarray:
    """(n, 30) joint angles uniform in ``fraction`` of every limit (general, not frontal):
    ``skeleton``'s limits (relative to its rest) when given, else the table's."""
    lower, upper = (skeleton.lower, skeleton.upper) if skeleton is not None else (DOF_LOWER, DOF_UPPER)
    return _leaf_rest(rng.uniform(lower * fraction, upper * fraction, (n, NUM_DOF)))


def _leaf_rest(theta: np.ndarray) -> np.ndarray:
    out = np.zeros_like(theta)
    out[:, OBSERVABLE_DOF] = theta[:, OBSERVABLE_DOF]
    return out


def smooth_motion(keyposes: np.ndarray, frames_per_key: int) -> np.ndarray:
    """Cubic-spline motion (T, D) through keyposes (K, D), ``frames_per_key`` frames apart."""
    from scipy.interpolate import CubicSpline

    x = np.arange(len(keyposes)) * frames_per_key
    return CubicSpline(x, keyposes, axis=0)(np.arange(x[-1] + 1))


def facing_camera(yaw: np.ndarray) -> np.ndarray:
    """(T, 3) root rotation vectors of an upright body facing an OpenCV camera, turned by
    ``yaw`` (T,) radians about its up axis."""
    facing = np.diag([1.0, -1.0, -1.0])
    return rotmat_to_rotvec(facing @ _axis_rotmats(np.asarray(yaw, float), 1))


def portrait_camera() -> Camera:
    """A phone-like 1080x1920 portrait camera, f = 1700 px (the demo clip's geometry)."""
    K = np.array([[1700.0, 0, 540], [0, 1700.0, 960], [0, 0, 1]])
    return Camera(K=K, width=1080, height=1920)


def ring_of_cameras(n: int = 4, radius: float = 3.0, centre=(0.0, 0.0, 3.0)) -> list[Camera]:
    """n portrait cameras on a circle around ``centre`` (in a world = first camera's frame)
    looking at it from slightly above."""
    centre = np.asarray(centre, float)
    cams = []
    for a in np.arange(n) * 2 * np.pi / n:
        pos = centre + np.array([radius * np.sin(a), -0.5, -radius * np.cos(a)])
        z = centre - pos
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, -1.0, 0.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        base = portrait_camera()
        cams.append(Camera(K=base.K, width=base.width, height=base.height, R=R, t=-R @ pos))
    return cams
