"""Feet on the ground, as detection sees them: per-frame contact probabilities of the heels and
toes (the ground plane and the template's foot points are the optimization's: optimize/ground.py).

Foot points, in the order of ``contacts`` (T, 4) everywhere: left heel, left toe, right heel,
right toe - BlazePose's heel and foot-index landmarks, and on the template the back and the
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
from ..model.skeleton import JOINT_INDEX
from ..util.paths import WEIGHTS

FOOT_POINT_NAMES = ("l_heel", "l_toe", "r_heel", "r_toe")
#: the joint carrying each foot point
FOOT_JOINTS = np.array([JOINT_INDEX[n] for n in ("l_ankle", "l_ankle", "r_ankle", "r_ankle")])
#: the heels' columns of contacts (T, 4)
HEELS = np.array([0, 2])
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
    """(T, 4, F) the classifier's cues (CONTACT_FEATURES) from BlazePose's landmarks (T, 33, 3)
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
    """Fit the logistic regression on features (N, F) and labels (N,) bool (util.logistic:
    scipy L-BFGS, ``l2`` on the standardized weights)."""
    from ..util.logistic import fit_logistic

    return ContactModel(*fit_logistic(features, labels, l2))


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
