"""A calibrated per-joint confidence for BlazePose's keypoints: P(the keypoint is right).

mediapipe's ``visibility`` says whether a joint is in the frame, not whether it is hidden or
where it was guessed: on rendered takes ~94 % of occluded joints score >= 0.8. This module turns
what the detection pass returns into a probability that the keypoint lies within
``RIGHT_WITHIN`` torso lengths of the true joint, learnt on renders where the truth is known
(``scripts/models/fit_confidence.py`` fits it and ships ``weights/confidence.json``). The cues, per
joint and frame (``FEATURES``):

* the detector's own score: visibility (as a logit). (Its ``presence`` would be the other
  score, but the legacy ``solutions.pose`` graph leaves it 0 on every landmark.)
* agreement over time: distance from the midpoint of its neighbours in time, and the jump from
  the previous frame;
* agreement with its neighbours: its bone's 2D length against the take's median, against the
  mirror bone, and how close it is to its left/right twin (where mediapipe swaps limbs);
* the world landmarks: how far the 2D keypoint is from the world landmark's in-plane position
  (the two heads of mediapipe disagree where it guesses), its depth behind the hips, and whether
  it lies over the torso while behind it (hidden by the body);
* the segmentation mask: its distance outside the person's mask;
* whether capture's label-flip fix mirrored the frame.

The model is a logistic regression with a per-joint intercept and slopes per body region
(torso, arms, legs), on standardized features: small, inspectable, and stored as JSON.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model.skeleton import JOINT_INDEX, JOINT_NAMES, LEFT_RIGHT_SWAP, NUM_JOINTS, PARENTS
from ..util.paths import WEIGHTS

#: a keypoint is 'right' within this many torso lengths (neck to pelvis, 2D) of the true joint
RIGHT_WITHIN = 0.2
CONFIDENCE_MODEL = WEIGHTS / "confidence.json"

FEATURES = (
    "visibility_logit",
    "temporal_residual",
    "jump",
    "bone_vs_median",
    "bone_vs_mirror",
    "twin_distance",
    "world_in_plane_residual",
    "world_depth_behind_hips",
    "over_torso_and_behind",
    "outside_mask",
    "frame_mirrored",
)
NUM_FEATURES = len(FEATURES)
#: body region of each joint for the region slopes: 0 torso, 1 arms, 2 legs
JOINT_REGION = np.array([0, 0, 0, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2, 2])
_EPS = 1e-3
_P, _N = JOINT_INDEX["pelvis"], JOINT_INDEX["neck"]
_TORSO_QUAD = [JOINT_INDEX[n] for n in ("l_shoulder", "r_shoulder", "r_hip", "l_hip")]
# the bone whose 2D length checks each joint: its own, to its parent; for the derived points
# pelvis, spine and neck the hip width, the torso and the shoulder width
_DERIVED_BONES = {"pelvis": ("l_hip", "r_hip"), "spine": ("pelvis", "neck"), "neck": ("l_shoulder", "r_shoulder")}
_BONE_START = np.array(
    [JOINT_INDEX[_DERIVED_BONES[n][0]] if n in _DERIVED_BONES else j for j, n in enumerate(JOINT_NAMES)]
)
_BONE_END = np.array(
    [JOINT_INDEX[_DERIVED_BONES[n][1]] if n in _DERIVED_BONES else PARENTS[j] for j, n in enumerate(JOINT_NAMES)]
)


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.nan_to_num(p), _EPS, 1 - _EPS)
    return np.log(p / (1 - p))


def _log_ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.log((a + _EPS) / (b + _EPS)))


def torso_length_px(kp: np.ndarray, found: np.ndarray) -> np.ndarray:
    """(T,) the person's 2D torso length (neck to pelvis) px, a running median over 15 frames of
    the frames with a detection (robust to one bent frame); kp (T, 15, 2), found (T,) bool."""
    from scipy.ndimage import median_filter

    raw = np.linalg.norm(kp[:, _N] - kp[:, _P], axis=-1)
    if not found.any():
        return np.ones(len(kp))
    filled = np.interp(np.arange(len(kp)), np.flatnonzero(found), raw[found])
    return np.maximum(median_filter(filled, size=15, mode="nearest"), 1.0)


def _inside_quad(points: np.ndarray, quad: np.ndarray) -> np.ndarray:
    """(T, J) whether points (T, J, 2) lie inside the quadrilateral (T, 4, 2) (either winding)."""
    signs = []
    for i in range(4):
        a, b = quad[:, i, None], quad[:, (i + 1) % 4, None]
        signs.append(np.sign((b[..., 0] - a[..., 0]) * (points[..., 1] - a[..., 1])
                             - (b[..., 1] - a[..., 1]) * (points[..., 0] - a[..., 0])))  # fmt: skip
    s = np.stack(signs)
    return (s >= 0).all(0) | (s <= 0).all(0)


def confidence_features(
    kp: np.ndarray,
    visibility: np.ndarray,
    world: np.ndarray,
    mirrored: np.ndarray,
    silhouettes=None,
) -> np.ndarray:
    """(T, 15, NUM_FEATURES) the cues of ``FEATURES`` for one take's detections: keypoints
    (T, 15, 2) px and visibility (T, 15) after capture's label-flip fix, BlazePose's world
    joints (T, 15, 3) m (NaN where nobody; mirrored like the keypoints), the flip fix's mirrored
    frames (T,) bool, and the detector's masks (core.detect.silhouette.Silhouettes, same image space as
    kp) or None. Frames without a detection get zeros."""
    kp = np.asarray(kp, float)
    T = len(kp)
    vis = np.asarray(visibility, float)
    found = vis.max(axis=1) > 0
    L = torso_length_px(kp, found)[:, None]
    f = np.zeros((T, NUM_JOINTS, NUM_FEATURES))
    f[..., 0] = _logit(vis)
    # over time, between frames with a detection
    prev = np.concatenate([kp[:1], kp[:-1]])
    nxt = np.concatenate([kp[1:], kp[-1:]])
    f[..., 1] = np.log(_EPS + np.linalg.norm(kp - 0.5 * (prev + nxt), axis=-1) / L)
    f[..., 2] = np.log(_EPS + np.linalg.norm(kp - prev, axis=-1) / L)
    # against the neighbours
    bone = np.linalg.norm(kp[:, _BONE_START] - kp[:, _BONE_END], axis=-1)
    median = np.median(bone[found], axis=0) if found.any() else np.ones(NUM_JOINTS)
    f[..., 3] = _log_ratio(bone, median[None])
    f[..., 4] = _log_ratio(bone, bone[:, LEFT_RIGHT_SWAP])
    twin = np.linalg.norm(kp - kp[:, LEFT_RIGHT_SWAP], axis=-1) / L
    f[..., 5] = np.where(np.arange(NUM_JOINTS) != LEFT_RIGHT_SWAP, np.log(_EPS + twin), np.log(_EPS + 1.0))
    # the world landmarks: in-plane agreement (a scale + shift, least squares) and depth
    w = np.asarray(world, float)
    has_world = np.isfinite(w).all(axis=(1, 2)) & found
    if has_world.any():
        wr = w[has_world] - w[has_world, _P : _P + 1]
        k = kp[has_world] - kp[has_world, _P : _P + 1]
        a = wr[..., :2] - wr[..., :2].mean(1, keepdims=True)
        b = k - k.mean(1, keepdims=True)
        scale = (a * b).sum((1, 2)) / np.maximum((a * a).sum((1, 2)), 1e-9)
        residual = np.linalg.norm(a * scale[:, None, None] - b, axis=-1) / L[has_world]
        f[has_world, :, 6] = np.log(_EPS + residual)
        behind = wr[..., 2]  # mediapipe: z grows away from the camera, 0 at the hips' midpoint
        f[has_world, :, 7] = behind
        torso_z = wr[:, _TORSO_QUAD, 2].mean(1, keepdims=True)
        over = _inside_quad(kp[has_world], kp[has_world][:, _TORSO_QUAD])
        f[has_world, :, 8] = over * np.maximum(behind - torso_z, 0.0)
    else:
        f[..., 6] = np.log(_EPS + 1.0)
    if silhouettes is not None:
        d = silhouettes.distance_at(kp) / silhouettes.scale
        f[..., 9] = np.where(np.isfinite(d), np.log1p(np.nan_to_num(d) / L / 0.05), 0.0)
    f[..., 10] = np.asarray(mirrored, float)[:, None]
    f[~found] = 0.0
    return f


@dataclass
class ConfidenceModel:
    """Logistic regression on standardized FEATURES: intercept (15,) per joint, slopes (3,
    NUM_FEATURES) per body region (JOINT_REGION); ``mean``/``std`` (NUM_FEATURES,)."""

    intercept: np.ndarray
    slopes: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    meta: dict

    def logits(self, features: np.ndarray) -> np.ndarray:
        """(..., 15) logit of P(right) for features (..., 15, NUM_FEATURES)."""
        z = (features - self.mean) / self.std
        return self.intercept + np.einsum("...jf,jf->...j", z, self.slopes[JOINT_REGION])

    def predict(self, features: np.ndarray, found: np.ndarray | None = None) -> np.ndarray:
        """(..., 15) P(right) in [0, 1]; 0 where ``found`` (..., 15) is False."""
        p = 1.0 / (1.0 + np.exp(-self.logits(features)))
        return p if found is None else np.where(found, p, 0.0)

    def to_json(self) -> dict:
        return {
            "features": list(FEATURES),
            "intercept": self.intercept.tolist(),
            "slopes": self.slopes.tolist(),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "meta": self.meta,
        }

    def save(self, path: str | Path) -> None:
        from ..util.files import atomic_write_text

        atomic_write_text(path, json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path = CONFIDENCE_MODEL) -> ConfidenceModel:
        data = json.loads(Path(path).read_text())
        if tuple(data["features"]) != FEATURES:
            raise ValueError(
                f"{path}: confidence model for features {data['features']}, this version computes {FEATURES}"
            )
        return cls(
            np.array(data["intercept"]), np.array(data["slopes"]), np.array(data["mean"]), np.array(data["std"]),
            data.get("meta", {}),
        )  # fmt: skip


def fit_confidence_model(features: np.ndarray, right: np.ndarray, l2: float = 1e-3, meta: dict | None = None):
    """Fit ConfidenceModel by penalized maximum likelihood (scipy L-BFGS). features (N, 15,
    NUM_FEATURES), right (N, 15) bool; rows of frames without a detection should be left out."""
    from scipy.optimize import minimize

    x = features.reshape(-1, NUM_FEATURES)
    mean, std = x.mean(0), np.maximum(x.std(0), 1e-6)
    z = (features - mean) / std
    y = np.asarray(right, float)
    region = np.eye(3)[JOINT_REGION]  # (15, 3)
    n = y.size

    def unpack(theta):
        return theta[:NUM_JOINTS], theta[NUM_JOINTS:].reshape(3, NUM_FEATURES)

    def loss(theta):
        b, s = unpack(theta)
        logit = b + np.einsum("njf,jf->nj", z, s[JOINT_REGION])
        p = 1.0 / (1.0 + np.exp(-logit))
        nll = (np.logaddexp(0, logit) - y * logit).sum() / n
        r = (p - y) / n
        grad_b = r.sum(0)
        grad_s = np.einsum("nj,njf,jr->rf", r, z, region)
        return nll + l2 * (s**2).sum(), np.concatenate([grad_b, (grad_s + 2 * l2 * s).ravel()])

    theta0 = np.zeros(NUM_JOINTS + 3 * NUM_FEATURES)
    result = minimize(loss, theta0, jac=True, method="L-BFGS-B", options={"maxiter": 500})
    b, s = unpack(result.x)
    return ConfidenceModel(b, s, mean, std, dict(meta or {}, loss=float(result.fun), samples=int(n)))


_MODEL: ConfidenceModel | None = None


def shipped_model() -> ConfidenceModel:
    """The shipped model (weights/confidence.json), loaded once."""
    global _MODEL
    if _MODEL is None:
        _MODEL = ConfidenceModel.load(CONFIDENCE_MODEL)
    return _MODEL


def calibrated_confidence(
    kp, visibility, world, mirrored, silhouettes=None, model: ConfidenceModel | None = None, features=None
) -> np.ndarray:
    """(T, 15) P(keypoint within RIGHT_WITHIN torso lengths of the joint) for one take's mediapipe
    detections (arguments as confidence_features, whose result ``features`` may be passed in
    where it is already computed); 0 where the detector found nothing."""
    model = model or shipped_model()
    if features is None:
        features = confidence_features(kp, visibility, world, mirrored, silhouettes)
    return model.predict(features, np.asarray(visibility) > 0)
