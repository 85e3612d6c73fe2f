"""The initial fit's solver: Levenberg-Marquardt with analytic kinematic Jacobians, batched over
frames and starts (every frame a small 28-parameter problem, numpy solves all at once), joint
limits enforced by projection after each step."""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..model.camera import Camera
from ..model.kinematics import POSE_PARAMS, bone_directions, fk_with_axes, offset_points, pose_jacobian
from ..model.skeleton import OBSERVABLE_DOF, Skeleton, rotvec_to_rotmat
from ..util.progress import CancelFn, check_cancel
from .options import PRIOR_SCALE, FitOptions

#: the running fit's cancel check, seen by every LM iteration without threading it through each
#: helper; set by fit_monocular / fit_multiview for the duration of their call (per thread)
_CANCEL: contextvars.ContextVar[CancelFn | None] = contextvars.ContextVar("fit_cancel", default=None)


@contextlib.contextmanager
def cancel_checks(cancel: CancelFn | None):
    """Every LM iteration inside the block checks ``cancel``."""
    token = _CANCEL.set(cancel)
    try:
        yield
    finally:
        _CANCEL.reset(token)


@dataclass
class Views:
    """Stacked cameras: R (V, 3, 3), t (V, 3), fx, fy, cx, cy (V,)."""

    R: np.ndarray
    t: np.ndarray
    f: np.ndarray  # (V, 2)
    c: np.ndarray  # (V, 2)

    @classmethod
    def from_cameras(cls, cams: Sequence[Camera]) -> Views:
        return cls(
            np.stack([c.R for c in cams]),
            np.stack([c.t for c in cams]),
            np.stack([c.K[[0, 1], [0, 1]] for c in cams]),
            np.stack([c.K[[0, 1], [2, 2]] for c in cams]),
        )


@dataclass
class FitState:
    """A batch of B candidate poses and everything the solver derives from them."""

    R: np.ndarray  # (B, 3, 3)
    t: np.ndarray  # (B, 3)
    theta: np.ndarray  # (B, 30)
    pos: np.ndarray  # (B, 15, 3) world
    axes: np.ndarray  # (B, 30, 3) world DoF axes
    cam: np.ndarray  # (B, V, 15, 3) camera-frame joints
    err: np.ndarray  # (B, V, 15, 2) reprojection error in focal units
    cost: np.ndarray  # (B,)
    pivots: np.ndarray  # (B, 15, 3) world joint positions (= pos unless the keypoints are offset)

    def take(self, mask: np.ndarray, other: FitState) -> None:
        """Replace the rows where ``mask`` is True by ``other``'s."""
        for name in self.__dataclass_fields__:
            getattr(self, name)[mask] = getattr(other, name)[mask]

    def subset(self, rows: np.ndarray) -> FitState:
        return FitState(**{name: getattr(self, name)[rows] for name in self.__dataclass_fields__})

    def put(self, rows: np.ndarray, other: FitState) -> None:
        for name in self.__dataclass_fields__:
            getattr(self, name)[rows] = getattr(other, name)


def prior_cost(theta: np.ndarray, opts: FitOptions) -> np.ndarray:
    """(B,) pose prior energy of joint angles (B, 30)."""
    return ((opts.pose_prior * PRIOR_SCALE[OBSERVABLE_DOF] * theta[:, OBSERVABLE_DOF]) ** 2).sum(1)


def bone_disagreement(state: FitState, world) -> np.ndarray:
    """(B, 14) w_b ‖u_b − û_b‖² per bone (bone b ends at joint b + 1): the state's unit bone
    directions (from its joints) against the world landmarks' (world = (directions (B, 14, 3),
    weights (B, 14)), one row per state row)."""
    u, _ = bone_directions(state.pivots)
    directions, weights = world
    return weights * ((u - directions) ** 2).sum(-1)


def world_disagreement(state: FitState, world) -> np.ndarray:
    """(B,) the world landmarks' disagreement summed over the bones (bone_disagreement)."""
    return bone_disagreement(state, world).sum(-1)


def huber(norm: np.ndarray, delta: float) -> np.ndarray:
    return np.where(norm <= delta, norm**2, 2 * delta * norm - delta**2)


def evaluate(views: Views, skeleton: Skeleton, R, t, theta, kp, conf, opts: FitOptions) -> FitState:
    """FK, projection and energy of B poses against kp (B, V, 15, 2) px, conf (B, V, 15)."""
    offsets = getattr(opts, "keypoint_offsets", None)
    if offsets is None:
        pos, axes = fk_with_axes(skeleton, R, t, theta)
        pivots = pos
    else:  # the detector's keypoint definitions: points carried by the parent bones
        pivots, axes, glob = fk_with_axes(skeleton, R, t, theta, rotations=True)
        pos = offset_points(pivots, glob, offsets)
    cam = pos[:, None] @ np.swapaxes(views.R, 1, 2)[None] + views.t[None, :, None]
    z = np.maximum(cam[..., 2], 1e-3)
    err = cam[..., :2] / z[..., None] + (views.c[None, :, None] - kp) / views.f[None, :, None]
    norm = np.sqrt((err**2).sum(-1))
    cost = (conf * huber(norm, opts.huber)).sum(axis=(1, 2)) + prior_cost(theta, opts)
    return FitState(R, t, theta, pos, axes, cam, err, cost, pivots)


def _normal_equations(s: FitState, views: Views, conf, opts: FitOptions, n_active: int):
    """Gauss-Newton normal equations (B, n, n), (B, n) of the robust energy (IRLS weights)."""
    norm = np.sqrt((s.err**2).sum(-1))
    w = conf * np.where(norm <= opts.huber, 1.0, opts.huber / np.maximum(norm, 1e-12))
    inv_z = 1.0 / np.maximum(s.cam[..., 2], 1e-3)
    dproj = np.zeros(s.cam.shape[:-1] + (2, 3))
    dproj[..., 0, 0] = inv_z
    dproj[..., 1, 1] = inv_z
    dproj[..., :, 2] = -s.cam[..., :2] * (inv_z**2)[..., None]
    dproj = dproj @ views.R[None, :, None]  # d err / d world position (B, V, 15, 2, 3)
    J = dproj @ pose_jacobian(s.pos, s.axes, s.t, s.pivots)[:, None, ..., :n_active]  # (B, V, 15, 2, n)
    J = J.reshape(len(J), -1, n_active)
    wr = np.repeat(w.reshape(len(w), -1), 2, axis=1)  # per residual row
    Jt_w = np.swapaxes(J, 1, 2) * wr[:, None]
    JtJ = Jt_w @ J
    g = (Jt_w @ s.err.reshape(len(J), -1, 1))[..., 0]
    if n_active > 6:  # the pose prior on the observable angles
        idx = 6 + np.arange(len(OBSERVABLE_DOF))
        weight = (opts.pose_prior * PRIOR_SCALE[OBSERVABLE_DOF]) ** 2
        JtJ[:, idx, idx] += weight
        g[:, 6:] += weight * s.theta[:, OBSERVABLE_DOF]
    return JtJ, g


def levenberg_marquardt(views, skeleton, start, kp, conf, opts, iterations, free=None):
    """Batched LM over B independent problems from ``start`` = (R (B, 3, 3), t (B, 3), theta
    (B, 30)); returns their improved FitState. ``free``: what is solved for - None everything,
    "root" the root rotation and translation alone (pose held), a (30,) bool mask those joint
    angles alone (the root and the other angles held). A problem stops once a step gains less than
    ``opts.tolerance`` of its energy (or damping saturates), and later iterations only work on
    the ones still moving."""
    R, t, theta = start
    if len(R) > opts.max_batch:  # bounded memory on long videos: solve in blocks
        parts = [
            levenberg_marquardt(
                views,
                skeleton,
                tuple(a[i : i + opts.max_batch] for a in start),
                kp[i : i + opts.max_batch],
                conf[i : i + opts.max_batch],
                opts,
                iterations,
                free,
            )
            for i in range(0, len(R), opts.max_batch)
        ]
        return FitState(
            **{name: np.concatenate([getattr(p, name) for p in parts]) for name in FitState.__dataclass_fields__}
        )
    state = evaluate(views, skeleton, R.copy(), t.copy(), theta.copy(), kp, conf, opts)
    mu = np.full(len(R), 1e-3)
    root_only = isinstance(free, str) and free == "root"
    n_active = 6 if root_only else POSE_PARAMS
    eye = np.eye(n_active)
    active = np.arange(len(R))
    lower, upper = skeleton.lower[OBSERVABLE_DOF], skeleton.upper[OBSERVABLE_DOF]
    held = None
    if free is not None and not root_only:
        held = np.flatnonzero(np.r_[np.ones(6, bool), ~np.asarray(free, bool)[OBSERVABLE_DOF]])
    for _ in range(iterations):
        if not len(active):
            break
        check_cancel(_CANCEL.get())  # one iteration of one block takes well under a second
        sub = state.subset(active)
        k, c = kp[active], conf[active]
        JtJ, g = _normal_equations(sub, views, c, opts, n_active)
        if held is not None:  # held parameters: an identity row and no gradient, so no step
            JtJ[:, held, :] = 0.0
            JtJ[:, :, held] = 0.0
            JtJ[:, held, held] = 1.0
            g[:, held] = 0.0
        diag = np.einsum("bii->bi", JtJ)
        # Marquardt scaling, floored: a DoF the keypoints barely see (tiny diagonal) must not
        # get an undamped, huge step; nor may a frame the keypoints do not see at all (all zero)
        diag = np.maximum(diag, np.maximum(1e-3 * diag.mean(axis=1, keepdims=True), 1e-12))
        A = JtJ + mu[active, None, None] * (diag[:, :, None] * eye)
        step = -np.linalg.solve(A, g[..., None])[..., 0]
        theta_new = sub.theta.copy()
        if not root_only:
            theta_new[:, OBSERVABLE_DOF] = np.clip(sub.theta[:, OBSERVABLE_DOF] + step[:, 6:], lower, upper)
        cand = evaluate(
            views, skeleton, rotvec_to_rotmat(step[:, :3]) @ sub.R, sub.t + step[:, 3:6], theta_new, k, c, opts
        )
        better = cand.cost < sub.cost
        gain = (sub.cost - cand.cost) / np.maximum(sub.cost, 1e-300)
        sub.take(better, cand)
        state.put(active, sub)
        mu[active] = np.clip(np.where(better, mu[active] / 3.0, mu[active] * 4.0), 1e-7, 1e7)
        done = (better & (gain < opts.tolerance)) | (mu[active] >= 1e4)
        active = active[~done]
    return state
