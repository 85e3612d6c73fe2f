"""Retargeting reference motions onto the capture skeleton.

Source joint positions (T, 15, 3) - defined like the capture joints - are turned into targets
with the template's own bone lengths: from the pelvis, every bone keeps the source's direction
and takes the template's length (so proportions never stretch a pose). The root moves like the
source's, scaled by the ratio of leg lengths. The skeleton is then fitted to the targets with the
multi-view fit seen by six virtual cameras around the pelvis (joint limits respected), which
gives joint angles and quaternions on the capture skeleton. Joints a source lacks can be given
confidence 0: they stay at rest.
"""

from __future__ import annotations

import numpy as np

from ..core.fit.monocular import fit_multiview
from ..core.fit.options import FitOptions
from ..core.io.motion import Motion
from ..core.model.camera import Camera
from ..core.model.skeleton import JOINT_INDEX, NUM_JOINTS, PARENTS, Skeleton

_LEG = [("l_hip", "l_knee"), ("l_knee", "l_ankle")]


def _leg_length(joints: np.ndarray) -> float:
    return float(
        np.mean(
            [
                np.linalg.norm(joints[..., JOINT_INDEX[b], :] - joints[..., JOINT_INDEX[a], :], axis=-1).mean()
                for a, b in _LEG
            ]
        )
        * 2
    )


def direction_targets(source: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """(T, 15, 3) targets: the source's bone directions with the skeleton's bone lengths,
    pelvis-relative (pelvis at the origin)."""
    src = np.asarray(source, dtype=np.float64)
    out = np.zeros_like(src)
    lengths = skeleton.bone_lengths
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        d = src[:, j] - src[:, p]
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        rest = skeleton.offsets[j] / max(lengths[j], 1e-9)
        d = np.where(n > 1e-9, d / np.maximum(n, 1e-12), rest)
        out[:, j] = out[:, p] + lengths[j] * d
    return out


def _virtual_cameras(n: int = 6, radius: float = 3.5) -> list[Camera]:
    """n cameras on a sphere-ish ring around the origin, alternating heights, looking at it."""
    K = np.array([[1700.0, 0, 960], [0, 1700.0, 960], [0, 0, 1]])
    cams = []
    for i, a in enumerate(np.arange(n) * 2 * np.pi / n):
        pos = np.array([radius * np.sin(a), 1.2 if i % 2 else -0.6, radius * np.cos(a)])
        z = -pos / np.linalg.norm(pos)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        cams.append(Camera(K=K, width=1920, height=1920, R=R, t=-R @ pos, name=f"virtual{i}"))
    return cams


def retarget(
    source: np.ndarray, skeleton: Skeleton, fps: float, confidence: np.ndarray | None = None, name: str = "reference"
) -> Motion:
    """A Motion of the capture skeleton following source joint positions (T, 15, 3) (Y up,
    metres). ``confidence`` (T, 15) marks joints the source has (0: keep at rest).
    The Motion's frame is the source's world (Y up), not a camera's."""
    src = np.asarray(source, dtype=np.float64)
    T = len(src)
    targets = direction_targets(src, skeleton)
    conf = np.ones((T, NUM_JOINTS)) if confidence is None else np.asarray(confidence, dtype=np.float64)
    cams = _virtual_cameras()
    kp = np.stack([c.project(targets) for c in cams], axis=1)
    result = fit_multiview(
        skeleton, cams, kp, np.repeat(conf[:, None], len(cams), axis=1), FitOptions(pose_prior=1e-4, min_joints=3)
    )
    scale = _leg_length(skeleton.rest_joints[None]) / max(_leg_length(src), 1e-9)
    root_t = src[:, JOINT_INDEX["pelvis"]] * scale + (result.root_t - targets[:, JOINT_INDEX["pelvis"]])
    return Motion(
        quats=result.quats(skeleton),
        root_t=root_t,
        conf=conf,
        fps=fps,
        rest_joints=skeleton.rest_joints,
        extras={"reference_name": np.array(name), "frame": np.array("world, Y up")},
    )
