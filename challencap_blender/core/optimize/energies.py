"""The robust optimization's energy terms (E_3D, E_2D, E_T, E_S, E_W, E_C, E_G) as residuals and
analytic Jacobians over all frames of a problem: refine.py's docstring defines them."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..model.kinematics import BONE_CHILD, BONE_PARENT, POSE_PARAMS, bone_directions, fk_with_axes, pose_jacobian
from ..model.mass import COM_WEIGHTS
from ..model.skeleton import JOINT_INDEX, NUM_JOINTS, OBSERVABLE_DOF, Skeleton, rotmat_to_rotvec, rotvec_to_rotmat
from .options import RefineOptions
from .surface import SurfaceModel, bilinear, projection_jacobian, vertex_jacobian

ANKLES = np.array([JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]])


#: frames per chunk where a term's intermediate Jacobians are much larger than its result
JACOBIAN_CHUNK = 512


@dataclass
class Problem:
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
    ground_d: np.ndarray | None = None  # (T, 2) per heel the plane offset d of its support level (else ground's)
    ankle_height: np.ndarray | None = None  # (2,) the ankles' rest heights over the soles, m
    flight_phase: np.ndarray | None = None  # (T,) int: each frame's flight phase, -1 on the ground (E_G)
    flight_target: np.ndarray | None = None  # (T, 3) the free-fall parabola of the CoM (refit per round)
    up: np.ndarray | None = None  # (3,) unit, camera frame (E_G's gravity is -G·up)
    fps: float = 30.0
    pin_joints: np.ndarray | None = None  # (T, 15, 3) the pinned poses' joints, camera frame (NaN: not pinned)

    def uses(self, term: str) -> bool:
        weight = {
            "3d": 1.0,
            "2d": self.opts.lambda_2d,
            "temporal": self.opts.lambda_t,
            "silhouette": self.opts.lambda_s,
            "world": self.opts.lambda_w,
            "contact": self.opts.lambda_c + self.opts.lambda_g,
            "flight": self.opts.lambda_flight,
            "pin": self.opts.lambda_pin,
        }[term]
        if term == "silhouette" and self.surface is None:
            return False
        if term == "world" and self.world_dir is None:
            return False
        if term == "contact" and self.contact_weight is None:
            return False
        if term == "flight" and (self.flight_target is None or not (self.flight_phase >= 0).any()):
            return False
        if term == "pin" and self.pin_joints is None:
            return False
        return term in self.opts.terms and weight > 0


@dataclass
class Pose:
    R: np.ndarray  # (T, 3, 3)
    t: np.ndarray  # (T, 3)
    theta: np.ndarray  # (T, 30)

    def step(self, delta: np.ndarray, skeleton: Skeleton) -> Pose:
        """The pose moved by delta (T, 28) = (root rotation increment, translation, angles), clipped to the limits."""
        theta = self.theta.copy()
        theta[:, OBSERVABLE_DOF] = np.clip(
            theta[:, OBSERVABLE_DOF] + delta[:, 6:], skeleton.lower[OBSERVABLE_DOF], skeleton.upper[OBSERVABLE_DOF]
        )
        return Pose(rotvec_to_rotmat(delta[:, :3]) @ self.R, self.t + delta[:, 3:6], theta)


def skew_columns(R: np.ndarray) -> np.ndarray:
    """d vec(exp(δ)R) / dδ at δ = 0, (T, 9, 3): column k is vec([e_k]x R) (row-major)."""
    out = np.empty(R.shape[:-2] + (9, 3))
    for k, e in enumerate(np.eye(3)):
        out[..., k] = np.cross(e, np.swapaxes(R, -1, -2)).swapaxes(-1, -2).reshape(*R.shape[:-2], 9)
    return out


#: frames from which a term is worth a thread of its own (below, the hand-over costs more)
THREAD_FRAMES = 64
_SECOND_CORE: dict = {}  # process id -> a one-thread pool (a forked child needs its own)


def beside(frames: int, fn, *args):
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


def target_term(p: Problem, pose: Pose, jac: str | None):
    """E_3D's residuals (T, m) and Jacobian (T, m, 28): the observable joint angles and the root
    rotation (chordal) minus HybridNet's, in units of ``sigma_angle`` radians."""
    T, s_ang = len(pose.R), 1.0 / p.opts.sigma_angle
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
        J[:, len(OBSERVABLE_DOF) :, 0:3] = skew_columns(pose.R) * s_ang
    return r, J


def evaluate_terms(p: Problem, pose: Pose, jac: str | None = "pose"):
    """Residuals and Jacobians of every active term: (per-frame blocks [(name, r (T, m), J (T, m, 28))],
    coupled blocks [(name, r (T-1, m), Ja, Jb)] with Ja/Jb the Jacobians wrt frames t and t+1).
    ``jac``: "pose" (all 28 columns), "translation" (only columns 3:6 are filled; cheaper for
    the silhouette) or None (residuals only; Jacobians are None)."""
    o = p.opts
    T = len(pose.R)
    single, coupled = [], []
    s_ang = 1.0 / o.sigma_angle
    if p.uses("3d"):
        single.append(("3d", *target_term(p, pose, jac)))
    need_fk = any(p.uses(term) for term in ("2d", "silhouette", "world", "contact", "flight", "pin"))
    glob = None
    if need_fk and p.kp_surface is not None and p.uses("2d"):
        pos, axes, glob = fk_with_axes(p.skeleton, pose.R, pose.t, pose.theta, rotations=True)
    elif need_fk:
        pos, axes = fk_with_axes(p.skeleton, pose.R, pose.t, pose.theta)
    silhouette = None
    if p.uses("silhouette"):  # on a second core while this one does the other terms (numpy frees the GIL)
        silhouette = beside(len(p.sil_frames), silhouette_terms, p, pose, pos, axes, jac)
    if p.uses("world"):
        single.append(("world", *world_term(p, pose, pos, axes, jac)))
    if p.uses("contact"):
        height, slide = contact_terms(p, pose, pos, axes, jac)
        single.append(height)
        if slide is not None:
            coupled.append(slide)
    if p.uses("flight"):
        single.append(("flight", *flight_term(p, pose, pos, axes, jac)))
    if p.uses("pin"):
        single.append(("pin", *pin_term(p, pose, pos, axes, jac)))
    if p.uses("2d"):
        points, Jpoints = keypoint_points(p, pose, pos, axes, jac, glob)
        uv, D = projection_jacobian(points, p.K)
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
            dR = skew_columns(pose.R)  # (T, 9, 3)
            Ja, Jb = np.zeros((T - 1, m, POSE_PARAMS)), np.zeros((T - 1, m, POSE_PARAMS))
            Ja[:, np.arange(n_obs), 6 + np.arange(n_obs)] = lam * s_ang
            Jb[:, np.arange(n_obs), 6 + np.arange(n_obs)] = -lam * s_ang
            Ja[:, n_obs : n_obs + 9, 0:3] = lam * s_ang * dR[:-1]
            Jb[:, n_obs : n_obs + 9, 0:3] = -lam * s_ang * dR[1:]
            Ja[:, n_obs + 9 + np.arange(3), 3 + np.arange(3)] = lam * s_t
            Jb[:, n_obs + 9 + np.arange(3), 3 + np.arange(3)] = -lam * s_t
        coupled.append(("temporal", r, Ja, Jb))
    return single, coupled


def keypoint_points(p: Problem, pose: Pose, pos: np.ndarray, axes: np.ndarray, jac: str | None, glob=None):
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
    for a in range(0, T, JACOBIAN_CHUNK):  # in chunks of frames: the vertices' terms are large
        f = slice(a, min(T, a + JACOBIAN_CHUNK))
        J[f] = vertex_jacobian(
            copies[f], s.weights[rows[f]], s.bones[rows[f]], verts[f], pose.t[f], pos[f], axes[f], p.kp_regressor
        )
    return points, J


def contact_terms(p: Problem, pose: Pose, pos: np.ndarray, axes: np.ndarray, jac: str | None):
    """E_C's blocks: the ankles' heights over the ground (T, 2) as a per-frame block, and
    their frame-to-frame slides (T-1, 6) as a coupled one (None for a single frame)."""
    o = p.opts
    T = len(pos)
    A = pos[:, ANKLES]  # (T, 2, 3)
    n, d = p.ground[:3], (p.ground[3] if p.ground_d is None else p.ground_d)
    s_h = np.sqrt(o.lambda_g * p.contact_weight) / o.sigma_contact  # (T, 2)
    r_h = s_h * (A @ n + d - p.ankle_height)
    Jpos = pose_jacobian(pos, axes, pose.t)[:, ANKLES] if jac else None  # (T, 2, 3, 28)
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


def flight_term(p: Problem, pose: Pose, pos: np.ndarray, axes: np.ndarray, jac: str | None):
    """E_G's residuals (T, 3) and Jacobian (T, 3, 28): in flight frames, the centre of mass
    (core/model/mass.py) minus its free-fall parabola (``flight_target``, refit each round by
    ``retarget_flight``), in units of ``sigma_flight`` metres; zero on the ground."""
    o = p.opts
    scale = np.where(p.flight_phase >= 0, np.sqrt(o.lambda_flight) / o.sigma_flight, 0.0)[:, None]  # (T, 1)
    com = np.einsum("j,tja->ta", COM_WEIGHTS, pos)
    r = (com - np.nan_to_num(p.flight_target)) * scale
    if not jac:
        return r, None
    Jpos = pose_jacobian(pos, axes, pose.t)  # (T, 15, 3, 28)
    return r, np.einsum("j,tjap->tap", COM_WEIGHTS, Jpos) * scale[..., None]


def pin_term(p: Problem, pose: Pose, pos: np.ndarray, axes: np.ndarray, jac: str | None):
    """E_pin's residuals (T, 45) and Jacobian (T, 45, 28): on pinned frames the joints minus
    the pinned pose's, in units of ``sigma_pin`` metres, weighted by ``lambda_pin``; zero on the others."""
    o = p.opts
    pinned = np.isfinite(p.pin_joints).all(axis=(1, 2))
    scale = np.where(pinned, np.sqrt(o.lambda_pin) / o.sigma_pin, 0.0)[:, None, None]  # (T, 1, 1)
    r = ((pos - np.nan_to_num(p.pin_joints)) * scale).reshape(len(pos), -1)
    if not jac:
        return r, None
    return r, (pose_jacobian(pos, axes, pose.t) * scale[..., None]).reshape(len(pos), -1, POSE_PARAMS)


def retarget_flight(p: Problem, pose: Pose) -> None:
    """E_G's targets at ``pose``: each flight phase's free-fall parabola nearest its CoM path."""
    if p.flight_phase is None or not (p.flight_phase >= 0).any():
        return
    from .flight import ballistic_targets

    pos = p.skeleton.joints_from_angles(pose.theta, rotmat_to_rotvec(pose.R), pose.t)
    com = np.einsum("j,tja->ta", COM_WEIGHTS, pos)
    phases = []
    for k in np.unique(p.flight_phase[p.flight_phase >= 0]):
        idx = np.flatnonzero(p.flight_phase == k)
        phases.append((int(idx[0]), int(idx[-1]) + 1))
    p.flight_target = ballistic_targets(com, phases, p.fps, p.up)


def world_term(p: Problem, pose: Pose, pos: np.ndarray, axes: np.ndarray, jac: str | None):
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


def reweight_world(p: Problem, pose: Pose) -> None:
    """E_W's Cauchy weights at ``pose``: 1 / (1 + (e / world_outlier)^2), e the bone direction error."""
    if p.world_dir is None:
        return
    pos = p.skeleton.joints_from_angles(pose.theta, rotmat_to_rotvec(pose.R), pose.t)
    u, _ = bone_directions(pos)
    e = np.linalg.norm(u - p.world_dir, axis=-1)
    p.world_robust = 1.0 / (1.0 + (e / p.opts.world_outlier) ** 2)


def select_boundary(p: Problem, pose: Pose) -> None:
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
    uv, D = projection_jacobian(chosen, p.K)
    # the image-space outward normal of the model contour at each boundary vertex
    n2d = (D @ np.take_along_axis(normals, p.boundary[..., None], axis=1)[..., None])[..., 0]
    n2d /= np.maximum(np.linalg.norm(n2d, axis=-1, keepdims=True), 1e-12)
    d = np.linalg.norm(p.contour[:, :, None] - uv[:, None], axis=-1)  # (T, M, n)
    p.matches = d.argmin(axis=2)
    p.match_normal = np.take_along_axis(n2d, p.matches[..., None], axis=1)
    p.match_ok = d.min(axis=2) <= p.opts.silhouette_cutoff * p.unit_px / p.opts.sigma_2d


def silhouette_terms(p: Problem, pose: Pose, pos: np.ndarray, axes: np.ndarray, jac: str | None = "pose"):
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
    uv, D = projection_jacobian(verts, p.K)  # (S, n, 2), (S, n, 2, 3)
    Juv = None
    if jac == "pose":
        Jv = vertex_jacobian(copies, p.surface.weights[rows], p.surface.bones[rows], verts, t, pos, axes)
        Juv = D @ Jv  # (S, n, 2, 28)
    elif jac:
        Juv = np.zeros(D.shape[:-1] + (POSE_PARAMS,))
        Juv[..., 3:6] = D  # a translation moves every vertex rigidly
    cutoff = o.silhouette_cutoff * p.unit_px / o.sigma_2d  # px
    # model -> mask: distance (image px) of each boundary vertex outside the detected mask
    dist, grad = bilinear(p.distance, (uv + 0.5) * p.mask_scale - 0.5)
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


def term_energies(single, coupled) -> dict[str, float]:
    out: dict[str, float] = {}
    for name, r, *_ in single + coupled:
        out[name] = out.get(name, 0.0) + float((r**2).sum())
    return out
