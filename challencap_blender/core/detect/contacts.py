"""Feet on the ground: per-frame contact probabilities of the heels and toes, the ground plane,
and the template's foot points the optimization's contact term holds still and on that plane.

Foot points, in the order of ``contacts`` (T, 4) everywhere: left heel, left toe, right heel,
right toe - mediapipe's heel and foot-index landmarks, and on the template the back and the
front of each sole (``template_foot_points``), carried rigidly by the ankle joint.

The contact probability is a logistic regression (``weights/contacts.json``, fitted by
scripts/models/fit_contacts.py on rendered training takes) on cues of the detector's landmarks
(CONTACT_FEATURES): their 2D speed (instantaneous and over 0.2 s) and 3D speed (per second, so
frame rates do not matter), their height over the frame's lowest foot point, over the lowest
one in a WINDOW_SECONDS window and over the other foot (image), their height over the lowest
and their depth below the hips (world landmarks), their visibility, whether the point is the
lowest, and whether it is a toe. Probabilities are smoothed over ``SMOOTH_SECONDS`` so a
contact's edges are soft.

The ground plane is (4,) [n, d] in the camera frame: n the unit up direction, n·X + d the
height of X over the ground (metres). ``ground_from_ankles`` fits it (fit_ground_plane) to the
ankles where their heels are in contact, robustly, leaning towards the body's mean up
direction only where the contacts leave it undetermined (a line of footprints), so a tilted
camera is fine, and lowers it by the ankles' rest height.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model.landmarks import FOOT_LANDMARKS, NUM_LANDMARKS
from ..model.skeleton import JOINT_INDEX, PARENTS
from ..util.paths import WEIGHTS

FOOT_POINT_NAMES = ("l_heel", "l_toe", "r_heel", "r_toe")
#: the joint carrying each foot point
FOOT_JOINTS = np.array([JOINT_INDEX[n] for n in ("l_ankle", "l_ankle", "r_ankle", "r_ankle")])
#: the heels' columns of contacts (T, 4)
HEELS = np.array([0, 2])
#: an ankle's rest height over its sole where no template says (anny's default body: ~0.08 m)
DEFAULT_ANKLE_HEIGHT = 0.08
CONTACT_MODEL = WEIGHTS / "contacts.json"
CONTACT_FEATURES = (
    "visibility",
    "log speed 2d",
    "log speed 2d, 0.2 s",
    "log speed 3d",
    "height 2d",
    "height 2d over the window's lowest",
    "height 2d over the other foot",
    "height 3d",
    "depth below the hips 3d",
    "lowest",
    "toe",
)
#: the window (seconds, centred) of the windowed cues
WINDOW_SECONDS = 1.0
SMOOTH_SECONDS = 0.1
#: what a true contact is, for training and benchmarks: a foot point this close to the floor...
CONTACT_HEIGHT = 0.05  # metres
#: ...and this slow (the synthetic takes' own feet skate: their joint-angle perturbation moves a
#: planted foot at ~0.2-0.4 m/s)
CONTACT_SPEED = 0.5  # metres per second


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


def torso_lengths_px(keypoints: np.ndarray) -> np.ndarray:
    """(T,) the detected neck-pelvis distance of keypoints (T, 15, 2), px (the take's median
    where no torso was found, 100 px without any)."""
    d = np.linalg.norm(keypoints[:, JOINT_INDEX["neck"]] - keypoints[:, JOINT_INDEX["pelvis"]], axis=-1)
    ok = np.isfinite(d) & (d > 1)
    return np.where(ok, d, np.median(d[ok]) if ok.any() else 100.0)


def _edge_padded(x: np.ndarray, k: int) -> np.ndarray:
    """x (T, ...) with its first and last frames repeated ``k`` times before and after."""
    return np.pad(x, [(k, k)] + [(0, 0)] * (x.ndim - 1), mode="edge")


def _speed(x: np.ndarray, fps: float) -> np.ndarray:
    """Central-difference speed (T, ...) per second of positions (T, ..., D) (one-sided at the ends)."""
    if len(x) < 2:
        return np.zeros(x.shape[:-1])
    v = np.gradient(x, axis=0) * fps
    return np.linalg.norm(v, axis=-1)


def true_contacts(ankles: np.ndarray, ground: np.ndarray, ankle_height: np.ndarray, fps: float) -> np.ndarray:
    """(T, 2) bool, left and right foot: the ankle (ankles (T, 2, 3)) within CONTACT_HEIGHT of
    its rest height ``ankle_height`` (2,) over ``ground`` (4,) and slower than CONTACT_SPEED -
    the definition the classifier is trained and scored against. By the ankle, not the heel
    and toe points: the synthetic takes' ankle angles are not articulated (a leaf joint), so
    their heel and toe points tilt with the shin while the ankle stays right."""
    height = ankles @ ground[:3] + ground[3] - np.asarray(ankle_height)
    return (height < CONTACT_HEIGHT) & (_speed(ankles, fps) < CONTACT_SPEED)


def contact_features(
    landmarks: np.ndarray, landmarks_world: np.ndarray, torso_px: np.ndarray | float, fps: float
) -> np.ndarray:
    """(T, 4, F) the classifier's cues (CONTACT_FEATURES) from mediapipe's landmarks (T, 33, 3)
    [x px, y px, visibility] and world landmarks (T, 33, 3) m (NaN where nobody; label flips
    undone), with the person's torso length in pixels (T,) or a scalar, at ``fps``."""
    landmarks = np.asarray(landmarks, float)
    if landmarks.ndim != 3 or landmarks.shape[1:] != (NUM_LANDMARKS, 3):
        raise ValueError(f"landmarks must be (T, 33, 3), got {landmarks.shape}")
    T = len(landmarks)
    uv = np.nan_to_num(landmarks[:, FOOT_LANDMARKS, :2])
    vis = np.nan_to_num(landmarks[:, FOOT_LANDMARKS, 2])
    world = np.asarray(landmarks_world, float)[:, FOOT_LANDMARKS]
    seen = np.isfinite(world).all(-1)
    world = np.nan_to_num(world)
    torso = np.broadcast_to(np.maximum(np.asarray(torso_px, float), 1.0), (T,))[:, None]
    speed2d = _speed(uv, fps) / torso  # torso lengths per second
    k = max(1, int(round(0.1 * fps)))  # over 0.2 s: less of the detector's jitter
    padded = _edge_padded(uv, k)
    speed2d_slow = np.linalg.norm(padded[2 * k :] - padded[: -2 * k], axis=-1) * fps / (2 * k) / torso
    speed3d = _speed(world, fps)  # m/s, relative to the hips
    v = uv[..., 1]  # image y points down
    lowest_now = v.max(1, keepdims=True)
    half = max(1, int(round(WINDOW_SECONDS * fps / 2)))
    window = np.lib.stride_tricks.sliding_window_view(_edge_padded(lowest_now[:, 0], half), 2 * half + 1)
    lowest_window = window.max(-1)[:, None]
    other = v[:, [2, 3, 0, 1]]  # the same point of the other foot
    height3d = np.where(seen, world[..., 1].max(1, keepdims=True) - world[..., 1], 0.0)  # mediapipe's y too
    below = np.where(seen, world[..., 1], 0.0)  # world landmarks are hip-centred, y down
    legs = float(np.percentile(below[seen.all(1)], 95)) if seen.all(1).any() else 1.0
    toe = np.broadcast_to(np.array([0.0, 1.0, 0.0, 1.0]), (T, 4))
    return np.stack(
        [
            vis,
            np.log(speed2d + 0.02),
            np.log(speed2d_slow + 0.02),
            np.log(speed3d + 0.02),
            (lowest_now - v) / torso,
            (lowest_window - v) / torso,
            (other - v) / torso,
            height3d,
            below / max(legs, 0.3),
            (v == lowest_now).astype(float),
            toe,
        ],
        axis=-1,
    )


@dataclass
class ContactModel:
    """Logistic regression on contact_features: standardization (mean, scale) (F,), weights
    (F,), bias."""

    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    bias: float

    def logit(self, features: np.ndarray) -> np.ndarray:
        return ((features - self.mean) / self.scale) @ self.weights + self.bias

    def to_dict(self) -> dict:
        return {
            "features": list(CONTACT_FEATURES),
            "mean": self.mean.tolist(),
            "scale": self.scale.tolist(),
            "weights": self.weights.tolist(),
            "bias": self.bias,
            "smooth_seconds": SMOOTH_SECONDS,
        }

    @classmethod
    def from_dict(cls, d: dict) -> ContactModel:
        if list(d["features"]) != list(CONTACT_FEATURES):
            raise ValueError(f"contact model features {d['features']} are not this version's {CONTACT_FEATURES}")
        return cls(np.array(d["mean"]), np.array(d["scale"]), np.array(d["weights"]), float(d["bias"]))


def load_contact_model(path: str | Path = CONTACT_MODEL) -> ContactModel:
    """The shipped contact classifier (scripts/models/fit_contacts.py writes it)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no contact model; run scripts/models/fit_contacts.py")
    return ContactModel.from_dict(json.loads(path.read_text()))


def fit_contact_model(features: np.ndarray, labels: np.ndarray, l2: float = 1e-3) -> ContactModel:
    """Fit the logistic regression on features (N, F) and labels (N,) bool (scipy L-BFGS,
    ``l2`` on the standardized weights)."""
    from scipy.optimize import minimize

    x = np.asarray(features, float)
    y = np.asarray(labels, float)
    mean, scale = x.mean(0), np.maximum(x.std(0), 1e-6)
    z = (x - mean) / scale

    def loss(p):
        s = z @ p[:-1] + p[-1]
        prob = 1.0 / (1.0 + np.exp(-s))
        nll = np.mean(np.logaddexp(0.0, s) - y * s) + l2 * (p[:-1] @ p[:-1])
        g = np.concatenate([z.T @ (prob - y) / len(y) + 2 * l2 * p[:-1], [np.mean(prob - y)]])
        return nll, g

    res = minimize(loss, np.zeros(z.shape[1] + 1), jac=True, method="L-BFGS-B")
    return ContactModel(mean, scale, res.x[:-1], float(res.x[-1]))


def smooth_over_time(values: np.ndarray, fps: float, seconds: float = SMOOTH_SECONDS) -> np.ndarray:
    """A centred moving average (T, ...) over ``seconds`` (at least one frame each side)."""
    half = max(1, int(round(seconds * fps / 2)))
    c = np.cumsum(np.concatenate([np.zeros_like(values[:1]), _edge_padded(values, half)]), axis=0)
    return (c[2 * half + 1 :] - c[: -2 * half - 1]) / (2 * half + 1)


def contact_probabilities(
    landmarks: np.ndarray,
    landmarks_world: np.ndarray,
    torso_px: np.ndarray | float,
    fps: float,
    model: ContactModel | None = None,
) -> np.ndarray:
    """(T, 4) P(contact) of the heels and toes (see the module docstring); 0 where nobody was
    detected. Arguments as contact_features."""
    model = model or load_contact_model()
    f = contact_features(landmarks, landmarks_world, torso_px, fps)
    logit = smooth_over_time(model.logit(f), fps)
    p = 1.0 / (1.0 + np.exp(-logit))
    found = np.asarray(landmarks)[:, FOOT_LANDMARKS, 2].max(1) > 0
    return np.where(found[:, None], p, 0.0)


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
