"""Robust motion optimization (the paper's Sec. 4.2): refine HybridNet's motion against the video.

    E_total = E_3D + λ_2D·E_2D + λ_T·E_T + λ_S·E_S          (defaults λ_2D 1.0, λ_T 20.0, λ_S 0.3)

The λ defaults are the paper's in name only: the terms differ from the paper's by their residual
units (``sigma_*``, chosen on synthetic training takes), by the dropped 1/T, by E_T smoothing the
optimized motion rather than HybridNet's, by E_S's two-sided form and by its every-second-frame
stride (``silhouette_stride``); README "How we differ from the paper".

over the skeletal poses S_t = (θ_t, R_t, t_t) of all T frames at once (camera frame, OpenCV axes):

* E_3D = Σ_t ‖S_t − M(Q̂_t, t_t)‖²: stay with the network's motion (joint angles and the root
  rotation, chordal distance); residuals in units of ``sigma_angle`` radians.
* E_2D = Σ_t 1/|C_t| Σ_{i∈C_t} c_t^i ‖Π(J_i(S_t)) − p_t^i‖²: reprojection onto the keypoints whose
  confidence c is ≥ ``min_confidence`` (C_t), each weighted by its confidence (capture's default
  c is the calibrated P(keypoint right), core/confidence.py; with mediapipe's raw visibility,
  which says in view or not, c ≈ 1 and this is the paper's unweighted sum); residuals in units
  of ``sigma_2d`` × the person's median 2D height.
* E_T = Σ_t ‖S_t − S_{t+1}‖²: adjacent frames close (angles and root rotation in ``sigma_angle``
  radians, translation in ``sigma_translation`` metres).
* E_S (MonoPerfCap's silhouette term, both directions, 2D units as E_2D): boundary vertices of the
  posed template - those whose normal is perpendicular to the view ray - against the detected
  mask's distance transform, and points sampled along the mask's contour against the contour line
  through their nearest model boundary vertex (point to line, so sparse vertices slide along).
  Boundaries and matches are re-selected once per LM round (ICP-style).
* E_W (not in the paper; off unless ``lambda_w`` > 0): each bone's unit direction towards the
  same bone of mediapipe's world landmarks (metric, hip-centred, camera-aligned: the 3D the
  detection pass returns for free), weighted by the lower confidence of its two ends, with a
  Cauchy loss (weights re-computed per LM round) so mirrored or guessed landmarks count less.
* E_C (not in the paper; feet on the ground, core/contacts.py): where a heel is in contact
  (weight w = its probability through ``contact_gate``), the ankle A stays still from frame to
  frame (``lambda_c``) and, with ``lambda_g`` > 0, at its rest height h over the ground plane
  (n, d): Σ_t Σ_feet λ_c min(w_t, w_t+1)‖A_t − A_t+1‖² + λ_g w_t (n·A_t + d − h)², residuals in
  ``sigma_contact`` metres. The ankle, not the heel, because the template's ankle angles are
  leaves no keypoint observes: a planted foot's ankle is still whatever the foot's pitch.

Each term is a per-frame energy (the paper divides E_2D by T; here no term does, so the weights
mean the same for a 10-frame and a 10,000-frame capture). Joint angles stay inside the
skeleton's limits (projected after every step). Flip-flop as in the paper: the global
translation of all frames first (pose held), then the whole pose. The solver is
Levenberg-Marquardt with analytic Jacobians; E_T couples only neighbouring frames, so the normal
equations are block-tridiagonal and one block Cholesky (LAPACK on the per-frame blocks) solves
all frames together: the cost is linear in T.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.linalg.lapack import dpotrf, dtrtrs

from ..detect.silhouette import Silhouettes
from ..model.kinematics import (
    BONE_CHILD,
    BONE_PARENT,
    DESCENDANT,
    POSE_PARAMS,
    bone_directions,
    fk_with_axes,
    pose_jacobian,
    world_targets,
)
from ..model.skeleton import (
    DOF_JOINT,
    JOINT_INDEX,
    NUM_DOF,
    NUM_JOINTS,
    OBSERVABLE_DOF,
    Skeleton,
    rotmat_to_rotvec,
    rotvec_to_rotmat,
)
from ..util.schema import OptionGroup, option

Progress = Callable[[int, int], None]
TERMS = ("3d", "2d", "temporal", "silhouette", "world", "contact")
_ANKLES = np.array([JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]])
#: frames per chunk where a term's intermediate Jacobians are much larger than its result
_JACOBIAN_CHUNK = 512


@dataclass
class RefineOptions(OptionGroup):
    """Weights, units and solver settings of the robust optimization (see the module docstring)."""

    lambda_2d: float = option(1.0, help="weight of E_2D, the reprojection onto the keypoints", min=0.0)
    lambda_t: float = option(20.0, help="weight of E_T, the temporal smoothness", min=0.0)
    lambda_s: float = option(0.3, help="weight of E_S, the silhouette term", min=0.0)
    min_confidence: float = option(
        0.8,
        help="keypoints below this confidence are left to E_3D (the paper's thred)",
        min=0.0,
        max=1.0,
        advanced=True,
    )
    sigma_angle: float = option(0.2, help="radians: unit of the E_3D and E_T angle residuals", min=1e-9, advanced=True)
    sigma_translation: float = option(0.05, help="metres: unit of E_T's translation residuals", min=1e-9, advanced=True)
    sigma_2d: float = option(
        0.005, help="share of the person's 2D height: unit of E_2D and E_S", min=1e-9, advanced=True
    )
    translation_iterations: int = option(
        6, help="LM iterations of stage 1: the translation of all frames", min=0, advanced=True
    )
    pose_iterations: int = option(12, help="LM iterations of stage 2: the whole pose", min=0, advanced=True)
    silhouette_rounds: int = option(
        2, help="boundary re-selections per stage (LM iterations split among them)", min=1, advanced=True
    )
    boundary_vertices: int = option(64, help="model boundary vertices per frame (E_S)", min=1, advanced=True)
    contour_points: int = option(48, help="mask contour samples per frame (E_S)", min=1, advanced=True)
    surface_vertices: int = option(800, help="template vertices the boundary is chosen from", min=1, advanced=True)
    silhouette_stride: int = option(
        2, help="E_S on every k-th frame (E_T carries it to the others)", min=1, advanced=True
    )
    silhouette_cutoff: float = option(
        0.15, help="share of 2D height: farther silhouette residuals are ignored", min=0.0, advanced=True
    )
    lambda_w: float = option(
        3.0,
        help="weight of E_W: the bones' directions towards mediapipe's world landmarks (0: off)",
        min=0.0,
    )
    sigma_w: float = option(
        0.2, help="unit of E_W: the chord between unit bone directions (about radians)", min=1e-9, advanced=True
    )
    world_outlier: float = option(
        0.5,
        help="E_W's robust scale: bones whose direction is off by more than this chord count less (Cauchy)",
        min=1e-9,
        advanced=True,
    )
    lambda_c: float = option(
        10.0, help="weight of E_C's stillness: the ankles of feet in contact stay put (0: off)", min=0.0
    )
    lambda_g: float = option(
        0.3,
        help="weight of E_C's ground: the ankles of feet in contact at their rest height over the ground plane",
        min=0.0,
    )
    contact_gate: float = option(
        0.5,
        help="E_C weighs a foot by (p - gate) / (1 - gate), clipped to [0, 1], p its heel's contact probability",
        min=0.0,
        max=0.99,
        advanced=True,
    )
    sigma_contact: float = option(
        0.01, help="metres: unit of E_C's slide (per frame) and height residuals", min=1e-9, advanced=True
    )
    keypoint_model: str = option(
        "landmarks",
        help="what E_2D (and the initial fit) project: 'landmarks' (mediapipe's own landmark definitions on "
        "the template's surface, core/landmarks.py; anny bodies only) or 'joints' (the template's joint centres)",
        choices=("landmarks", "joints"),
        advanced=True,
    )
    terms: tuple[str, ...] = option(
        TERMS, help="energy terms used (switch terms off for ablations)", choices=TERMS, advanced=True
    )
    window_frames: int = option(
        1000,
        help="longer takes are solved in overlapping windows of this many frames, cross-faded where they "
        "overlap (bounds memory on hour-long takes; 0: every frame in one solve)",
        min=0,
        advanced=True,
    )
    window_overlap: int = option(
        60, help="frames neighbouring windows share (their middle half is cross-faded)", min=4, advanced=True
    )


@dataclass
class RefineResult:
    """quats (T, 15, 4) wxyz, root_t (T, 3) m, theta (T, 30) rad, root_rotvec (T, 3); energies:
    each term's value (weighted) before and after, e.g. energies['2d'] = (start, end)."""

    quats: np.ndarray
    root_t: np.ndarray
    theta: np.ndarray
    root_rotvec: np.ndarray
    energies: dict[str, tuple[float, float]] = field(default_factory=dict)


# --- the silhouette model: a vertex subset of the template, LBS on its top-4 bones ---------------


@dataclass
class SurfaceModel:
    """The template's surface as E_S sees it: ``rest`` (N, 3) vertices of the body frame,
    ``normals`` (N, 3) rest normals, ``bones`` (N, 4) and ``weights`` (N, 4) their four largest
    skin weights (renormalized)."""

    rest: np.ndarray
    normals: np.ndarray
    bones: np.ndarray
    weights: np.ndarray
    rest_joints: np.ndarray

    @classmethod
    def from_template(cls, template, count: int = 1500, pick: np.ndarray | None = None) -> "SurfaceModel":
        """Every k-th vertex of ``template`` (about ``count`` of them), or the vertices ``pick``,
        with area-weighted normals."""
        v, f = template.vertices, template.faces
        face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        normals = np.zeros_like(v)
        for k in range(3):
            np.add.at(normals, f[:, k], face_n)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        if pick is None:
            pick = np.arange(0, len(v), max(1, len(v) // count))
        w = template.weights[pick]
        bones = np.argsort(-w, axis=1)[:, :4]
        top = np.take_along_axis(w, bones, axis=1)
        return cls(v[pick], normals[pick], bones, top / top.sum(1, keepdims=True), template.joints)

    def pose_all(self, glob: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posed vertices (T, N, 3) and normals (T, N, 3) for global joint rotations
        (T, 15, 3, 3) and positions (T, 15, 3): LBS as one matrix product over the bones."""
        T = len(glob)
        dense = np.zeros((len(self.rest), NUM_JOINTS))
        np.put_along_axis(dense, self.bones, self.weights, axis=1)
        trans = pos - np.einsum("tjab,jb->tja", glob, self.rest_joints)
        affine = np.concatenate([glob, trans[..., None]], axis=-1).reshape(T, NUM_JOINTS, 12)
        A = np.matmul(dense[None], affine).reshape(T, -1, 3, 4)
        verts = (A[..., :3] * self.rest[None, :, None]).sum(-1) + A[..., 3]
        normals = (A[..., :3] * self.normals[None, :, None]).sum(-1)
        normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
        return verts, normals

    def pose_rows(self, glob: np.ndarray, pos: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posed copies per bone (T, n, 4, 3) and blended vertices (T, n, 3) of the vertices
        ``rows`` (T, n) of each frame."""
        bones, w = self.bones[rows], self.weights[rows]  # (T, n, 4)
        local = (self.rest[rows][:, :, None] - self.rest_joints[bones]).reshape(-1, 3)
        # one flat gather of the (frame, bone) rotations: several times faster than glob[t, bones]
        flat = (np.arange(len(glob))[:, None, None] * NUM_JOINTS + bones).ravel()
        rotations = glob.reshape(-1, 9).take(flat, axis=0).reshape(-1, 3, 3)
        copies = np.einsum("kij,kj->ki", rotations, local) + pos.reshape(-1, 3).take(flat, axis=0)
        copies = copies.reshape(bones.shape + (3,))
        return copies, (w[..., None] * copies).sum(2)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (broadcasting), faster than np.cross on big batches."""
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


# a vertex skinned to bone j moves with DoF d if j is d's joint or below it
_MOVES_VERTEX = (
    DESCENDANT[:, DOF_JOINT[OBSERVABLE_DOF]] | (np.arange(NUM_JOINTS)[:, None] == DOF_JOINT[OBSERVABLE_DOF][None])
).astype(float)


def _vertex_jacobian(copies, weights, bones, verts, t, pos, axes, regressor=None) -> np.ndarray:
    """d vertex / d parameters (T, n, 3, 28) for posed copies (T, n, 4, 3), their weights and
    bones (T, n, 4), blended vertices (T, n, 3), root translation (T, 3), joint positions
    (T, 15, 3) and DoF axes (T, 30, 3). With a ``regressor`` (k, n): the Jacobian (T, k, 3, 28)
    of the points ``regressor @ verts`` instead, exactly; every term is linear in the vertex,
    so it is blended before the cross products and the (T, n, 3, 28) array is never made."""
    wm = weights[..., None] * _MOVES_VERTEX[bones]  # (T, n, 4, 22)
    moved = np.matmul(wm.swapaxes(-1, -2), copies) - wm.sum(2)[..., None] * pos[:, DOF_JOINT[OBSERVABLE_DOF]][:, None]
    share = np.ones((verts.shape[1], 1))  # each point's sum of vertex weights
    if regressor is not None:
        T, n = moved.shape[:2]
        moved = np.matmul(regressor, moved.reshape(T, n, -1)).reshape(T, len(regressor), *moved.shape[2:])
        verts = np.matmul(regressor, verts)
        share = regressor.sum(1)[:, None]
    T, n = verts.shape[:2]
    J = np.empty((T, n, 3, POSE_PARAMS))
    rel_root = verts - share[None] * t[:, None]
    J[..., 0:3] = np.cross(np.eye(3)[None, None], rel_root[:, :, None]).swapaxes(2, 3)
    J[..., 3:6] = share[None, :, :, None] * np.eye(3)
    J[..., 6:] = _cross(axes[:, OBSERVABLE_DOF][:, None], moved).swapaxes(2, 3)
    return J


def _projection_jacobian(X: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (..., 2) of camera-frame points X (..., 3) and d pixel / d X (..., 2, 3)."""
    z = np.maximum(X[..., 2], 1e-3)
    f, c = K[[0, 1], [0, 1]], K[:2, 2]
    uv = X[..., :2] / z[..., None] * f + c
    D = np.zeros(X.shape[:-1] + (2, 3))
    D[..., 0, 0] = f[0] / z
    D[..., 1, 1] = f[1] / z
    D[..., :, 2] = -(uv - c) / z[..., None]
    return uv, D


def _bilinear(img: np.ndarray, grid_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples of images (T, h, w) at (T, n, 2) pixel positions and their exact
    gradient (T, n, 2) (clamped at the border)."""
    T, h, w = img.shape
    x = np.clip(grid_xy[..., 0], 0, w - 1.000001)
    y = np.clip(grid_xy[..., 1], 0, h - 1.000001)
    inside_x = (grid_xy[..., 0] >= 0) & (grid_xy[..., 0] <= w - 1.000001)
    inside_y = (grid_xy[..., 1] >= 0) & (grid_xy[..., 1] <= h - 1.000001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    tt = np.arange(T)[:, None]
    a, b = img[tt, y0, x0], img[tt, y0, x0 + 1]
    c, d = img[tt, y0 + 1, x0], img[tt, y0 + 1, x0 + 1]
    val = a * (1 - fx) * (1 - fy) + b * fx * (1 - fy) + c * (1 - fx) * fy + d * fx * fy
    gx = ((b - a) * (1 - fy) + (d - c) * fy) * inside_x
    gy = ((c - a) * (1 - fx) + (d - b) * fx) * inside_y
    return val, np.stack([gx, gy], -1)


@dataclass
class _Problem:
    """Everything fixed during one refinement: targets, observations, units."""

    skeleton: Skeleton
    K: np.ndarray
    R_hat: np.ndarray  # (T, 3, 3)
    theta_hat: np.ndarray  # (T, 30), inside the limits
    kp: np.ndarray  # (T, 15, 2) px
    w2d: np.ndarray  # (T, 15) per-joint weights of E_2D (0, or c / |C_t| on the gated keypoints)
    unit_px: float
    opts: RefineOptions
    surface: SurfaceModel | None = None
    distance: np.ndarray | None = None  # (S, h, w) float: distance outside the mask, mask px
    mask_scale: float = 1.0
    contour: np.ndarray | None = None  # (S, M, 2) px
    sil_frames: np.ndarray | None = None  # (S,) frames E_S looks at (with a silhouette)
    boundary: np.ndarray | None = None  # (T, n) selected surface vertices (re-selected per round)
    matches: np.ndarray | None = None  # (T, M) boundary slot matched to each contour point
    match_ok: np.ndarray | None = None  # (T, M)
    match_normal: np.ndarray | None = None  # (T, M, 2) model contour normal at the match
    world_dir: np.ndarray | None = None  # (T, 14, 3) unit bone directions of the world landmarks
    world_weight: np.ndarray | None = None  # (T, 14) E_W's per-bone weights (confidence / 14)
    world_robust: np.ndarray | None = None  # (T, 14) Cauchy weights, re-computed per LM round
    kp_surface: SurfaceModel | None = None  # the landmark regressor's vertices (E_2D on landmarks)
    kp_regressor: np.ndarray | None = None  # (15, n) each keypoint's weights over kp_surface's vertices
    contact_weight: np.ndarray | None = None  # (T, 2) heel contact probabilities, left and right
    ground: np.ndarray | None = None  # (4,) [n, d]: n·X + d is the height over the ground, m
    ankle_height: np.ndarray | None = None  # (2,) the ankles' rest heights over the soles, m

    def uses(self, term: str) -> bool:
        weight = {
            "3d": 1.0,
            "2d": self.opts.lambda_2d,
            "temporal": self.opts.lambda_t,
            "silhouette": self.opts.lambda_s,
            "world": self.opts.lambda_w,
            "contact": self.opts.lambda_c + self.opts.lambda_g,
        }[term]
        if term == "silhouette" and self.surface is None:
            return False
        if term == "world" and self.world_dir is None:
            return False
        if term == "contact" and self.contact_weight is None:
            return False
        return term in self.opts.terms and weight > 0


@dataclass
class _Pose:
    R: np.ndarray  # (T, 3, 3)
    t: np.ndarray  # (T, 3)
    theta: np.ndarray  # (T, 30)

    def step(self, delta: np.ndarray, skeleton: Skeleton) -> "_Pose":
        """The pose moved by delta (T, 28) = (root rotation increment, translation, angles), clipped to the limits."""
        theta = self.theta.copy()
        theta[:, OBSERVABLE_DOF] = np.clip(
            theta[:, OBSERVABLE_DOF] + delta[:, 6:], skeleton.lower[OBSERVABLE_DOF], skeleton.upper[OBSERVABLE_DOF]
        )
        return _Pose(rotvec_to_rotmat(delta[:, :3]) @ self.R, self.t + delta[:, 3:6], theta)


def _skew_columns(R: np.ndarray) -> np.ndarray:
    """d vec(exp(δ)R) / dδ at δ = 0, (T, 9, 3): column k is vec([e_k]x R) (row-major)."""
    out = np.empty(R.shape[:-2] + (9, 3))
    for k, e in enumerate(np.eye(3)):
        out[..., k] = np.cross(e, np.swapaxes(R, -1, -2)).swapaxes(-1, -2).reshape(*R.shape[:-2], 9)
    return out


#: frames from which a term is worth a thread of its own (below, the hand-over costs more)
THREAD_FRAMES = 64
_SECOND_CORE: dict = {}  # process id -> a one-thread pool (a forked child needs its own)


def _beside(frames: int, fn, *args):
    """``fn(*args)`` on a second thread where ``frames`` make it worth it and this process may
    use a second core; else now. Returns an object whose ``result()`` is fn's value."""
    from concurrent.futures import Future, ThreadPoolExecutor

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if frames >= THREAD_FRAMES and cores > 1:
        pool = _SECOND_CORE.get(os.getpid())
        if pool is None:
            pool = _SECOND_CORE[os.getpid()] = ThreadPoolExecutor(1, thread_name_prefix="refine")
        return pool.submit(fn, *args)
    done = Future()
    done.set_result(fn(*args))
    return done


def _terms(p: _Problem, pose: _Pose, jac: str | None = "pose"):
    """Residuals and Jacobians of every active term: (per-frame blocks [(name, r (T, m), J (T, m, 28))],
    coupled blocks [(name, r (T-1, m), Ja, Jb)] with Ja/Jb the Jacobians wrt frames t and t+1).
    ``jac``: "pose" (all 28 columns), "translation" (only columns 3:6 are filled; cheaper for
    the silhouette) or None (residuals only; Jacobians are None)."""
    o = p.opts
    T = len(pose.R)
    single, coupled = [], []
    s_ang = 1.0 / o.sigma_angle
    if p.uses("3d"):
        r = np.concatenate(
            [
                (pose.theta[:, OBSERVABLE_DOF] - p.theta_hat[:, OBSERVABLE_DOF]) * s_ang,
                (pose.R - p.R_hat).reshape(T, 9) * s_ang,
            ],
            axis=1,
        )
        J = None
        if jac:
            J = np.zeros((T, r.shape[1], POSE_PARAMS))
            J[:, np.arange(len(OBSERVABLE_DOF)), 6 + np.arange(len(OBSERVABLE_DOF))] = s_ang
            J[:, len(OBSERVABLE_DOF) :, 0:3] = _skew_columns(pose.R) * s_ang
        single.append(("3d", r, J))
    need_fk = p.uses("2d") or p.uses("silhouette") or p.uses("world") or p.uses("contact")
    glob = None
    if need_fk and p.kp_surface is not None and p.uses("2d"):
        pos, axes, glob = fk_with_axes(p.skeleton, pose.R, pose.t, pose.theta, rotations=True)
    elif need_fk:
        pos, axes = fk_with_axes(p.skeleton, pose.R, pose.t, pose.theta)
    silhouette = None
    if p.uses("silhouette"):  # on a second core while this one does the other terms (numpy frees the GIL)
        silhouette = _beside(len(p.sil_frames), _silhouette_terms, p, pose, pos, axes, jac)
    if p.uses("world"):
        single.append(("world", *_world_term(p, pose, pos, axes, jac)))
    if p.uses("contact"):
        height, slide = _contact_terms(p, pose, pos, axes, jac)
        single.append(height)
        if slide is not None:
            coupled.append(slide)
    if p.uses("2d"):
        points, Jpoints = _keypoint_points(p, pose, pos, axes, jac, glob)
        uv, D = _projection_jacobian(points, p.K)
        scale = np.sqrt(o.lambda_2d * p.w2d)[..., None] / p.unit_px  # (T, 15, 1)
        r = ((uv - p.kp) * scale).reshape(T, -1)
        J = None
        if jac:
            J = ((D @ Jpoints) * scale[..., None]).reshape(T, -1, POSE_PARAMS)
        single.append(("2d", r, J))
    if silhouette is not None:
        single.extend(silhouette.result())
    if p.uses("temporal") and T > 1:
        s_t = 1.0 / o.sigma_translation
        lam = np.sqrt(o.lambda_t)
        r = lam * np.concatenate(
            [
                (pose.theta[:-1, OBSERVABLE_DOF] - pose.theta[1:, OBSERVABLE_DOF]) * s_ang,
                (pose.R[:-1] - pose.R[1:]).reshape(T - 1, 9) * s_ang,
                (pose.t[:-1] - pose.t[1:]) * s_t,
            ],
            axis=1,
        )
        Ja = Jb = None
        if jac:
            m, n_obs = r.shape[1], len(OBSERVABLE_DOF)
            dR = _skew_columns(pose.R)  # (T, 9, 3)
            Ja, Jb = np.zeros((T - 1, m, POSE_PARAMS)), np.zeros((T - 1, m, POSE_PARAMS))
            Ja[:, np.arange(n_obs), 6 + np.arange(n_obs)] = lam * s_ang
            Jb[:, np.arange(n_obs), 6 + np.arange(n_obs)] = -lam * s_ang
            Ja[:, n_obs : n_obs + 9, 0:3] = lam * s_ang * dR[:-1]
            Jb[:, n_obs : n_obs + 9, 0:3] = -lam * s_ang * dR[1:]
            Ja[:, n_obs + 9 + np.arange(3), 3 + np.arange(3)] = lam * s_t
            Jb[:, n_obs + 9 + np.arange(3), 3 + np.arange(3)] = -lam * s_t
        coupled.append(("temporal", r, Ja, Jb))
    return single, coupled


def _keypoint_points(p: _Problem, pose: _Pose, pos: np.ndarray, axes: np.ndarray, jac: str | None, glob=None):
    """The model points E_2D projects (T, 15, 3) and their Jacobian (T, 15, 3, 28) (None
    without ``jac``): the joint centres, or the landmark regressor's blend of posed vertices
    (``glob`` (T, 15, 3, 3): the global joint rotations)."""
    if p.kp_surface is None:
        return pos, (pose_jacobian(pos, axes, pose.t) if jac else None)
    T, n = len(pos), len(p.kp_surface.rest)
    rows = np.broadcast_to(np.arange(n), (T, n))
    copies, verts = p.kp_surface.pose_rows(glob, pos, rows)
    points = np.matmul(p.kp_regressor, verts)  # (T, 15, 3)
    if not jac:
        return points, None
    if jac == "translation":  # a translation moves every point rigidly
        J = np.zeros(points.shape + (POSE_PARAMS,))
        J[..., 3:6] = np.eye(3)
        return points, J
    s = p.kp_surface
    J = np.empty((T, NUM_JOINTS, 3, POSE_PARAMS))
    for a in range(0, T, _JACOBIAN_CHUNK):  # in chunks of frames: the vertices' terms are large
        f = slice(a, min(T, a + _JACOBIAN_CHUNK))
        J[f] = _vertex_jacobian(
            copies[f], s.weights[rows[f]], s.bones[rows[f]], verts[f], pose.t[f], pos[f], axes[f], p.kp_regressor
        )
    return points, J


def _contact_terms(p: _Problem, pose: _Pose, pos: np.ndarray, axes: np.ndarray, jac: str | None):
    """E_C's blocks: the ankles' heights over the ground (T, 2) as a per-frame block, and
    their frame-to-frame slides (T-1, 6) as a coupled one (None for a single frame)."""
    o = p.opts
    T = len(pos)
    A = pos[:, _ANKLES]  # (T, 2, 3)
    n, d = p.ground[:3], p.ground[3]
    s_h = np.sqrt(o.lambda_g * p.contact_weight) / o.sigma_contact  # (T, 2)
    r_h = s_h * (A @ n + d - p.ankle_height)
    Jpos = pose_jacobian(pos, axes, pose.t)[:, _ANKLES] if jac else None  # (T, 2, 3, 28)
    J_h = (np.einsum("a,tkap->tkp", n, Jpos) * s_h[..., None]) if jac else None
    if T < 2:
        return ("contact", r_h, J_h), None
    s_s = np.sqrt(o.lambda_c * np.minimum(p.contact_weight[:-1], p.contact_weight[1:])) / o.sigma_contact
    r_s = (s_s[..., None] * (A[:-1] - A[1:])).reshape(T - 1, 6)
    Ja = Jb = None
    if jac:
        Ja = (s_s[..., None, None] * Jpos[:-1]).reshape(T - 1, 6, POSE_PARAMS)
        Jb = (-s_s[..., None, None] * Jpos[1:]).reshape(T - 1, 6, POSE_PARAMS)
    return ("contact", r_h, J_h), ("contact", r_s, Ja, Jb)


def _world_term(p: _Problem, pose: _Pose, pos: np.ndarray, axes: np.ndarray, jac: str | None):
    """E_W's residuals (T, 42) and Jacobian (T, 42, 28): each bone's unit direction (camera
    frame) minus the world landmarks' (mediapipe's axes are the camera's: x right, y down, z
    away), in units of ``sigma_w``, weighted by confidence and the robust weights."""
    o = p.opts
    T = len(pos)
    u, length = bone_directions(pos)
    scale = (np.sqrt(o.lambda_w * p.world_weight * p.world_robust) / o.sigma_w)[..., None]  # (T, 14, 1)
    r = ((u - p.world_dir) * scale).reshape(T, -1)
    if not jac:
        return r, None
    Jpos = pose_jacobian(pos, axes, pose.t)  # (T, 15, 3, 28)
    dv = Jpos[:, BONE_CHILD] - Jpos[:, BONE_PARENT]  # (T, 14, 3, 28)
    project = (np.eye(3) - u[..., :, None] * u[..., None, :]) / length[..., None]  # (T, 14, 3, 3)
    J = (project @ dv) * scale[..., None]
    return r, J.reshape(T, -1, POSE_PARAMS)


def _reweight_world(p: _Problem, pose: _Pose) -> None:
    """E_W's Cauchy weights at ``pose``: 1 / (1 + (e / world_outlier)^2), e the bone direction error."""
    if p.world_dir is None:
        return
    pos = p.skeleton.joints_from_angles(pose.theta, rotmat_to_rotvec(pose.R), pose.t)
    u, _ = bone_directions(pos)
    e = np.linalg.norm(u - p.world_dir, axis=-1)
    p.world_robust = 1.0 / (1.0 + (e / p.opts.world_outlier) ** 2)


def _select_boundary(p: _Problem, pose: _Pose) -> None:
    """Choose each frame's model boundary vertices (normal most perpendicular to the view ray)
    and match every mask contour sample to its nearest projected boundary vertex."""
    S = p.sil_frames
    local = np.array(p.skeleton.local_rotations(pose.theta[S]))
    local[:, 0] = pose.R[S]
    pos, glob = p.skeleton.forward(local, pose.t[S])
    verts, normals = p.surface.pose_all(glob, pos)
    view = verts / np.maximum(np.linalg.norm(verts, axis=-1, keepdims=True), 1e-9)
    grazing = np.abs((normals * view).sum(-1))
    n = min(p.opts.boundary_vertices, verts.shape[1])
    p.boundary = np.argpartition(grazing, n - 1, axis=1)[:, :n]
    chosen = np.take_along_axis(verts, p.boundary[..., None], axis=1)
    uv, D = _projection_jacobian(chosen, p.K)
    # the image-space outward normal of the model contour at each boundary vertex
    n2d = (D @ np.take_along_axis(normals, p.boundary[..., None], axis=1)[..., None])[..., 0]
    n2d /= np.maximum(np.linalg.norm(n2d, axis=-1, keepdims=True), 1e-12)
    d = np.linalg.norm(p.contour[:, :, None] - uv[:, None], axis=-1)  # (T, M, n)
    p.matches = d.argmin(axis=2)
    p.match_normal = np.take_along_axis(n2d, p.matches[..., None], axis=1)
    p.match_ok = d.min(axis=2) <= p.opts.silhouette_cutoff * p.unit_px / p.opts.sigma_2d


def _silhouette_terms(p: _Problem, pose: _Pose, pos: np.ndarray, axes: np.ndarray, jac: str | None = "pose"):
    """E_S's two directions for the current boundary selection (on the frames p.sil_frames;
    the other frames' rows are zero)."""
    o = p.opts
    T = len(pose.R)
    S = p.sil_frames
    local = np.array(p.skeleton.local_rotations(pose.theta[S]))
    local[:, 0] = pose.R[S]
    _, glob = p.skeleton.forward(local, pose.t[S])
    pos, axes, t = pos[S], axes[S], pose.t[S]
    rows = p.boundary
    copies, verts = p.surface.pose_rows(glob, pos, rows)
    uv, D = _projection_jacobian(verts, p.K)  # (S, n, 2), (S, n, 2, 3)
    Juv = None
    if jac == "pose":
        Jv = _vertex_jacobian(copies, p.surface.weights[rows], p.surface.bones[rows], verts, t, pos, axes)
        Juv = D @ Jv  # (S, n, 2, 28)
    elif jac:
        Juv = np.zeros(D.shape[:-1] + (POSE_PARAMS,))
        Juv[..., 3:6] = D  # a translation moves every vertex rigidly
    cutoff = o.silhouette_cutoff * p.unit_px / o.sigma_2d  # px
    # model -> mask: distance (image px) of each boundary vertex outside the detected mask
    dist, grad = _bilinear(p.distance, (uv + 0.5) * p.mask_scale - 0.5)
    dist = dist / p.mask_scale
    w1 = np.sqrt(o.lambda_s / rows.shape[1]) / p.unit_px * (dist < cutoff)
    # mask -> model: each contour sample to its matched boundary vertex, point to contour line
    w2 = np.sqrt(o.lambda_s / p.contour.shape[1]) / p.unit_px * p.match_ok
    ss = np.arange(len(S))[:, None]
    r1, r2 = np.zeros((T, rows.shape[1])), np.zeros((T, p.contour.shape[1]))
    r1[S] = dist * w1
    r2[S] = ((uv[ss, p.matches] - p.contour) * p.match_normal).sum(-1) * w2
    J1 = J2 = None
    if Juv is not None:
        J1, J2 = np.zeros(r1.shape + (POSE_PARAMS,)), np.zeros(r2.shape + (POSE_PARAMS,))
        J1[S] = np.matmul(grad[..., None, :], Juv)[..., 0, :] * w1[..., None]
        J2[S] = np.matmul(p.match_normal[..., None, :], Juv[ss, p.matches])[..., 0, :] * w2[..., None]
    return [("silhouette", r1, J1), ("silhouette", r2, J2)]


def _energies(single, coupled) -> dict[str, float]:
    out: dict[str, float] = {}
    for name, r, *_ in single + coupled:
        out[name] = out.get(name, 0.0) + float((r**2).sum())
    return out


def _normal_equations(single, coupled, cols: np.ndarray, T: int):
    """Block-tridiagonal Gauss-Newton system on the active parameter columns: diagonal blocks
    (T, n, n), off-diagonal blocks (T-1, n, n) between frames t and t+1, gradient (T, n)."""
    n = len(cols)
    B = np.zeros((max(T - 1, 0), n, n))
    J = np.concatenate([J[..., cols] for _, _, J in single], axis=1) if single else np.zeros((T, 0, n))
    r = np.concatenate([r for _, r, _ in single], axis=1) if single else np.zeros((T, 0))
    Jt = J.transpose(0, 2, 1)
    D = np.matmul(Jt, J)  # batched BLAS, much faster than einsum here
    g = np.matmul(Jt, r[..., None])[..., 0]
    for _, r, Ja, Jb in coupled:
        A, Bm = Ja[..., cols], Jb[..., cols]
        At, Bt = A.transpose(0, 2, 1), Bm.transpose(0, 2, 1)
        D[:-1] += np.matmul(At, A)
        D[1:] += np.matmul(Bt, Bm)
        B += np.matmul(At, Bm)
        g[:-1] += np.matmul(At, r[..., None])[..., 0]
        g[1:] += np.matmul(Bt, r[..., None])[..., 0]
    return D, B, g


def _solve_banded(D: np.ndarray, B: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Solve the symmetric block-tridiagonal system [D (T, n, n), B (T-1, n, n)] x = g (T, n):
    a block Cholesky frame after frame (LAPACK potrf/trtrs on n x n blocks), the same factor
    as a banded Cholesky of bandwidth 2n - 1 at a third of scipy's banded solver's time.
    np.linalg.LinAlgError where the system is not positive definite."""
    T, n, _ = D.shape
    factors = np.empty_like(D)  # L_t, lower: D_t - W_{t-1}^T W_{t-1} = L_t L_t^T
    coupling = np.empty((max(T - 1, 0), n, n))  # W_t = L_t^-1 B_t
    y = np.empty((T, n))
    for t in range(T):
        S, rhs = D[t], g[t]
        if t:
            W = coupling[t - 1]
            S, rhs = S - W.T @ W, rhs - W.T @ y[t - 1]
        L, info = dpotrf(S, lower=1, clean=1)
        if info:
            raise np.linalg.LinAlgError(f"the normal equations are not positive definite (frame {t})")
        factors[t] = L
        y[t] = dtrtrs(L, rhs, lower=1)[0]
        if t + 1 < T:
            coupling[t] = dtrtrs(L, B[t], lower=1)[0]
    x = np.empty((T, n))
    x[-1] = dtrtrs(factors[-1], y[-1], lower=1, trans=1)[0]
    for t in range(T - 2, -1, -1):
        x[t] = dtrtrs(factors[t], y[t] - coupling[t] @ x[t + 1], lower=1, trans=1)[0]
    return x


def _levenberg_marquardt(
    p: _Problem, pose: _Pose, cols: np.ndarray, iterations: int, tick: Callable[[], None]
) -> _Pose:
    """Projected LM on the parameter columns ``cols`` of every frame at once."""
    T = len(pose.R)
    mode = "translation" if set(cols.tolist()) <= {3, 4, 5} else "pose"
    single, coupled = _terms(p, pose, mode)
    cost = sum(_energies(single, coupled).values())
    mu = 1e-3
    idx = np.arange(len(cols))
    for _ in range(iterations):
        D, B, g = _normal_equations(single, coupled, cols, T)
        diag = np.einsum("tii->ti", D)
        floor = 1e-6 * max(float(diag.mean()), 1e-12)
        D[:, idx, idx] += mu * np.maximum(diag, floor) + 1e-12
        try:
            step = -_solve_banded(D, B, g)
        except np.linalg.LinAlgError:
            mu *= 10
            tick()
            continue
        delta = np.zeros((T, POSE_PARAMS))
        delta[:, cols] = step
        cand = pose.step(delta, p.skeleton)
        c_cost = sum(_energies(*_terms(p, cand, None)).values())
        tick()
        if c_cost < cost:
            gain = (cost - c_cost) / max(cost, 1e-300)
            pose, cost = cand, c_cost
            mu = max(mu / 3, 1e-9)
            if gain < 1e-5:
                break
            single, coupled = _terms(p, pose, mode)
        else:
            mu *= 4
            if mu > 1e6:
                break
    return pose


def person_height_px(
    kp: np.ndarray, conf: np.ndarray, min_confidence: float = 0.3, silhouettes: Silhouettes | None = None
) -> float:
    """Median over frames of the person's vertical extent in pixels: from the confident
    keypoints (T, 15, 2), else from the silhouettes, else 100."""
    y = np.where(conf >= min_confidence, kp[..., 1], np.nan)
    seen = np.isfinite(y).sum(1) >= 2
    ext = np.nanmax(y[seen], axis=1) - np.nanmin(y[seen], axis=1) if seen.any() else np.zeros(0)
    ext = ext[ext > 0]
    if len(ext):
        return float(np.median(ext))
    if silhouettes is not None and silhouettes.valid.any():
        rows = silhouettes.rows_seen()[silhouettes.valid]  # (n, h)
        top, bottom = rows.argmax(1), rows.shape[1] - rows[:, ::-1].argmax(1)
        return float(np.median(bottom - top) / silhouettes.scale)
    return 100.0


def _build_problem(
    skeleton, K, quats_hat, kp, conf, silhouettes, template, o: RefineOptions, world=None, contacts=None, ground=None
) -> _Problem:
    theta_hat, rv_hat = skeleton.quats_to_angles(quats_hat)
    theta_hat = np.clip(theta_hat, skeleton.lower, skeleton.upper)
    use = (conf >= o.min_confidence) & np.isfinite(kp).all(-1)
    w2d = np.where(use, conf / np.maximum(use.sum(1, keepdims=True), 1), 0.0)
    p = _Problem(
        skeleton,
        np.asarray(K, float),
        rotvec_to_rotmat(rv_hat),
        theta_hat,
        np.nan_to_num(kp),
        w2d,
        o.sigma_2d * person_height_px(kp, conf, silhouettes=silhouettes),
        o,
    )
    if template is not None and o.keypoint_model == "landmarks":
        from ..model.landmarks import keypoint_regressor

        found = keypoint_regressor(template)
        if found is not None:
            vertices, p.kp_regressor = found
            p.kp_surface = SurfaceModel.from_template(template, pick=vertices)
    if silhouettes is not None and template is not None and "silhouette" in o.terms and o.lambda_s > 0:
        contour, ok = silhouettes.contour_points(o.contour_points)
        frames = np.flatnonzero(ok & silhouettes.valid & (np.arange(len(silhouettes)) % o.silhouette_stride == 0))
        if len(frames):
            p.surface = SurfaceModel.from_template(template, o.surface_vertices)
            p.sil_frames = frames
            p.distance = silhouettes.subset(frames).distance_outside()
            p.mask_scale = silhouettes.scale
            p.contour = contour[frames]
    if world is not None and "world" in o.terms and o.lambda_w > 0:
        from .world_error import shipped_world_error_model

        p.world_dir, p.world_weight = world_targets(world, conf, shipped_world_error_model())
        p.world_robust = np.ones_like(p.world_weight)
    if contacts is not None and ground is not None and "contact" in o.terms and o.lambda_c + o.lambda_g > 0:
        from ..detect.contacts import HEELS, ankle_heights

        heel = np.nan_to_num(np.asarray(contacts, float)[:, HEELS])
        p.contact_weight = np.clip((heel - o.contact_gate) / (1.0 - o.contact_gate), 0.0, 1.0)
        p.ground = np.asarray(ground, float)
        p.ankle_height = ankle_heights(template)
    return p


def refine_motion(
    skeleton: Skeleton,
    K: np.ndarray,
    quats_hat: np.ndarray,
    root_t: np.ndarray,
    keypoints: np.ndarray,
    confidence: np.ndarray,
    silhouettes: Silhouettes | None = None,
    template=None,
    options: RefineOptions | None = None,
    progress: Progress | None = None,
    world: np.ndarray | None = None,
    contacts: np.ndarray | None = None,
    ground: np.ndarray | None = None,
    silhouette_distortion: np.ndarray | None = None,
) -> RefineResult:
    """Robust optimization of a motion against its video.

    quats_hat (T, 15, 4) wxyz: HybridNet's motion map (the E_3D target and the start);
    root_t (T, 3) m: the initial fit's translation (camera frame); keypoints (T, 15, 2) px
    (undistorted) with confidence (T, 15); K (3, 3). ``silhouettes`` (one per frame) and the
    ``template`` whose surface they are compared with enable E_S; without them it is off.
    ``world`` (T, 15, 3) m: mediapipe's world joints (label flips undone; NaN where nobody)
    enable E_W (with ``lambda_w`` > 0). ``contacts`` (T, 4) heel/toe contact probabilities
    (core/contacts.py) with the ``ground`` plane (4,) in the camera frame enable E_C (with
    ``lambda_c`` or ``lambda_g`` > 0; the ankles' rest heights come from ``template``).
    ``silhouette_distortion``: OpenCV distortion coefficients of the camera (K) the masks were
    seen by; they are moved into the keypoints' undistorted pixel space one window at a time
    (an undistorted copy of a long take's masks would double their memory)."""
    o = options or RefineOptions()
    quats_hat = np.asarray(quats_hat, float)
    T = len(quats_hat)
    kp = np.asarray(keypoints, float)
    conf = np.asarray(confidence, float)
    root_t = np.asarray(root_t, float)
    if (
        quats_hat.shape != (T, NUM_JOINTS, 4)
        or root_t.shape != (T, 3)
        or kp.shape != (T, NUM_JOINTS, 2)
        or conf.shape != (T, NUM_JOINTS)
    ):
        raise ValueError(
            f"refine_motion needs quats (T, 15, 4), root_t (T, 3), keypoints (T, 15, 2) and "
            f"confidence (T, 15) for the same T; got {quats_hat.shape}, {root_t.shape}, "
            f"{kp.shape}, {conf.shape}"
        )
    if T == 0:
        raise ValueError("nothing to refine: the motion has no frames")
    if silhouettes is not None and len(silhouettes) != T:
        raise ValueError(f"{len(silhouettes)} silhouettes for {T} frames")
    if world is not None and np.shape(world) != (T, NUM_JOINTS, 3):
        raise ValueError(f"world joints must be (T, 15, 3) for T = {T}, got {np.shape(world)}")
    if contacts is not None and np.shape(contacts) != (T, 4):
        raise ValueError(f"contacts must be (T, 4) for T = {T}, got {np.shape(contacts)}")
    if (contacts is None) != (ground is None):
        raise ValueError("E_C needs both the contacts and the ground plane")
    if ground is not None and np.shape(ground) != (4,):
        raise ValueError(f"the ground plane must be (4,) [n, d], got {np.shape(ground)}")
    args = (skeleton, K, quats_hat, root_t, kp, conf, silhouettes, template, o, progress, world, contacts, ground,
            silhouette_distortion)  # fmt: skip
    return _refine_in_windows(*args) if o.window_frames and T > o.window_frames else _refine_one(*args)


def refine_windows(T: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """The [first, last) frame ranges a take of T frames is solved in: ``window`` frames each,
    neighbours sharing at least ``overlap`` (the last one more, where T does not divide evenly)."""
    if window <= 0 or T <= window:
        return [(0, T)]
    overlap = min(overlap, window // 2)
    starts = list(range(0, T - window + 1, window - overlap))
    if starts[-1] != T - window:
        starts.append(T - window)
    return [(s, s + window) for s in starts]


def _cross_fade(n: int) -> np.ndarray:
    """(n,) the next window's share across an overlap of n frames: 0 over its first quarter
    (the frames where the next window starts, least settled), rising linearly over the middle half, 1
    over the last quarter."""
    margin = n // 4
    return np.clip((np.arange(n) - margin + 0.5) / max(n - 2 * margin, 1), 0.0, 1.0)


def _refine_in_windows(
    skeleton, K, quats_hat, root_t, kp, conf, silhouettes, template, o, progress, world, contacts, ground, distortion
) -> RefineResult:
    """refine_motion over refine_windows, each solved alone (memory bounded by the window) and
    cross-faded into its predecessor: joint angles and translations linearly, the root
    rotation by normalized quaternion blending. Energies: each window's, weighted by the share of
    its frames it keeps."""
    from scipy.spatial.transform import Rotation

    T = len(quats_hat)
    windows = refine_windows(T, o.window_frames, o.window_overlap)
    theta, trans, root = np.zeros((T, NUM_DOF)), np.zeros((T, 3)), np.zeros((T, 4))
    energies: dict[str, list[float]] = {}
    done_to = 0  # frames [0, done_to) hold the windows so far
    for i, (first, last) in enumerate(windows):
        step = None
        if progress:
            step = lambda d, n, i=i: progress(i * n + d, len(windows) * n)  # noqa: E731
        cut = slice(first, last)
        sil = None if silhouettes is None else silhouettes.subset(cut)
        r = _refine_one(
            skeleton, K, quats_hat[cut], root_t[cut], kp[cut], conf[cut], sil, template, o, step,
            None if world is None else world[cut], None if contacts is None else contacts[cut], ground, distortion,
        )  # fmt: skip
        q = Rotation.from_rotvec(r.root_rotvec).as_quat()  # xyzw; only blended, never returned as is
        shared = done_to - first
        fade = _cross_fade(shared)
        if shared:
            old = root[first:done_to]
            q[:shared] *= np.where((q[:shared] * old).sum(-1, keepdims=True) < 0, -1.0, 1.0)
            w = fade[:, None]
            theta[first:done_to] = (1 - w) * theta[first:done_to] + w * r.theta[:shared]
            trans[first:done_to] = (1 - w) * trans[first:done_to] + w * r.root_t[:shared]
            blend = (1 - w) * old + w * q[:shared]
            root[first:done_to] = blend / np.linalg.norm(blend, axis=-1, keepdims=True)
        theta[done_to:last], trans[done_to:last], root[done_to:last] = r.theta[shared:], r.root_t[shared:], q[shared:]
        following = windows[i + 1][0] if i + 1 < len(windows) else last
        kept = (last - first) - shared / 2 - (last - following) / 2
        for k, (start, end) in r.energies.items():
            acc = energies.setdefault(k, [0.0, 0.0])
            acc[0] += start * kept / (last - first)
            acc[1] += end * kept / (last - first)
        done_to = last
    rotvec = Rotation.from_quat(root).as_rotvec()
    return RefineResult(
        skeleton.angles_to_quats(theta, rotvec), trans, theta, rotvec, {k: tuple(v) for k, v in energies.items()}
    )


def _refine_one(
    skeleton, K, quats_hat, root_t, kp, conf, silhouettes, template, o, progress, world, contacts, ground, distortion
) -> RefineResult:
    """refine_motion's solve of every frame at once (inputs checked)."""
    if silhouettes is not None and distortion is not None:
        silhouettes = silhouettes.undistort(K, distortion)
    p = _build_problem(skeleton, K, quats_hat, kp, conf, silhouettes, template, o, world, contacts, ground)
    pose = _Pose(p.R_hat.copy(), root_t.copy(), p.theta_hat.copy())
    if p.surface is not None:
        _select_boundary(p, pose)
    start = _energies(*_terms(p, pose, None))
    rounds = o.silhouette_rounds if p.surface is not None else 1
    total = o.translation_iterations + o.pose_iterations
    done = [0]

    def tick():
        done[0] += 1
        if progress:
            progress(min(done[0], total), total)

    if progress:
        progress(0, total)
    first = True
    for cols, iterations in ((np.arange(3, 6), o.translation_iterations), (np.arange(POSE_PARAMS), o.pose_iterations)):
        per_round = [iterations // rounds + (k < iterations % rounds) for k in range(rounds)]
        for its in per_round:
            if its == 0:
                continue
            if p.surface is not None and not first:
                _select_boundary(p, pose)
            first = False
            _reweight_world(p, pose)
            before = done[0]
            pose = _levenberg_marquardt(p, pose, cols, its, tick)
            done[0] = before + its
    if progress:  # LM stops early once converged
        progress(total, total)
    end = _energies(*_terms(p, pose, None))  # with the last round's boundary
    rotvec = rotmat_to_rotvec(pose.R)
    return RefineResult(
        skeleton.angles_to_quats(pose.theta, rotvec),
        pose.t,
        pose.theta,
        rotvec,
        {k: (start.get(k, 0.0), end.get(k, 0.0)) for k in TERMS if p.uses(k)},
    )


def energy_terms(
    skeleton: Skeleton,
    K: np.ndarray,
    quats_hat: np.ndarray,
    keypoints: np.ndarray,
    confidence: np.ndarray,
    pose: tuple[np.ndarray, np.ndarray, np.ndarray],
    silhouettes: Silhouettes | None = None,
    template=None,
    options: RefineOptions | None = None,
    boundary_from=None,
    world: np.ndarray | None = None,
    contacts: np.ndarray | None = None,
    ground: np.ndarray | None = None,
):
    """The refinement's residual vector and Jacobian per term at ``pose`` = (theta (T, 30),
    root_rotvec (T, 3), root_t (T, 3)), for checks: {term: (residuals (m,), Jacobian (m, T*28))}
    with the Jacobian w.r.t. (root rotation increment, translation, observable angles) per frame.
    The silhouette boundary is selected at ``boundary_from`` (a pose tuple; default ``pose``)."""
    o = options or RefineOptions()
    p = _build_problem(
        skeleton,
        K,
        np.asarray(quats_hat, float),
        np.asarray(keypoints, float),
        np.asarray(confidence, float),
        silhouettes,
        template,
        o,
        world,
        contacts,
        ground,
    )
    theta, rv, t = pose
    state = _Pose(rotvec_to_rotmat(np.asarray(rv, float)), np.asarray(t, float), np.asarray(theta, float))
    if p.surface is not None:
        b = boundary_from or pose
        _select_boundary(
            p, _Pose(rotvec_to_rotmat(np.asarray(b[1], float)), np.asarray(b[2], float), np.asarray(b[0], float))
        )
    single, coupled = _terms(p, state)
    T = len(state.R)
    out: dict[str, list] = {}
    for name, r, J in single:
        m = r.shape[1]
        full = np.zeros((T, m, T, POSE_PARAMS))
        full[np.arange(T), :, np.arange(T)] = J
        out.setdefault(name, []).append((r.reshape(-1), full.reshape(T * m, T * POSE_PARAMS)))
    for name, r, Ja, Jb in coupled:
        m = r.shape[1]
        full = np.zeros((T - 1, m, T, POSE_PARAMS))
        full[np.arange(T - 1), :, np.arange(T - 1)] = Ja
        full[np.arange(T - 1), :, np.arange(1, T)] = Jb
        out.setdefault(name, []).append((r.reshape(-1), full.reshape((T - 1) * m, T * POSE_PARAMS)))
    return {k: (np.concatenate([a for a, _ in v]), np.concatenate([b for _, b in v])) for k, v in out.items()}
