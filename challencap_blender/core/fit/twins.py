"""Depth twins chosen over the whole take, not frame by frame.

One camera sees a pose and its depth twins (core.model.depth_twins) almost alike, so a per-frame
fit may hop between them. Here each frame keeps its hypotheses - the fitted body and its body
twin (mirrored in depth, limbs re-solved), then (``twin_limbs``) on the chosen body each limb as
fitted or on one of its three twins (LIMB_TWINS: the bend turned, the limb mirrored, both) - and
one path through them over the take is chosen by dynamic programming (core.util.viterbi).

A frame's cost of a hypothesis is the initial fit's own energy (the keypoints weighted by their
calibrated confidence, the pose prior) after the joint limits (a twin that needs a joint past
its limit is clipped there and polished, so it pays in 2D what it cannot reach), plus the world
landmarks' disagreement as one weighted vote (FitOptions.twin_world). Going from one frame's
hypothesis to the next's costs ``twin_velocity`` x the squared motion of the joints relative to
the pelvis (m²), and over three frames ``twin_acceleration`` x their squared acceleration
(core.util.viterbi.viterbi_second_order), both capped at ``twin_jump``²: a twin switch is a jump
of tens of centimetres, real motion a few, and a limb passing through the image plane keeps its
speed where one bouncing off it (its twin) turns back.
"""

from __future__ import annotations

import numpy as np

from ..model.depth_twins import LIMB_CHAINS, LIMB_TWINS, mirror_limb
from ..model.kinematics import fk_with_axes
from ..model.skeleton import DOF_JOINT, PARENTS, Skeleton, minimal_rotations, rotmat_to_quat
from ..util.viterbi import viterbi, viterbi_second_order
from .options import FitOptions
from .solver import FitState, Views, levenberg_marquardt, world_disagreement


def _world_vote(state: FitState, world, weight: float) -> np.ndarray:
    """(B,) ``weight`` x the world landmarks' disagreement with the state's bone directions."""
    if world is None or weight <= 0:
        return np.zeros(len(state.cost))
    return weight * world_disagreement(state, world)


def _relative(points: np.ndarray) -> np.ndarray:
    """Points (T, N, 3) relative to their first (the pelvis, or a limb's upper joint)."""
    return points - points[:, :1]


def _path(hypotheses: list[np.ndarray], unary: np.ndarray, opts: FitOptions) -> np.ndarray:
    """The cheapest path (T,) through K hypotheses, points (T, N, 3) each, with unary costs (T, K):
    charged ``twin_velocity`` x the points' mean squared motion between frames and
    ``twin_acceleration`` x their mean squared acceleration (m², relative to the first point),
    each truncated at ``twin_jump``² (a jump every hypothesis makes must not buy a wrong twin
    for many frames). The acceleration is what tells a limb passing through the image plane
    (its twins meet there) from one bouncing off it."""
    rel = np.stack([_relative(h) for h in hypotheses])  # (K, T, N, 3)
    K, T = rel.shape[:2]
    cap = opts.twin_jump**2
    mean_sq = lambda d: np.minimum((d**2).sum(-1).mean(-1), cap)  # noqa: E731
    velocity = rel[None, :, 1:] - rel[:, None, :-1]  # [i, j, t]: from i at t to j at t+1
    pairwise = opts.twin_velocity * np.moveaxis(mean_sq(velocity), 2, 0)  # (T-1, K, K)
    if T < 3 or opts.twin_acceleration <= 0:
        return viterbi(unary, pairwise)
    accel = rel[None, None, :, 2:] - 2 * rel[None, :, None, 1:-1] + rel[:, None, None, :-2]  # [i, j, k, t]
    triple = opts.twin_acceleration * np.moveaxis(mean_sq(accel), 3, 0)  # (T-2, K, K, K)
    return viterbi_second_order(unary, pairwise, triple)


def _frames(first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal frames (B, 3, 3) (columns: ``first``, the part of ``second`` across it, their
    cross product) of vectors (B, 3), and whether ``second`` is far enough from parallel (B,)."""
    a = first / np.maximum(np.linalg.norm(first, axis=-1, keepdims=True), 1e-12)
    b = second - (second * a).sum(-1, keepdims=True) * a
    size = np.linalg.norm(b, axis=-1)
    b = b / np.maximum(size, 1e-12)[:, None]
    return np.stack([a, b, np.cross(a, b)], axis=-1), size > 1e-3 * np.linalg.norm(second, axis=-1)


def turn_limb_to_twin(skeleton: Skeleton, state: FitState, limb: str, kind: str) -> np.ndarray:
    """Joint angles (B, 30) of ``state`` with ``limb`` on its depth twin of ``kind``
    (core.model.depth_twins.mirror_limb): the upper joint's global rotation turned by the
    rotation taking the limb's two bones onto the twin's (which exists, as a twin keeps the bend
    angle), then clipped to the joint limits."""
    upper, middle, end = LIMB_CHAINS[limb]
    pivots, _, glob = fk_with_axes(skeleton, state.R, state.t, state.theta, rotations=True)
    target = mirror_limb(pivots, limb, kind)
    bones = lambda p: (p[:, middle] - p[:, upper], p[:, end] - p[:, middle])  # noqa: E731
    old, old_bent = _frames(*bones(pivots))
    new, new_bent = _frames(*bones(target))
    turn = new @ np.swapaxes(old, 1, 2)
    straight = ~(old_bent & new_bent)  # a straight limb: only its direction matters
    unit = lambda v: v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)  # noqa: E731
    turn[straight] = minimal_rotations(unit(bones(pivots)[0][straight]), unit(bones(target)[0][straight]))
    local = np.array(skeleton.local_rotations(state.theta))
    local[:, 0] = state.R
    local[:, upper] = np.swapaxes(glob[:, PARENTS[upper]], 1, 2) @ turn @ glob[:, upper]
    theta_all, _ = skeleton.quats_to_angles(rotmat_to_quat(local))
    theta = state.theta.copy()
    dofs = upper == DOF_JOINT
    theta[:, dofs] = theta_all[:, dofs]
    return np.clip(theta, skeleton.lower, skeleton.upper)


def choose_twin_path(
    views: Views,
    skeleton: Skeleton,
    kp: np.ndarray,
    conf: np.ndarray,
    fitted: FitState,
    body_twin: FitState | None,
    opts: FitOptions,
    world=None,
) -> tuple[FitState, np.ndarray]:
    """The take's path through its depth twins. ``fitted`` (n frames) is the per-frame fit and
    ``body_twin`` its body twin (or None), both against kp (n, 1, 15, 2) px and conf (n, 1, 15);
    world: the world landmarks' (bone directions (n, 14, 3), weights (n, 14)) or None. Returns
    the chosen poses (a FitState of n rows) and which twin each frame took (n, 5) bool: the
    body, then each limb of core.model.depth_twins.LIMB_CHAINS."""
    n = len(fitted.cost)
    chosen = np.zeros((n, 1 + len(LIMB_CHAINS)), bool)
    if n < 2:
        return fitted, chosen
    state = fitted.subset(np.arange(n))
    if body_twin is not None:
        unary = np.stack([s.cost + _world_vote(s, world, opts.twin_world) for s in (fitted, body_twin)], axis=1)
        path = _path([fitted.pivots, body_twin.pivots], unary, opts)
        chosen[:, 0] = path == 1
        state.take(chosen[:, 0], body_twin)
    for k, (limb, joints) in enumerate(LIMB_CHAINS.items() if opts.twin_limbs else ()):
        hypotheses = [state]
        dofs = np.isin(DOF_JOINT, joints)
        for kind in LIMB_TWINS:  # each twin polished on its own limb's angles: the rest stays as it was
            start = (state.R, state.t, turn_limb_to_twin(skeleton, state, limb, kind))
            hypotheses.append(levenberg_marquardt(views, skeleton, start, kp, conf, opts, opts.iterations, free=dofs))
        unary = np.stack([s.cost + _world_vote(s, world, opts.twin_world) for s in hypotheses], axis=1)
        path = _path([s.pivots[:, list(joints)] for s in hypotheses], unary, opts)
        chosen[:, 1 + k] = path > 0
        for h in range(1, len(hypotheses)):
            state.take(path == h, hypotheses[h])
    if chosen.any():
        rows = np.flatnonzero(chosen.any(1))
        polished = levenberg_marquardt(
            views, skeleton, (state.R[rows], state.t[rows], state.theta[rows]), kp[rows], conf[rows], opts,
            opts.sweep_iterations,
        )  # fmt: skip
        state.put(rows, polished)
    return state, chosen
