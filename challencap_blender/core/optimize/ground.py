"""The ground under the performer and the feet on it: the template's heel and toe points, the
ankles' rest heights, the ground plane fitted to the ankles in contact, and the feet turned flat
on it (the optimization's finish)."""

from __future__ import annotations

import numpy as np

from ..detect.contacts import FOOT_JOINTS, HEELS
from ..model.skeleton import JOINT_INDEX, PARENTS

#: an ankle's rest height over its sole where no template says (anny's default body: ~0.08 m)
DEFAULT_ANKLE_HEIGHT = 0.08


def template_foot_points(template) -> np.ndarray:
    """(4, 3) rest positions (body frame, metres) of the heel and toe points of a template: of
    the vertices skinned mostly to each ankle and within 2 cm of that sole's lowest point, the
    backmost (heel) and the frontmost (toe)."""
    v, w = template.vertices, template.weights
    out = np.empty((4, 3))
    for side, ankle in enumerate(("l_ankle", "r_ankle")):
        foot = v[w[:, JOINT_INDEX[ankle]] > 0.5]
        if len(foot) < 3:
            raise ValueError(f"template {template.name!r}: no foot vertices skinned to its {ankle}")
        sole = foot[foot[:, 1] <= foot[:, 1].min() + 0.02]
        out[2 * side] = sole[np.argmin(sole[:, 2])]
        out[2 * side + 1] = sole[np.argmax(sole[:, 2])]
    return out


def ankle_heights(template) -> np.ndarray:
    """(2,) metres: each ankle's rest height over its heel point (DEFAULT_ANKLE_HEIGHT without a template)."""
    if template is None:
        return np.full(2, DEFAULT_ANKLE_HEIGHT)
    points = template_foot_points(template)
    return template.joints[FOOT_JOINTS[HEELS], 1] - points[HEELS, 1]


def ground_from_ankles(
    ankles: np.ndarray, heel_contacts: np.ndarray, ankle_height: np.ndarray, up_hint: np.ndarray
) -> np.ndarray:
    """The ground plane (4,) from ankle positions (T, 2, 3) weighted by the heels' contact
    probabilities (T, 2): fit_ground_plane through the ankles, lowered by their rest height
    over the soles ``ankle_height`` (2,)."""
    plane = fit_ground_plane(ankles, heel_contacts, up_hint)
    w = np.asarray(heel_contacts, float).sum(0)
    h = float((w * ankle_height).sum() / w.sum()) if w.sum() > 1e-6 else float(np.mean(ankle_height))
    return plane + np.array([0.0, 0.0, 0.0, h])


def foot_offsets(template) -> np.ndarray:
    """(4, 3) each of the template's foot points relative to its ankle in the rest pose (body frame, metres)."""
    return template_foot_points(template) - template.joints[FOOT_JOINTS]


def foot_positions(positions: np.ndarray, rotations: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Posed foot points (T, 4, 3) from joint positions (T, 15, 3), global joint rotations
    (T, 15, 3, 3) and foot_offsets (4, 3)."""
    return positions[:, FOOT_JOINTS] + np.einsum("tkab,kb->tka", rotations[:, FOOT_JOINTS], offsets)


def motion_foot_positions(skeleton, quats: np.ndarray, root_t: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Foot points (T, 4, 3) of a motion: quats (T, 15, 4) wxyz, root_t (T, 3) m."""
    from ..model.skeleton import quat_to_rotmat

    pos, glob = skeleton.forward(quat_to_rotmat(np.asarray(quats, float)), np.asarray(root_t, float))
    return foot_positions(pos, glob, offsets)


def fit_ground_plane(
    points: np.ndarray, weights: np.ndarray, up_hint: np.ndarray, iterations: int = 5, scale: float = 0.03
) -> np.ndarray:
    """The ground plane (4,) [n, d] (module docstring) through foot points (T, 4, 3) weighted by
    their contact probabilities (T, 4): a weighted total-least-squares plane, re-weighted
    (Cauchy, ``scale`` m) against points off it, with n kept on ``up_hint``'s side. A weak pull
    (1 cm² per unit of weight) towards ``up_hint`` (3,) fixes the directions the contacts leave
    free; with no weight at all the plane is ``up_hint`` through the lowest foot point."""
    X = np.asarray(points, float).reshape(-1, 3)
    w = np.nan_to_num(np.asarray(weights, float).reshape(-1))
    ok = np.isfinite(X).all(1)
    X, w = X[ok], w[ok]
    up = np.asarray(up_hint, float)
    up = up / max(np.linalg.norm(up), 1e-12)
    if w.sum() < 1e-6:
        return np.concatenate([up, [-float(np.min(X @ up))]]) if len(X) else np.concatenate([up, [0.0]])
    robust = np.ones_like(w)
    n, d = up, 0.0
    for _ in range(iterations):
        ww = w * robust
        centre = (ww[:, None] * X).sum(0) / ww.sum()
        A = X - centre
        scatter = (ww[:, None] * A).T @ A / ww.sum() + 1e-4 * (np.eye(3) - np.outer(up, up))
        n = np.linalg.eigh(scatter)[1][:, 0]
        n = n if n @ up >= 0 else -n
        d = -float(n @ centre)
        robust = 1.0 / (1.0 + ((X @ n + d) / scale) ** 2)
    return np.concatenate([n, [d]])


def body_up(joints: np.ndarray) -> np.ndarray:
    """The mean unit torso direction (pelvis -> neck) of joints (T, 15, 3): the up hint."""
    torso = joints[:, JOINT_INDEX["neck"]] - joints[:, JOINT_INDEX["pelvis"]]
    up = np.mean(torso / np.maximum(np.linalg.norm(torso, axis=-1, keepdims=True), 1e-9), axis=0)
    return up / max(np.linalg.norm(up), 1e-12)


def flatten_feet(
    skeleton, quats: np.ndarray, root_t: np.ndarray, contacts: np.ndarray, ground: np.ndarray
) -> np.ndarray:
    """quats (T, 15, 4) wxyz with each ankle turned (within its joint limits) so that its sole
    lies flat on ``ground`` (4,) where the foot is in contact, blended by the lower of its heel
    and toe probabilities (contacts (T, 4)) so the edges are soft. The ankle angles are leaves
    no keypoint observes, so the fitted motion's joints do not move; only the feet stop
    digging into the floor or hovering over it on their heels. root_t (T, 3) m."""
    from ..util.frames import in_frame_chunks

    return in_frame_chunks(
        lambda q, t, c: _flatten_feet(skeleton, q, t, c, ground),
        np.asarray(quats, float), np.asarray(root_t, float), np.asarray(contacts, float),
    )  # fmt: skip


def _flatten_feet(skeleton, quats, root_t, contacts, ground) -> np.ndarray:
    """flatten_feet on one chunk of frames."""
    from ..model.skeleton import JOINT_DOF_START, quat_to_rotmat, rotmat_to_quat

    quats = np.array(quats, dtype=np.float64, copy=True)
    n = np.asarray(ground[:3], float) / np.linalg.norm(ground[:3])
    theta, _ = skeleton.quats_to_angles(quats)
    _, glob = skeleton.forward(quat_to_rotmat(quats), np.asarray(root_t, float))
    up = np.array([0.0, 1.0, 0.0])  # the rest sole's normal: the body frame's up
    for side, ankle in enumerate(("l_ankle", "r_ankle")):
        j = JOINT_INDEX[ankle]
        weight = np.clip(np.minimum(contacts[:, 2 * side], contacts[:, 2 * side + 1]), 0.0, 1.0)
        if not (weight > 1e-3).any():
            continue
        dofs = JOINT_DOF_START[j] + np.arange(2)
        lo, hi = skeleton.lower[dofs], skeleton.upper[dofs]
        parent = glob[:, PARENTS[j]]  # (T, 3, 3): the shank's global rotation

        def sole_normal(angles, dofs=dofs, parent=parent, j=j):
            th = np.zeros((len(angles), theta.shape[1]))
            th[:, dofs] = angles
            return parent @ skeleton.local_rotations(th)[:, j] @ up

        angles = np.clip(theta[:, dofs], lo, hi)
        for _ in range(10):  # Gauss-Newton on |normal - n|², numeric Jacobian, projected on the limits
            r = sole_normal(angles) - n
            J = np.stack([(sole_normal(angles + 1e-5 * e) - n - r) / 1e-5 for e in np.eye(2)], axis=-1)
            H = J.transpose(0, 2, 1) @ J + 1e-6 * np.eye(2)
            step = np.linalg.solve(H, (J.transpose(0, 2, 1) @ r[..., None]))[..., 0]
            angles = np.clip(angles - step, lo, hi)
        blended = theta[:, dofs] + weight[:, None] * (angles - theta[:, dofs])
        th = np.zeros_like(theta)
        th[:, dofs] = blended
        quats[:, j] = rotmat_to_quat(skeleton.local_rotations(th)[:, j])
    return quats


#: metres a foot point in contact may sit under its level before lift_onto_levels raises the body
SINK_ALLOWANCE = 0.005


def lift_onto_levels(
    skeleton, quats: np.ndarray, root_t: np.ndarray, offsets: np.ndarray, contacts: np.ndarray, levels, ground
) -> np.ndarray:
    """root_t (T, 3) m raised along up on the frames where a foot point in contact (contacts
    (T, 4) >= support.CONTACT_THRESHOLD) sinks more than SINK_ALLOWANCE under its level
    (``levels``: support.SupportLevels, or None for the one plane ``ground`` (4,)), by the
    deepest such sink, eased in and out over a few frames so the body does not pop: the soft
    contact term leaves a landing's feet in the floor where the 2D pulls them down. quats
    (T, 15, 4) wxyz; offsets: foot_offsets (4, 3). A body over its levels is left as it was."""
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d

    from .support import CONTACT_THRESHOLD

    root_t = np.asarray(root_t, float)
    points = motion_foot_positions(skeleton, quats, root_t, offsets)  # (T, 4, 3)
    if levels is not None:
        up, floor = levels.up, levels.offsets(points)
        height = points @ up
    else:
        up, floor = np.asarray(ground[:3], float), 0.0
        height = points @ up + float(ground[3])
    touching = np.nan_to_num(np.asarray(contacts, float)) >= CONTACT_THRESHOLD
    sink = np.where(touching, floor - height - SINK_ALLOWANCE, 0.0).max(axis=1).clip(min=0.0)  # (T,)
    if not (sink > 0).any():
        return root_t
    lift = np.maximum(gaussian_filter1d(maximum_filter1d(sink, 5), 1.0), sink)
    return root_t + lift[:, None] * up
