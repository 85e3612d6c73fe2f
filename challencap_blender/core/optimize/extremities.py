"""Hands and feet that turn: the wrist and ankle angles from BlazePose's hand and foot landmarks.

The 15 capture keypoints cannot see the wrists and ankles turn (they are leaf joints: no
keypoint moves with them), so the fits leave them at rest. BlazePose gives more per side:
the pinky, index and thumb knuckles and the heel and foot-index (toe) landmarks. Carried rigidly
by the wrist and ankle, they observe both DoF of each (wrist flexion and deviation; ankle
plantar flexion and inversion).

For each end joint j the angles a_t (T, 2), inside the joint limits, minimize over all frames

    Σ_t Σ_k c_tk ‖(Π(P_k) − Π(P_0)) − (u_tk − u_t0)‖² / (σ_2d · torso_t)²      image
      + λ_w Σ_t Σ_k c_tk ‖dir(P_k − P_0) − dir(w_tk − w_t0)‖² / σ_w²              depth
      + Σ_t ‖a_t‖² / σ_rest²  +  Σ_t ‖a_t − a_t+1‖² / σ_step²                      rest, smooth

where P_k = X_j + G_parent · R_j(a) · o_k are the template's landmark points (o_k: their rest
offsets from the joint, ``end_point_offsets``; k = 0 the joint's own landmark, the others its
hand or foot landmarks), u the detected 2D landmarks (px) with visibility c, w mediapipe's
world landmarks (camera-aligned axes; they settle which way out of the image a hand points)
and torso_t the person's torso length in pixels. Each landmark is compared relative to its
joint's landmark, so the fitted wrist's own 2D error cancels. Gauss-Newton, projected on the
limits, with the frames coupled by the smoothness term: the normal equations are banded and one
banded Cholesky solves every frame at once (linear in T).

Capture runs it after the initial fit and again on the optimized motion. No other term of the
optimization depends on a leaf joint's angles (they move no keypoint, no bone of E_W, no ankle
of E_C), so solving them as their own block on the optimized limbs is the optimization's solution
for them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solveh_banded

from ..model.landmarks import MEDIAPIPE_LANDMARK_NAMES
from ..model.skeleton import (
    JOINT_DOF_START,
    JOINT_INDEX,
    PARENTS,
    Skeleton,
    _axis_rotmats,
    quat_to_rotmat,
    rotmat_to_quat,
)
from ..util.schema import OptionGroup, option

#: each end joint's landmarks: its own first (the reference), then its hand's or foot's
END_LANDMARKS: dict[str, tuple[str, ...]] = {
    "l_wrist": ("l_wrist", "l_pinky", "l_index", "l_thumb"),
    "r_wrist": ("r_wrist", "r_pinky", "r_index", "r_thumb"),
    "l_ankle": ("l_ankle", "l_heel", "l_foot_index"),
    "r_ankle": ("r_ankle", "r_heel", "r_foot_index"),
}
END_JOINTS: tuple[str, ...] = tuple(END_LANDMARKS)
END_JOINT_INDICES = np.array([JOINT_INDEX[j] for j in END_JOINTS])
_LANDMARK_INDEX = {n: i for i, n in enumerate(MEDIAPIPE_LANDMARK_NAMES)}

#: Rest offsets of the hand and foot landmarks from their joint, for templates without anny's
#: topology (rigs, scans): left side, in the joint's DoF basis (skeleton.dof_bases), in units of
#: the parent bone's length (forearm, shank). Measured on the default anny body's regressed
#: landmarks (``basis_offsets`` of ``end_point_offsets(anny_template())``; test_extremities
#: checks they still agree).
DEFAULT_BASIS_OFFSETS: dict[str, np.ndarray] = {
    "wrist": np.array([[0.055, -0.052, 0.051], [0.091, -0.012, 0.312], [0.116, -0.110, 0.333], [0.121, -0.141, 0.249]]),
    "ankle": np.array([[-0.045, 0.017, -0.102], [-0.042, -0.041, 0.034], [-0.036, 0.356, 0.118]]),
}


@dataclass
class HandsFeetOptions(OptionGroup):
    """Weights of the wrist and ankle solve (core/optimize/extremities.py); chosen on synthetic takes."""

    sigma_2d: float = option(
        0.02, help="image residual unit, as a share of the torso's length in pixels", min=1e-4, advanced=True
    )
    lambda_world: float = option(
        0.0,
        help="weight of BlazePose's world landmarks (which way out of the image; off: 30-45 deg off on hands and feet)",
        min=0.0,
        advanced=True,
    )
    sigma_world: float = option(0.3, help="world direction residual unit (unit-vector length)", min=1e-4, advanced=True)
    sigma_rest: float = option(
        0.4, help="radians: how far from rest a hand or foot turns freely", min=1e-3, advanced=True
    )
    sigma_inversion: float = option(
        0.15,
        help="radians: the same for an ankle's inversion, which the heel and toe hardly show",
        min=1e-3,
        advanced=True,
    )
    sigma_step: float = option(
        0.16, help="radians: a wrist or ankle's typical change between frames (smoothness)", min=1e-4, advanced=True
    )
    min_visibility: float = option(
        0.3, help="landmarks below this visibility are ignored", min=0.0, max=1.0, advanced=True
    )
    outlier: float = option(
        2.0,
        help="Cauchy scale of the image residuals, in their sigma units (0: plain least squares)",
        min=0.0,
        advanced=True,
    )
    iterations: int = option(10, help="Gauss-Newton iterations", min=1, advanced=True)


def _landmark_indices(joint: str) -> np.ndarray:
    return np.array([_LANDMARK_INDEX[n] for n in END_LANDMARKS[joint]])


def _side_sign(joint: str) -> float:
    """A right joint's basis is -MIRROR times its left twin's (skeleton.dof_bases): -1 maps left
    basis coordinates onto the right side."""
    return 1.0 if joint.startswith("l_") else -1.0


def basis_offsets(skeleton: Skeleton, joint: str, offsets: np.ndarray) -> np.ndarray:
    """Body-frame rest offsets (K, 3) m of ``joint``'s landmarks -> left-side DoF-basis
    coordinates in units of the parent bone's length (DEFAULT_BASIS_OFFSETS' form)."""
    j = JOINT_INDEX[joint]
    return _side_sign(joint) * offsets @ skeleton.bases[j] / skeleton.bone_lengths[j]


def _from_basis(skeleton: Skeleton, joint: str, coords: np.ndarray) -> np.ndarray:
    j = JOINT_INDEX[joint]
    return _side_sign(joint) * coords @ skeleton.bases[j].T * skeleton.bone_lengths[j]


def end_point_offsets(template) -> dict[str, np.ndarray]:
    """Per end joint, the rest offsets (K, 3) (body frame, metres) of its landmarks
    (END_LANDMARKS order) from the joint: mediapipe's own definitions on the template's surface
    for anny's topology (core/model/landmarks.py), else DEFAULT_BASIS_OFFSETS scaled to the template's
    forearms and shanks (the same definitions, so a rig's hands and feet turn as anny's do)."""
    from ..model.landmarks import regressor_for

    regressor = regressor_for(template)
    if regressor is not None:
        rest = regressor.apply(template.vertices)
        return {j: rest[_landmark_indices(j)] - template.joints[JOINT_INDEX[j]] for j in END_JOINTS}
    return {j: _from_basis(template.skeleton, j, DEFAULT_BASIS_OFFSETS[j[2:]]) for j in END_JOINTS}


def torso_lengths_from_landmarks(landmarks: np.ndarray) -> np.ndarray:
    """(T,) pixels: mid-shoulders to mid-hips of mediapipe's 2D landmarks (T, 33, 2+), with a
    floor of 10 px (NaN-free: frames without a person give the floor)."""
    lm = np.nan_to_num(np.asarray(landmarks, float)[..., :2])
    i = _LANDMARK_INDEX
    shoulders = (lm[:, i["l_shoulder"]] + lm[:, i["r_shoulder"]]) / 2
    hips = (lm[:, i["l_hip"]] + lm[:, i["r_hip"]]) / 2
    return np.maximum(np.linalg.norm(shoulders - hips, axis=-1), 10.0)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    z = np.maximum(points[..., 2:3], 1e-3)
    return (points[..., :2] / z) * np.diag(K)[:2] + K[:2, 2]


class _EndJoint:
    """One end joint's residuals over all frames, for the Gauss-Newton solve."""

    def __init__(self, skeleton, joint: str, posed, K, seen, offsets, torso, opts: HandsFeetOptions):
        """``posed``: the motion's joints (T, 15, 3) and global rotations (T, 15, 3, 3); ``seen``:
        BlazePose's landmarks (T, 33, 3) and world landmarks (T, 33, 3) or None; ``offsets`` the
        joint's end points (K, 3) m; ``torso`` (T,) px."""
        (pos, glob), (landmarks, world) = posed, seen
        j = JOINT_INDEX[joint]
        self.basis = skeleton.bases[j]
        self.parent = glob[:, PARENTS[j]]  # (T, 3, 3)
        self.origin = pos[:, j]  # (T, 3)
        self.offsets = offsets  # (K, 3)
        self.K = K
        # the joint's own landmark sits on the forearm / shin: the parent carries it
        self.reference = (self.origin + np.einsum("tab,b->ta", self.parent, offsets[0]))[:, None]  # (T, 1, 3)
        self.reference_uv = _project(self.reference, K)
        idx = _landmark_indices(joint)
        uv, vis = np.asarray(landmarks[:, idx, :2], float), np.asarray(landmarks[:, idx, 2], float)
        seen = np.isfinite(uv).all(-1) & (vis >= opts.min_visibility)
        self.observed = np.nan_to_num(uv[:, 1:] - uv[:, :1])  # (T, K-1, 2)
        c = np.where(seen[:, 1:] & seen[:, :1], np.minimum(vis[:, 1:], vis[:, :1]), 0.0)  # (T, K-1)
        self.w2d = np.sqrt(c)[..., None] / (opts.sigma_2d * torso[:, None, None])
        self.world = None
        if world is not None and opts.lambda_world > 0:
            w = np.asarray(world[:, idx], float)
            ok = np.isfinite(w).all(-1)
            self.world = _unit(np.nan_to_num(w[:, 1:] - w[:, :1]))
            cw = np.where(ok[:, 1:] & ok[:, :1], c, 0.0)
            self.ww = np.sqrt(opts.lambda_world * cw)[..., None] / opts.sigma_world
        self.evidence = c.sum(1)  # (T,)
        # an ankle's inversion (about the forward axis) hardly moves the heel and toe landmarks:
        # its own, tighter pull to rest keeps it from chasing their noise
        sigma = (opts.sigma_rest, opts.sigma_inversion) if joint.endswith("ankle") else (opts.sigma_rest,) * 2
        self.rest_scale = 1.0 / np.array(sigma)
        self.robust = np.ones(c.shape + (1,))  # (T, K-1, 1) Cauchy weights of the image residuals
        self.outlier = opts.outlier

    def reweight(self, a: np.ndarray) -> None:
        """The image residuals' Cauchy weights at angles (T, 2): 1 / (1 + (e / outlier)^2), e
        the residual in its sigma units, so a landmark the detector put on the wrong finger or
        toe counts less."""
        if self.outlier <= 0:
            return
        self.robust[:] = 1.0
        e = np.linalg.norm(self._image_residuals(a), axis=-1, keepdims=True)
        self.robust = np.sqrt(1.0 / (1.0 + (e / self.outlier) ** 2))

    def _points(self, a: np.ndarray) -> np.ndarray:
        return self.origin[:, None] + np.einsum("tab,kb->tka", self.parent @ self.local(a), self.offsets[1:])

    def _image_residuals(self, a: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
        """(T, K-1, 2) in sigma units, robust weights applied."""
        uv = _project(self._points(a) if points is None else points, self.K)
        return (uv - self.reference_uv - self.observed) * self.w2d * self.robust

    def local(self, a: np.ndarray) -> np.ndarray:
        """(T, 3, 3) the joint's local rotation for angles (T, 2), as Skeleton.local_rotations."""
        return self.basis @ _axis_rotmats(a[:, 0], 0) @ _axis_rotmats(a[:, 1], 1) @ self.basis.T

    def residuals(self, a: np.ndarray) -> np.ndarray:
        """(T, m) all per-frame residuals at angles (T, 2)."""
        P = self._points(a)
        parts = [self._image_residuals(a, P).reshape(len(a), -1)]
        if self.world is not None:
            parts.append(((_unit(P - self.reference) - self.world) * self.ww).reshape(len(a), -1))
        parts.append(a * self.rest_scale)
        return np.concatenate(parts, axis=1)


def _solve_angles(problem: _EndJoint, start: np.ndarray, lower, upper, opts: HandsFeetOptions) -> np.ndarray:
    """Gauss-Newton over all frames (T, 2) at once: per-frame normal equations plus the
    smoothness coupling, one banded Cholesky per iteration, projected on the limits."""
    T = len(start)
    a = np.clip(start, lower, upper)
    s = 1.0 / opts.sigma_step**2
    eps = 1e-5
    for _ in range(opts.iterations):
        problem.reweight(a)
        r = problem.residuals(a)
        J = np.stack([(problem.residuals(a + eps * e) - r) / eps for e in np.eye(2)], axis=-1)  # (T, m, 2)
        H = np.einsum("tmi,tmj->tij", J, J)  # (T, 2, 2)
        g = np.einsum("tmi,tm->ti", J, r)
        if T > 1:  # smoothness: s Σ |a_t - a_t+1|², a graph Laplacian over frames
            diff = a[:-1] - a[1:]
            g[:-1] += s * diff
            g[1:] -= s * diff
        # banded storage of the (2T x 2T) matrix, variables interleaved (t, dof); upper form, u = 2
        ab = np.zeros((3, 2 * T))
        deg = np.full(T, 2.0 * s)
        if T > 1:
            deg[[0, -1]] = s
        else:
            deg[:] = 0.0
        ab[2, 0::2] = H[:, 0, 0] + deg + 1e-6
        ab[2, 1::2] = H[:, 1, 1] + deg + 1e-6
        ab[1, 1::2] = H[:, 0, 1]  # (t,0)-(t,1)
        if T > 1:
            ab[0, 2:] = -s  # (t,k)-(t+1,k): two columns apart
        step = solveh_banded(ab, -g.reshape(-1)).reshape(T, 2)
        a_new = np.clip(a + step, lower, upper)
        if np.abs(a_new - a).max() < 1e-6:
            a = a_new
            break
        a = a_new
    return a


def solve_end_joints(
    skeleton: Skeleton,
    quats: np.ndarray,
    root_t: np.ndarray,
    K: np.ndarray,
    landmarks: np.ndarray,
    landmarks_world: np.ndarray | None,
    offsets: dict[str, np.ndarray],
    opts: HandsFeetOptions | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The motion (quats (T, 15, 4) wxyz, root_t (T, 3) m, camera frame of intrinsics K) with
    its wrists' and ankles' local rotations solved from mediapipe's 2D landmarks (T, 33, 3)
    [x px, y px, visibility] (undistorted pixels of K) and world landmarks (T, 33, 3) m (or
    None), inside the joint limits (module docstring). ``offsets``: end_point_offsets of the
    template. Every other joint is returned unchanged. Also returns each end joint's evidence
    (T, 4) in END_JOINTS order: the summed visibility of its landmarks (0: solved from the
    neighbouring frames and the rest pose alone)."""
    opts = opts or HandsFeetOptions()
    quats = np.array(quats, dtype=np.float64, copy=True)
    landmarks = np.asarray(landmarks, float)
    if landmarks.shape != (len(quats), len(MEDIAPIPE_LANDMARK_NAMES), 3):
        raise ValueError(f"landmarks must be (T, 33, 3) for T = {len(quats)} frames, got {landmarks.shape}")
    pos, glob = skeleton.forward(quat_to_rotmat(quats), np.asarray(root_t, float))
    theta, _ = skeleton.quats_to_angles(quats)  # the current angles: the solve's start
    torso = torso_lengths_from_landmarks(landmarks)
    evidence = np.zeros((len(quats), len(END_JOINTS)))
    for n, joint in enumerate(END_JOINTS):
        j = JOINT_INDEX[joint]
        dofs = JOINT_DOF_START[j] + np.arange(2)
        problem = _EndJoint(skeleton, joint, (pos, glob), K, (landmarks, landmarks_world), offsets[joint], torso, opts)
        angles = _solve_angles(problem, theta[:, dofs], skeleton.lower[dofs], skeleton.upper[dofs], opts)
        quats[:, j] = rotmat_to_quat(problem.local(angles))
        evidence[:, n] = problem.evidence
    return quats, evidence
