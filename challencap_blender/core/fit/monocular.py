"""Initial skeletal fit (the paper's preprocessing stage: MonoPerfCap's 2D term only).

Per frame, find the root rotation R, root translation t and joint angles theta (inside the
limits table) whose projected joints match the confident 2D keypoints:

    E(S_t) = sum_views sum_j  c_j · huber(|| Pi_v(J_j(S_t)) - p_j || / f_v)  +  sigma_pose^2 ||theta||^2

Residuals are in units of the focal length (≈ radians of view), so the weights mean the same
for any resolution. The solver is Levenberg-Marquardt with analytic kinematic Jacobians,
batched over frames (and over several root-orientation starts per frame): every frame is a small
28-parameter problem, and numpy solves all of them at once. Joint limits are enforced by
projection after each step. Frames are then warm-started from their neighbours' solutions
(forward and backward sweeps) and keep whichever solution explains their keypoints better, so
the fit is consistent frame to frame. Leaf joints (wrists, ankles) are unobservable from 15
joints and stay at rest.

The multi-view variant takes N calibrated cameras (world -> camera R, t) and fits in the world
frame, starting from a triangulation; the sparse-view reference of HybridNet uses it.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from ..detect.observations import Observations
from ..model.camera import Camera
from ..model.depth_twins import LIMB_CHAINS
from ..model.skeleton import (
    BODY_PARTS,
    DOF_JOINT,
    JOINT_DOF_START,
    JOINT_INDEX,
    NUM_DOF,
    NUM_JOINTS,
    Skeleton,
    _axis_rotmats,
    rotation_from_covariance,
    rotmat_to_rotvec,
)
from ..util.progress import CancelFn
from ..util.windows import blocks, even_edges
from .bridge import bridge_rotations
from .options import PRIOR_SCALE, FitOptions, FitResult
from .solver import FitState, Views, bone_disagreement, cancel_checks, huber, levenberg_marquardt, world_disagreement
from .twins import choose_twin_path

Progress = Callable[[int, int], None]


# --- initialisation -----------------------------------------------------------------------------

_FACING_CAMERA = np.diag([1.0, -1.0, -1.0])  # body (x left, y up, z fwd) -> camera, facing it
#: conjugating a root rotation by this mirrors the torso in depth: its depth twin
_DEPTH_FLIP = np.diag([1.0, 1.0, -1.0])
_SCALE_BONES = [
    ("pelvis", "neck"),
    ("l_shoulder", "r_shoulder"),
    ("l_hip", "r_hip"),
    ("l_hip", "l_knee"),
    ("r_hip", "r_knee"),
    ("l_knee", "l_ankle"),
    ("r_knee", "r_ankle"),
    ("l_shoulder", "l_elbow"),
    ("r_shoulder", "r_elbow"),
]


_TORSO_MASK = np.isin(
    np.arange(NUM_JOINTS),
    [JOINT_INDEX[n] for n in ("pelvis", "spine", "neck", "l_shoulder", "r_shoulder", "l_hip", "r_hip")],
).astype(float)


# Cold starts bend elbows and knees a little: at exactly straight, a hinge moves its child
# along the view ray, the 2D gradient is zero and LM could never discover the flexion.
_START_FLEXION = {"l_elbow": 1.0, "r_elbow": 1.0, "l_knee": 0.3, "r_knee": 0.3}  # from straight


class NobodyToFitError(ValueError):
    """No frame of the clip shows enough confident keypoints to fit anyone."""


def _cold_start_theta(skeleton: Skeleton) -> np.ndarray:
    """(30,) the rest pose with the hinges bent _START_FLEXION from straight."""
    theta = np.zeros(NUM_DOF)
    for name, angle in _START_FLEXION.items():
        d = JOINT_DOF_START[JOINT_INDEX[name]]
        theta[d] = angle - skeleton.rest_bend[d]
    return theta


def _limb_starts(skeleton: Skeleton) -> np.ndarray:
    """(L, 30) start poses; start k sets every arm and leg to its k-th configuration."""
    arm = [(0.0, 0.0), (0.0, 1.5), (-1.5, 0.0), (-2.6, 0.6), (0.7, 0.3)]  # shoulder (x, z)
    leg = [(0.0, 0.0), (0.0, 0.8), (-1.3, 0.0), (-1.8, 0.4), (0.4, 0.2)]  # hip (x, z)
    starts = np.tile(_cold_start_theta(skeleton), (len(arm), 1))
    for k, ((ax, az), (lx, lz)) in enumerate(zip(arm, leg, strict=False)):
        for side in ("l_", "r_"):
            for joint, (x, z) in ((side + "shoulder", (ax, az)), (side + "hip", (lx, lz))):
                start = JOINT_DOF_START[JOINT_INDEX[joint]]
                starts[k, start], starts[k, start + 2] = x, z
    return starts


_LIMBS = []
for _part in ("left_arm", "right_arm", "left_leg", "right_leg"):
    _joints = np.array(BODY_PARTS[_part])
    _LIMBS.append((_joints, np.flatnonzero(np.isin(DOF_JOINT, _joints))))


def _bone_length(skeleton: Skeleton, a: str, b: str) -> float:
    return float(np.linalg.norm(skeleton.rest_joints[JOINT_INDEX[a]] - skeleton.rest_joints[JOINT_INDEX[b]]))


def _monocular_starts(skeleton: Skeleton, K: np.ndarray, kp: np.ndarray, conf: np.ndarray, opts: FitOptions):
    """Cold starts (T, S): root rotations (T, S, 3, 3) and translations (T, S, 3)."""
    T = len(kp)
    ok = conf >= opts.min_confidence
    P, N = JOINT_INDEX["pelvis"], JOINT_INDEX["neck"]
    torso = kp[:, N] - kp[:, P]
    roll = np.where(ok[:, P] & ok[:, N], np.arctan2(torso[:, 0], -torso[:, 1]), 0.0)
    roll_R = _axis_rotmats(roll, 2)
    # depth: a bone can only look shorter than it is, so the tightest f·L/l bound wins
    f = K[0, 0]
    depth = np.full(T, np.inf)
    for a, b in _SCALE_BONES:
        ia, ib = JOINT_INDEX[a], JOINT_INDEX[b]
        length_px = np.linalg.norm(kp[:, ia] - kp[:, ib], axis=-1)
        valid = ok[:, ia] & ok[:, ib] & (length_px > 2.0)
        depth = np.where(
            valid, np.minimum(depth, f * _bone_length(skeleton, a, b) / np.maximum(length_px, 1e-6)), depth
        )
    depth = np.where(np.isfinite(depth), depth, 3.0)
    # pelvis position from the pelvis keypoint (or the mean of the confident ones)
    w = ok.astype(float)
    centre = np.where(ok[:, P, None], kp[:, P], (kp * w[..., None]).sum(1) / np.maximum(w.sum(1), 1)[:, None])
    ray = np.concatenate([(centre - K[:2, 2]) / K[[0, 1], [0, 1]], np.ones((T, 1))], axis=1)
    t0 = ray * depth[:, None]
    yaws = np.arange(opts.yaw_starts) * (2 * np.pi / opts.yaw_starts)
    yaw_R = _axis_rotmats(yaws, 1)  # about the body's up axis
    R0 = roll_R[:, None] @ _FACING_CAMERA @ yaw_R[None]
    return R0, np.repeat(t0[:, None], opts.yaw_starts, axis=1)


def triangulate(cams: Sequence[Camera], kp: np.ndarray, conf: np.ndarray, min_confidence: float = 0.3):
    """DLT triangulation: kp (T, V, 15, 2) px, conf (T, V, 15) -> points (T, 15, 3) world and the
    number of views used (T, 15); points seen by fewer than 2 views are NaN."""
    P = np.stack([c.K @ np.concatenate([c.R, c.t[:, None]], axis=1) for c in cams])  # (V, 3, 4)
    w = np.where(conf >= min_confidence, conf, 0.0)
    rows_x = kp[..., 0, None] * P[None, :, None, 2] - P[None, :, None, 0]
    rows_y = kp[..., 1, None] * P[None, :, None, 2] - P[None, :, None, 1]
    A = np.concatenate([rows_x * w[..., None], rows_y * w[..., None]], axis=1)  # (T, 2V, 15, 4)
    A = np.moveaxis(A, 2, 1)  # (T, 15, 2V, 4)
    _, _, vt = np.linalg.svd(A)
    X = vt[..., -1, :]
    pts = X[..., :3] / np.where(np.abs(X[..., 3:]) > 1e-12, X[..., 3:], np.nan)
    views = (w > 0).sum(axis=1)
    pts[views < 2] = np.nan
    return pts, views


def _kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Rotations (T, 3, 3) best mapping centred src (N, 3) onto dst (T, N, 3)."""
    w = weights[..., None]
    src_c = src - (w * src).sum(1, keepdims=True) / np.maximum(w.sum(1, keepdims=True), 1e-9)
    dst_c = dst - (w * dst).sum(1, keepdims=True) / np.maximum(w.sum(1, keepdims=True), 1e-9)
    return rotation_from_covariance(np.einsum("tni,tnj->tij", w * src_c, dst_c))


# --- the fits -----------------------------------------------------------------------------------


def _interpolate_missing(values: np.ndarray, fitted: np.ndarray) -> np.ndarray:
    """Linear interpolation over time of rows (T, ...) where ``fitted`` is False (held at ends)."""
    if fitted.all():
        return values
    idx = np.flatnonzero(fitted)
    flat = values.reshape(len(values), -1)
    out = np.empty_like(flat)
    for c in range(flat.shape[1]):
        out[:, c] = np.interp(np.arange(len(values)), idx, flat[idx, c])
    return out.reshape(values.shape)


class _Ticker:
    """Reports solver stages to a progress(done, total) callback."""

    def __init__(self, progress: Progress | None, total: int):
        self.progress, self.total, self.done = progress, total, 0
        if progress:
            progress(0, total)

    def __call__(self) -> None:
        self.done = min(self.done + 1, self.total)
        if self.progress:
            self.progress(self.done, self.total)


def _relative_rms(state: FitState, conf: np.ndarray, views: Views, kp: np.ndarray) -> np.ndarray:
    """(B,) confidence-weighted RMS reprojection error relative to the person's 2D height."""
    err_px = state.err * views.f[None, :, None]
    rms = np.sqrt((conf * (err_px**2).sum(-1)).sum((1, 2)) / np.maximum(conf.sum((1, 2)), 1e-9))
    present = conf > 0
    y = np.where(present, kp[..., 1], np.nan)
    height = np.nanmax(np.nanmax(y, axis=2) - np.nanmin(y, axis=2), axis=1)
    return rms / np.maximum(np.nan_to_num(height, nan=1.0), 1.0)


def _tile(x: np.ndarray, k: int) -> np.ndarray:
    """Repeat every row k times: (n, ...) -> (n * k, ...), row i*k + j = x[i]."""
    return np.repeat(x, k, axis=0)


def _per_joint_cost(state: FitState, conf: np.ndarray, opts: FitOptions) -> np.ndarray:
    """(B, 15) robust 2D energy of each joint, summed over views."""
    return (conf * huber(np.sqrt((state.err**2).sum(-1)), opts.huber)).sum(axis=1)


def _choice_cost(state: FitState, world, opts: FitOptions) -> np.ndarray:
    """The cost candidates are chosen by: the fit's energy, plus ``world_choice`` × the world
    landmarks' disagreement where they are given."""
    if world is None or opts.world_choice <= 0:
        return state.cost
    return state.cost + opts.world_choice * world_disagreement(state, world)


def _cold_start(views, skeleton, kp, conf, R0, t0, opts: FitOptions, world=None) -> FitState:
    """Solve n frames from scratch. R0 (n, S, 3, 3), t0 (n, S, 3): root starts per frame.

    1) The rest torso is placed rigidly (root only, torso keypoints) from each root start, and
       the best placement - plus, monocularly, its mirror image in depth - is kept.
    2) From each kept root, every limb starts from each of LIMB_STARTS (all solved together).
       Limbs only interact through the torso, so each limb keeps its own best start.
    3) The composed poses are refined, and the better root candidate wins."""
    n, S = R0.shape[:2]
    theta0 = np.tile(_cold_start_theta(skeleton), (n * S, 1))
    limb_starts = _limb_starts(skeleton)
    placed = levenberg_marquardt(
        views,
        skeleton,
        (R0.reshape(-1, 3, 3), t0.reshape(-1, 3), theta0),
        _tile(kp, S),
        _tile(conf, S) * _TORSO_MASK,
        opts,
        opts.start_iterations,
        free="root",
    )
    best = placed.cost.reshape(n, S).argmin(axis=1) + np.arange(n) * S
    roots_R, roots_t = [placed.R[best]], [placed.t[best]]
    if opts.depth_flip and len(views.R) == 1:
        # The torso's joints are nearly coplanar, so its orientation mirrored in depth (turned
        # towards vs away from the camera) projects almost the same: LM cannot cross from one
        # to the other, so both are tried.
        roots_R.append(_DEPTH_FLIP @ placed.R[best] @ _DEPTH_FLIP)
        roots_t.append(placed.t[best])
    L = len(limb_starts)
    result = None
    for R, t in zip(roots_R, roots_t, strict=False):
        starts = np.tile(limb_starts, (n, 1))  # (n * L, 30)
        trials = levenberg_marquardt(
            views,
            skeleton,
            (_tile(R, L), _tile(t, L), starts),
            _tile(kp, L),
            _tile(conf, L),
            opts,
            opts.start_iterations,
        )
        joint_cost = _per_joint_cost(trials, _tile(conf, L), opts).reshape(n, L, NUM_JOINTS)
        theta = trials.theta.reshape(n, L, NUM_DOF)
        composed = theta[np.arange(n), trials.cost.reshape(n, L).argmin(axis=1)].copy()
        # the world landmarks' vote on each limb: their disagreement over the limb's bones
        per_bone = np.zeros((n, L, NUM_JOINTS - 1))
        if world is not None and opts.world_limbs > 0:
            tiled = tuple(_tile(a, L) for a in world)  # each frame's landmarks for each of its L trials
            per_bone = opts.world_limbs * bone_disagreement(trials, tiled).reshape(n, L, -1)
        for part_joints, part_dofs in _LIMBS:
            prior = ((opts.pose_prior * PRIOR_SCALE[part_dofs] * theta[..., part_dofs]) ** 2).sum(-1)
            vote = per_bone[..., part_joints - 1].sum(-1)
            pick = (joint_cost[..., part_joints].sum(-1) + prior + vote).argmin(axis=1)
            composed[:, part_dofs] = theta[np.arange(n), pick][:, part_dofs]
        whole = trials.cost.reshape(n, L).argmin(axis=1) + np.arange(n) * L
        refined = levenberg_marquardt(
            views, skeleton, (trials.R[whole], trials.t[whole], composed), kp, conf, opts, opts.iterations
        )
        if result is None:
            result = refined
        else:  # the depth twin: where the 2D cost can hardly tell, the world landmarks can
            result.take(_choice_cost(refined, world, opts) < _choice_cost(result, world, opts), refined)
    return result


def _window_margin(opts: FitOptions) -> int:
    """Frames a fitting window reaches past the ones it keeps: farther than a keyframe's warm
    starts and the neighbour sweeps carry a solution (a frame's result depends on no frame beyond)."""
    return opts.keyframe_step + 2 * opts.sweeps + 2


def fit_windows(n: int, window: int, margin: int, align: int = 1) -> list[tuple[int, int, int, int]]:
    """Overlapping windows over ``n`` frames: (first, last, keep_first, keep_last) each, the
    window solving frames [first, last) and keeping [keep_first, keep_last); the kept ranges
    tile [0, n), each sits at least ``margin`` frames inside its window where the take goes
    on, and each window starts on a multiple of ``align`` (the keyframe grid). ``window`` 0
    (or n <= window): one window."""
    if window <= 0 or n <= window:
        return [(0, n, 0, n)]
    keep = max(window - 2 * margin - align, 1)
    plan = blocks(even_edges(n, keep), n, before=margin, after=margin, align=align)
    return [(b.first, b.last, b.keep.start, b.keep.stop) for b in plan]


def _solve_frames(views, skeleton, kp_f, conf_f, starts, opts: FitOptions, tick, world=None):
    """Steps 1-5 of _solve on frames that all have enough keypoints: kp_f (n, V, 15, 2),
    conf_f (n, V, 15), cold ``starts`` (R0 (n, S, 3, 3), t0 (n, S, 3)); world as in _solve, on
    these frames. Returns the FitState and the twins each frame took (n, 5) bool (core.fit.twins)."""
    R0, t0 = starts
    n = len(kp_f)
    step = max(1, opts.keyframe_step)
    keys = np.unique(np.r_[np.arange(0, n, step), n - 1])
    # 1) cold starts on keyframes
    pick = lambda rows: None if world is None else tuple(a[rows] for a in world)  # noqa: E731
    state = _cold_start(views, skeleton, kp_f[keys], conf_f[keys], R0[keys], t0[keys], opts, pick(keys))
    # every frame starts as a copy of the keyframe at or before it
    state = state.subset(np.searchsorted(keys, np.arange(n), side="right") - 1)
    tick()
    # 2) frames between keyframes, warm-started from their predecessor (vectorized across gaps)
    for offset in range(1, step):
        rows = (keys[:-1] + offset)[(keys[:-1] + offset) < keys[1:]]
        if len(rows):
            warm = levenberg_marquardt(
                views,
                skeleton,
                (state.R[rows - 1], state.t[rows - 1], state.theta[rows - 1]),
                kp_f[rows],
                conf_f[rows],
                opts,
                opts.iterations,
            )
            state.put(rows, warm)
    # 3) frames the warm start explains badly (a jump, a new pose) get a cold start too
    bad = np.flatnonzero(_relative_rms(state, conf_f, views, kp_f) > opts.restart_error)
    bad = bad[~np.isin(bad, keys)]
    if len(bad):
        cold = _cold_start(views, skeleton, kp_f[bad], conf_f[bad], R0[bad], t0[bad], opts, pick(bad))
        better = _choice_cost(cold, pick(bad), opts) < _choice_cost(state.subset(bad), pick(bad), opts)
        state.put(bad[better], cold.subset(np.flatnonzero(better)))
    tick()
    # 4) sweeps: every frame also tries its neighbours' solutions, forward then backward
    for _ in range(opts.sweeps):
        for shift in (1, -1):
            if n < 2:
                break
            src = np.clip(np.arange(n) - shift, 0, n - 1)
            warm = levenberg_marquardt(
                views,
                skeleton,
                (state.R[src], state.t[src], state.theta[src]),
                kp_f,
                conf_f,
                opts,
                opts.sweep_iterations,
            )
            everyone = np.arange(n)
            state.take(
                _choice_cost(warm, pick(everyone), opts) < _choice_cost(state, pick(everyone), opts) - 1e-12, warm
            )
            tick()
    if opts.twin_path and len(views.R) == 1:
        state, took = _twin_path(views, skeleton, kp_f, conf_f, state, opts, world)
        tick()
        return state, took
    return state, np.zeros((n, 1 + len(LIMB_CHAINS)), bool)


def _twin_path(views, skeleton, kp_f, conf_f, state: FitState, opts: FitOptions, world):
    """Step 5 of _solve_frames: the take's path through each frame's depth twins (core.fit.twins),
    the body twin solved from every frame's torso mirrored in depth as a cold start would."""
    body_twin = None
    if opts.depth_flip:
        start = (_DEPTH_FLIP @ state.R @ _DEPTH_FLIP)[:, None], state.t[:, None]
        body_twin = _cold_start(views, skeleton, kp_f, conf_f, *start, replace(opts, depth_flip=False), world)
    return choose_twin_path(views, skeleton, kp_f, conf_f, state, body_twin, opts, world)


def _solve(
    views: Views,
    skeleton: Skeleton,
    kp: np.ndarray,
    conf: np.ndarray,
    starts: tuple[np.ndarray, np.ndarray],
    opts: FitOptions,
    progress: Progress | None,
    world=None,
) -> FitResult:
    """kp (T, V, 15, 2), conf (T, V, 15) already thresholded; ``starts`` (R0 (T, S, 3, 3), t0
    (T, S, 3)); world: (bone directions (T, 14, 3), weights (T, 14)) of the world landmarks, or None."""
    R0, t0 = starts
    T, S = R0.shape[:2]
    fitted = (conf > 0).any(axis=1).sum(axis=1) >= opts.min_joints
    if not fitted.any():
        raise NobodyToFitError(f"no frame has {opts.min_joints} or more confident keypoints: nobody to fit")
    sel = np.flatnonzero(fitted)
    n = len(sel)
    windows = fit_windows(n, opts.window_frames, _window_margin(opts), max(1, opts.keyframe_step))
    twin_step = int(opts.twin_path and len(views.R) == 1)
    tick = _Ticker(progress, len(windows) * (2 + 2 * opts.sweeps + twin_step) + 1)
    theta, rotvec, trans, cost = np.zeros((n, NUM_DOF)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
    twins = np.zeros((n, 1 + len(LIMB_CHAINS)), bool)
    for first, last, keep_first, keep_last in windows:
        rows = sel[first:last]
        state, took = _solve_frames(
            views, skeleton, kp[rows], conf[rows], (R0[rows], t0[rows]), opts, tick,
            None if world is None else tuple(a[rows] for a in world),
        )  # fmt: skip
        keep = slice(keep_first - first, keep_last - first)
        twins[keep_first:keep_last] = took[keep]
        theta[keep_first:keep_last], trans[keep_first:keep_last] = state.theta[keep], state.t[keep]
        rotvec[keep_first:keep_last], cost[keep_first:keep_last] = rotmat_to_rotvec(state.R[keep]), state.cost[keep]
    tick()
    full_theta = np.zeros((T, NUM_DOF))
    full_rv = np.zeros((T, 3))
    full_t = np.zeros((T, 3))
    full_cost = np.full(T, np.nan)
    full_theta[sel], full_rv[sel], full_t[sel], full_cost[sel] = theta, rotvec, trans, cost
    full_twins = np.zeros((T, twins.shape[1]), bool)
    full_twins[sel] = twins
    if not fitted.all():
        from scipy.spatial.transform import Rotation, Slerp

        full_theta = _interpolate_missing(full_theta, fitted)
        full_t = _interpolate_missing(full_t, fitted)
        if opts.momentum_bridge:
            full_rv = bridge_rotations(full_rv, fitted)
        elif n > 1:
            times = np.clip(np.arange(T), sel[0], sel[-1])
            full_rv = Slerp(sel, Rotation.from_rotvec(full_rv[sel]))(times).as_rotvec()
        else:
            full_rv = np.repeat(full_rv[sel], T, axis=0)
    return FitResult(full_theta, full_rv, full_t, full_cost, fitted, full_twins)


def _with_offsets(opts: FitOptions, offsets: np.ndarray | None) -> FitOptions:
    """A copy of ``opts`` that carries the keypoint offsets (15, 3) to evaluate (they are an
    array of the template, not a user option, so they ride on a private attribute)."""
    if offsets is None:
        return opts
    out = copy.copy(opts)
    object.__setattr__(out, "keypoint_offsets", np.asarray(offsets, float))
    return out


def fit_monocular(
    skeleton: Skeleton,
    K: np.ndarray,
    observations: Observations,
    options: FitOptions | None = None,
    progress: Progress | None = None,
    cancel: CancelFn | None = None,
    keypoint_offsets: np.ndarray | None = None,
) -> FitResult:
    """Initial monocular fit to the observations' keypoints (T, 15, 2) px (undistorted) and
    confidence (T, 15), K (3, 3). Result in the camera frame (OpenCV axes). Frames with too few
    keypoints are interpolated. ``cancel`` is checked every LM iteration
    (core.util.progress.CancelledError). ``keypoint_offsets`` (15, 3) m: where the keypoints sit
    relative to the joints at rest, carried by the parent bones (core.model.landmarks
    .keypoint_offsets: the detector's definitions); None: the joints. The observations' world
    joints (T, 15, 3) m (mediapipe's, label flips undone, NaN where nobody), where observed, help
    with ``world_choice`` > 0 to choose between a torso and its depth twin, and with
    ``world_limbs`` > 0 each limb's start on a cold start."""
    keypoints, confidence, world = observations.keypoints, observations.confidence, observations.world
    opts = _with_offsets(options or FitOptions(), keypoint_offsets)
    kp = np.asarray(keypoints, dtype=np.float64)
    conf = np.where(np.asarray(confidence, dtype=np.float64) >= opts.min_confidence, confidence, 0.0)
    _check_shapes(kp, conf)
    R0, t0 = _monocular_starts(skeleton, np.asarray(K, float), kp, conf, opts)
    views = Views(
        np.eye(3)[None],
        np.zeros((1, 3)),
        np.asarray(K, float)[[0, 1], [0, 1]][None],
        np.asarray(K, float)[[0, 1], [2, 2]][None],
    )
    with cancel_checks(cancel):
        targets = None
        if world is not None and (opts.world_choice > 0 or opts.world_limbs > 0):
            from ..model.kinematics import world_targets

            targets = world_targets(np.asarray(world, float), conf)
        return _solve(views, skeleton, kp[:, None], conf[:, None], (R0, t0), opts, progress, targets)


def fit_multiview(
    skeleton: Skeleton,
    cameras: Sequence[Camera],
    keypoints: np.ndarray,
    confidence: np.ndarray,
    options: FitOptions | None = None,
    progress: Progress | None = None,
    cancel: CancelFn | None = None,
) -> FitResult:
    """Multi-view fit in the world frame. keypoints (T, V, 15, 2) px (undistorted) and
    confidence (T, V, 15) for V calibrated cameras (world -> camera R, t); ``cancel`` as in
    fit_monocular."""
    opts = options or FitOptions()
    kp = np.asarray(keypoints, dtype=np.float64)
    conf = np.where(np.asarray(confidence, dtype=np.float64) >= opts.min_confidence, confidence, 0.0)
    if kp.ndim != 4 or kp.shape[1] != len(cameras):
        raise ValueError(f"keypoints must be (T, {len(cameras)}, 15, 2) for {len(cameras)} cameras, got {kp.shape}")
    _check_shapes(kp.reshape(-1, NUM_JOINTS, 2), conf.reshape(-1, NUM_JOINTS))
    pts, nviews = triangulate(cameras, kp, conf, opts.min_confidence)
    good = nviews >= 2
    rest = skeleton.rest_joints - skeleton.rest_joints[0]
    torso = [JOINT_INDEX[n] for n in ("pelvis", "neck", "l_shoulder", "r_shoulder", "l_hip", "r_hip", "spine")]
    w = good[:, torso].astype(float)
    R0 = _kabsch(rest[torso], np.nan_to_num(pts[:, torso]), w)
    centre_src = (w[..., None] * rest[torso]).sum(1) / np.maximum(w.sum(1), 1e-9)[:, None]
    centre_dst = (w[..., None] * np.nan_to_num(pts[:, torso])).sum(1) / np.maximum(w.sum(1), 1e-9)[:, None]
    t0 = centre_dst - np.einsum("tab,tb->ta", R0, centre_src)
    views = Views.from_cameras(cameras)
    single = FitOptions(**{**opts.__dict__, "yaw_starts": 1})
    with cancel_checks(cancel):
        return _solve(views, skeleton, kp, conf, (R0[:, None], t0[:, None]), single, progress)


def _check_shapes(kp: np.ndarray, conf: np.ndarray) -> None:
    if kp.ndim != 3 or kp.shape[1:] != (NUM_JOINTS, 2):
        raise ValueError(f"keypoints must be (T, 15, 2) pixels, got {kp.shape}")
    if conf.shape != kp.shape[:2]:
        raise ValueError(f"confidence must be (T, 15) matching the keypoints, got {conf.shape}")
    if not np.all(np.isfinite(kp[conf > 0])):
        raise ValueError("keypoints with a confidence above zero must be finite")
