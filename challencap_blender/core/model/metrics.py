"""Accuracy metrics on joint trajectories and masks (paper Sec. 5 and the usual mocap ones).

Shapes: predictions and references (T, J, 3) metres (or (T, J, 2) pixels for PCK in 2D).
The root for alignment is joint 0 (the pelvis of the capture skeleton) unless given.
"""

from __future__ import annotations

import numpy as np

from .skeleton import JOINT_INDEX


def _joint_errors(pred: np.ndarray, ref: np.ndarray, root: int | None) -> np.ndarray:
    """(T, J) distances of each joint of ``pred`` to ``ref`` (T, J, 3), both aligned at ``root`` first."""
    pred, ref = np.asarray(pred, float), np.asarray(ref, float)
    if root is not None:
        pred = pred - pred[:, root : root + 1]
        ref = ref - ref[:, root : root + 1]
    return np.linalg.norm(pred - ref, axis=-1)


def mpjpe(pred: np.ndarray, ref: np.ndarray, root: int | None = 0) -> float:
    """Mean per-joint position error (same units as the input); ``root`` aligns both at that
    joint first (root-aligned MPJPE), ``None`` compares absolute positions."""
    return float(_joint_errors(pred, ref, root).mean())


def frame_mpjpe(pred: np.ndarray, ref: np.ndarray, root: int | None = 0) -> np.ndarray:
    """mpjpe of each frame (T,), same units and alignment."""
    return _joint_errors(pred, ref, root).mean(1)


def procrustes_align(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """pred (T, J, D) moved per frame by the similarity (rotation, scale, translation) that
    best fits it to ref (Umeyama)."""
    pred, ref = np.asarray(pred, float), np.asarray(ref, float)
    mu_p, mu_r = pred.mean(1, keepdims=True), ref.mean(1, keepdims=True)
    p, r = pred - mu_p, ref - mu_r
    U, S, Vt = np.linalg.svd(np.swapaxes(p, 1, 2) @ r)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones_like(S)
    D[:, -1] = d
    R = U @ (D[..., None] * Vt)
    scale = (S * D).sum(1) / np.maximum((p**2).sum((1, 2)), 1e-12)
    return scale[:, None, None] * p @ R + mu_r


def pa_mpjpe(pred: np.ndarray, ref: np.ndarray) -> float:
    """MPJPE after per-frame Procrustes (similarity) alignment."""
    return mpjpe(procrustes_align(pred, ref), ref, root=None)


def torso_frames(joints: np.ndarray) -> np.ndarray:
    """(T, 3, 3) each frame's torso axes as columns (left: right hip to left hip, up: pelvis to
    neck, made orthogonal; forward: their cross product) of joints (T, 15, 3)."""
    joints = np.asarray(joints, float)
    up = joints[:, JOINT_INDEX["neck"]] - joints[:, JOINT_INDEX["pelvis"]]
    left = joints[:, JOINT_INDEX["l_hip"]] - joints[:, JOINT_INDEX["r_hip"]]
    up = up / np.maximum(np.linalg.norm(up, axis=-1, keepdims=True), 1e-12)
    left = left - (left * up).sum(-1, keepdims=True) * up
    left = left / np.maximum(np.linalg.norm(left, axis=-1, keepdims=True), 1e-12)
    return np.stack([left, up, np.cross(left, up)], axis=-1)


def body_turn(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(T,) radians: the angle of the rotation between ``pred``'s and ``ref``'s torso axes
    (torso_frames; both (T, 15, 3) in one frame): how far the whole body is turned from the
    truth (pi: upside down or facing the other way)."""
    relative = np.swapaxes(torso_frames(pred), 1, 2) @ torso_frames(ref)
    cos = (np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def torso_size(ref: np.ndarray) -> np.ndarray:
    """(T,) pelvis-to-neck distance of each reference frame: PCK's normalizer."""
    return np.linalg.norm(ref[:, JOINT_INDEX["neck"]] - ref[:, JOINT_INDEX["pelvis"]], axis=-1)


def pck(
    pred: np.ndarray, ref: np.ndarray, threshold: float = 0.5, root: int | None = 0, visible: np.ndarray | None = None
) -> float:
    """Percentage (0-100) of joints within ``threshold`` x torso size of the reference
    (PCK@0.5, PCK@0.3 with threshold 0.3). 3D or 2D; ``visible`` (T, J) restricts the count."""
    pred, ref = np.asarray(pred, float), np.asarray(ref, float)
    if root is not None:
        pred = pred - pred[:, root : root + 1]
        ref = ref - ref[:, root : root + 1]
    err = np.linalg.norm(pred - ref, axis=-1)
    ok = err <= threshold * torso_size(ref)[:, None]
    if visible is not None:
        return float(100.0 * ok[visible].mean())
    return float(100.0 * ok.mean())


def acceleration_error(pred: np.ndarray, ref: np.ndarray, fps: float = 1.0) -> float:
    """Mean norm of the difference of second finite differences (jitter); units/s^2 when
    ``fps`` is the frame rate, units/frame^2 with the default 1."""
    acc = lambda x: (x[2:] - 2 * x[1:-1] + x[:-2]) * fps**2  # noqa: E731
    return float(np.linalg.norm(acc(np.asarray(pred, float)) - acc(np.asarray(ref, float)), axis=-1).mean())


def still_ankles(joints: np.ndarray, threshold: float = 0.005) -> np.ndarray:
    """(T, 2) bool, left and right ankle: where the true ankle of joints (T, 15, 3) moved less than
    ``threshold`` metres since the previous frame (the first frame: False) - the benchmarks'
    "foot planted" frames for foot_sliding."""
    ankles = np.asarray(joints, float)[:, [JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]]]
    contact = np.zeros((len(ankles), 2), bool)
    contact[1:] = np.linalg.norm(np.diff(ankles, axis=0), axis=-1) < threshold
    return contact


def foot_sliding(pred: np.ndarray, contact: np.ndarray, up: np.ndarray | None = None) -> float:
    """Mean horizontal displacement of the ankles between consecutive frames where the
    reference says the foot is planted. pred (T, 15, 3); contact (T, 2) bool for (left, right)
    ankle; ``up`` the vertical direction (default: the average pelvis->neck direction)."""
    pred = np.asarray(pred, float)
    if up is None:
        torso = pred[:, JOINT_INDEX["neck"]] - pred[:, JOINT_INDEX["pelvis"]]
        up = torso.mean(0)
    up = np.asarray(up, float) / np.linalg.norm(up)
    ankles = pred[:, [JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]]]
    step = np.diff(ankles, axis=0)
    horizontal = step - (step @ up)[..., None] * up
    planted = contact[1:] & contact[:-1]
    if not planted.any():
        return 0.0
    return float(np.linalg.norm(horizontal, axis=-1)[planted].mean())


def mask_iou(pred: np.ndarray, ref: np.ndarray) -> float:
    """Mean intersection-over-union (0-100) of boolean masks (T, H, W); frames where both masks
    are empty count as 100."""
    pred, ref = np.asarray(pred, bool), np.asarray(ref, bool)
    inter = (pred & ref).sum((-2, -1))
    union = (pred | ref).sum((-2, -1))
    return float(100.0 * np.where(union > 0, inter / np.maximum(union, 1), 1.0).mean())


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """ROC AUC: P(score of a positive > score of a negative), ties counted half (Mann-Whitney);
    NaN without both classes. scores (N,), positive (N,) bool."""
    from scipy.stats import rankdata

    positive = np.asarray(positive, bool)
    pos, neg = int(positive.sum()), int((~positive).sum())
    if not pos or not neg:
        return float("nan")
    ranks = rankdata(scores)
    return float((ranks[positive].sum() - pos * (pos + 1) / 2) / (pos * neg))


def expected_calibration_error(probability: np.ndarray, outcome: np.ndarray, bins: int = 10) -> float:
    """Mean |predicted - observed frequency| over equal-width probability bins, weighted by the
    bins' counts. probability (N,) in [0, 1], outcome (N,) bool."""
    probability, outcome = np.asarray(probability, float), np.asarray(outcome, float)
    which = np.minimum((probability * bins).astype(int), bins - 1)
    total = 0.0
    for b in range(bins):
        inside = which == b
        if inside.any():
            total += inside.sum() * abs(probability[inside].mean() - outcome[inside].mean())
    return float(total / max(len(probability), 1))
