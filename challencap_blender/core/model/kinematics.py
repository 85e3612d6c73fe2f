"""Forward kinematics of the capture skeleton with analytic Jacobians, shared by the initial
fit (core/fit/monocular.py) and the robust optimization (core/optimize/refine.py).

A pose is the root rotation R (B, 3, 3), the root translation t (B, 3) metres and the joint
angles theta (B, 30) radians (skeleton.DOF_NAMES). The solvers' parameter vector per frame has
POSE_PARAMS entries: a root rotation increment (3, radians, world axes), the translation (3,
metres) and the observable joint angles (skeleton.OBSERVABLE_DOF; leaf joints move no capture
joint and are not solved for).
"""

from __future__ import annotations

import numpy as np

from .skeleton import DOF_JOINT, JOINT_DOF_START, JOINT_NUM_DOF, NUM_DOF, NUM_JOINTS, OBSERVABLE_DOF, PARENTS, Skeleton

#: parameters per frame: root rotation increment, translation, observable joint angles
POSE_PARAMS = 6 + len(OBSERVABLE_DOF)
#: DESCENDANT[k, j]: joint k is below joint j in the tree
DESCENDANT = np.zeros((NUM_JOINTS, NUM_JOINTS), dtype=bool)
for _k in range(NUM_JOINTS):
    _a = PARENTS[_k]
    while _a >= 0:
        DESCENDANT[_k, _a] = True
        _a = PARENTS[_a]


_AXIS_OF_DOF = np.array([d - JOINT_DOF_START[DOF_JOINT[d]] for d in range(NUM_DOF)])
_NONLEAF = [j for j in range(1, NUM_JOINTS) if j in PARENTS]
_OBSERVED_MOVES = DESCENDANT[:, DOF_JOINT[OBSERVABLE_DOF]].astype(float)  # (15, 22): DoF moves joint
# (cos, -sin, +sin, cos) entries of the rotation about each axis
_ROT_INDEX = {
    0: ((1, 1), (1, 2), (2, 1), (2, 2)),
    1: ((0, 0), (2, 0), (0, 2), (2, 2)),
    2: ((0, 0), (0, 1), (1, 0), (1, 1)),
}


def dof_rotations(theta: np.ndarray) -> np.ndarray:
    """(B, 30, 3, 3): each DoF's rotation about its basis axis (x, y or z of its joint)."""
    c, s = np.cos(theta), np.sin(theta)
    rot = np.zeros(theta.shape + (3, 3))
    for axis, ((a0, a1), (b0, b1), (c0, c1), (d0, d1)) in _ROT_INDEX.items():
        d = axis == _AXIS_OF_DOF
        rot[:, d, axis, axis] = 1.0
        rot[:, d, a0, a1] = c[:, d]
        rot[:, d, b0, b1] = -s[:, d]
        rot[:, d, c0, c1] = s[:, d]
        rot[:, d, d0, d1] = c[:, d]
    return rot


def fk_with_axes(skeleton: Skeleton, R: np.ndarray, t: np.ndarray, theta: np.ndarray, rotations: bool = False):
    """Positions (B, 15, 3) and the world axis (B, 30, 3) of every non-leaf DoF (leaf joints
    move no capture joint, so their axes stay zero); with ``rotations`` also every joint's
    global rotation (B, 15, 3, 3)."""
    B = len(R)
    offsets = skeleton.offsets
    glob = np.empty((B, NUM_JOINTS, 3, 3))
    pos = np.empty((B, NUM_JOINTS, 3))
    axes = np.zeros((B, NUM_DOF, 3))
    rots = dof_rotations(theta)
    glob[:, 0], pos[:, 0] = R, t
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        pos[:, j] = pos[:, p] + glob[:, p] @ offsets[j]
        leaf = j not in _NONLEAF
        if leaf and not rotations:
            continue
        frame = glob[:, p] @ skeleton.bases[j]  # parent rotation times DoF basis
        start = JOINT_DOF_START[j]
        for k in range(JOINT_NUM_DOF[j]):
            if not leaf:  # a leaf's DoF move no capture joint: their axes stay zero
                axes[:, start + k] = frame[:, :, k]
            frame = frame @ rots[:, start + k]
        glob[:, j] = frame @ skeleton.bases[j].T
    return (pos, axes, glob) if rotations else (pos, axes)


def offset_points(pos: np.ndarray, glob: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(B, 15, 3) points carried rigidly by each joint's parent bone: joint positions (B, 15,
    3) plus the parent's global rotation (B, 15, 3, 3) times ``offsets`` (15, 3) (body frame,
    at rest; the root's by its own rotation). pose_jacobian(points, ..., pivots=pos) is their
    exact Jacobian: they move with the same DoF as their joint."""
    parent = np.array([0] + list(PARENTS[1:]))
    return pos + np.einsum("bjac,jc->bja", glob[:, parent], offsets)


def pose_jacobian(pos: np.ndarray, axes: np.ndarray, t: np.ndarray, pivots: np.ndarray | None = None) -> np.ndarray:
    """d position / d parameters (B, 15, 3, P): a rotation about world axis w through joint j
    moves every joint k below j by w x (p_k - p_j). ``pivots`` (B, 15, 3): the joint positions
    when ``pos`` are offset_points rather than the joints themselves."""
    B = len(pos)
    pivots = pos if pivots is None else pivots
    J = np.empty((B, NUM_JOINTS, 3, POSE_PARAMS))
    rel_root = pos - t[:, None]
    J[..., 0:3] = np.cross(np.eye(3)[None, None], rel_root[:, :, None]).swapaxes(2, 3)
    J[..., 3:6] = np.eye(3)
    rel = pos[:, :, None] - pivots[:, DOF_JOINT[OBSERVABLE_DOF]][:, None]  # (B, 15, 22, 3)
    cols = np.cross(axes[:, OBSERVABLE_DOF][:, None], rel) * _OBSERVED_MOVES[None, :, :, None]
    J[..., 6:] = cols.swapaxes(2, 3)
    return J


#: every bone as (child, parent) joint indices
BONE_CHILD = np.arange(1, NUM_JOINTS)
BONE_PARENT = np.array(PARENTS[1:])


def bone_directions(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """E_W's bones of joints (T, 15, 3): unit directions (T, 14, 3) and lengths (T, 14, 1)."""
    v = pos[:, BONE_CHILD] - pos[:, BONE_PARENT]
    length = np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
    return v / length, length


def world_targets(world: np.ndarray, confidence: np.ndarray, error_model=None) -> tuple[np.ndarray, np.ndarray]:
    """E_W's targets from BlazePose's world joints (T, 15, 3) m (NaN where nobody; label flips
    already undone) and the keypoints' confidence (T, 15): unit bone directions (T, 14, 3) and
    per-bone weights (T, 14) = the lower confidence of the bone's two ends / 14 (0 where missing),
    or with ``error_model`` (core.optimize.world_error.WorldErrorModel) its inverse-error weight for that
    bone at that confidence / 14."""
    world = np.asarray(world, float)
    u, length = bone_directions(np.nan_to_num(world))
    ok = np.isfinite(world).all(-1)
    ok = ok[:, BONE_CHILD] & ok[:, BONE_PARENT] & (length[..., 0] > 1e-6)
    c = np.minimum(confidence[:, BONE_CHILD], confidence[:, BONE_PARENT])
    if error_model is not None:
        c = error_model.weights(c)
    return np.where(ok[..., None], u, 0.0), np.where(ok, c, 0.0) / len(BONE_CHILD)
