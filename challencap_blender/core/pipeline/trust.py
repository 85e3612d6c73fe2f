"""How far to trust each frame of a capture: a score in [0, 1], the probability that the frame's
joints are within DOUBT_MM of the truth (root-aligned), from what the capture itself knows.

The cues (TRUST_FEATURES, per frame): how well the final motion reprojects onto the keypoints
(in torso lengths, confidence-weighted), the keypoints' calibrated confidence and how many
are confident, frames the fit could not fit or the subject was hidden, the label-flip fix's
relabelled frames and identity switches nearby, the body's depth twin chosen, foot-contact
changes and flight edges nearby, the joints' acceleration, and how far the initial fit and
HybridNet lie from the final motion (the stages' disagreement). A logistic regression on them
(weights/trust.json) was fitted on rendered training takes with known truth
(scripts/models/fit_trust.py); ``doubtful_stretches`` groups the frames under DOUBTFUL."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.motion import Motion
from ..model.camera import project_points
from ..model.skeleton import JOINT_INDEX, Skeleton
from ..util.paths import WEIGHTS

TRUST_MODEL = WEIGHTS / "trust.json"
#: a frame is wrong where its joints are further than this from the truth on average (mm)
DOUBT_MM = 150.0
#: trust under this marks a frame doubtful
DOUBTFUL = 0.5
#: frames either side of an event (identity switch, contact change, flight edge) it is felt on (s)
NEAR_SECONDS = 0.2
TRUST_FEATURES = (
    "log reprojection (torso lengths)",
    "confidence",
    "confident joints",
    "not fitted",
    "relabelled near",
    "identity switch near",
    "body depth twin",
    "contact changes near",
    "flight edge near",
    "log acceleration (m/s^2)",
    "log initial-fit disagreement (m)",
    "log HybridNet disagreement (m)",
)


def _near(events: np.ndarray, half: int) -> np.ndarray:
    """(T,) float: how many ``events`` (T,) bool lie within ``half`` frames of each frame."""
    c = np.concatenate([[0.0], np.cumsum(events.astype(float))])
    idx = np.arange(len(events))
    return c[np.minimum(idx + half + 1, len(events))] - c[np.maximum(idx - half, 0)]


def _disagreement(skeleton: Skeleton, quats: np.ndarray, root_t: np.ndarray, joints: np.ndarray) -> np.ndarray:
    other = skeleton.joints_from_quats(quats, root_t)
    rel = lambda x: x - x[:, :1]  # noqa: E731
    return np.linalg.norm(rel(other) - rel(joints), axis=-1).mean(1)


def trust_features(motion: Motion) -> np.ndarray:
    """The cues (T, len(TRUST_FEATURES)) of a capture's frames, from its motion.npz's Motion."""
    T, extras = len(motion), motion.extras
    half = max(1, int(round(NEAR_SECONDS * motion.fps)))
    joints = motion.joints3d()
    kp, conf = np.asarray(motion.keypoints2d, float), np.asarray(motion.keypoints_conf, float)
    proj = project_points(joints, motion.K, motion.dist if len(motion.dist) else None)
    neck, pelvis = JOINT_INDEX["neck"], JOINT_INDEX["pelvis"]
    torso = np.linalg.norm(proj[:, neck] - proj[:, pelvis], axis=-1)
    torso = max(float(np.median(torso)), 1.0)
    w = np.clip(conf, 0, 1)
    residual = (w * np.linalg.norm(proj - kp, axis=-1)).sum(1) / np.maximum(w.sum(1), 1e-6) / torso
    residual = np.where(w.sum(1) > 1e-6, residual, 1.0)
    fitted = np.asarray(extras.get("fitted", np.ones(T, bool)), bool)
    hidden = np.asarray(extras.get("subject_hidden", np.zeros(T, bool)), bool)
    flips = np.asarray(extras.get("label_flips", np.zeros(T, bool)), bool)
    frames = np.asarray(motion.frame_indices)
    switches = np.isin(frames, np.asarray(extras.get("identity_switches", []), int))
    twins = np.asarray(extras.get("depth_twins", np.zeros((T, 1), bool)), bool).reshape(T, -1)[:, 0]
    contacts = np.asarray(extras.get("contacts", np.zeros((T, 1))), float).reshape(T, -1) > 0.5
    changes = np.r_[False, (contacts[1:] != contacts[:-1]).any(1)] if T > 1 else np.zeros(T, bool)
    edges = np.zeros(T, bool)
    for a, b in np.asarray(extras.get("flight_phases", np.zeros((0, 2))), int).reshape(-1, 2):
        edges[np.clip([a, b], 0, T - 1)] = True
    accel = np.zeros(T)
    if T > 2:
        a = np.linalg.norm(joints[2:] - 2 * joints[1:-1] + joints[:-2], axis=-1).mean(1) * motion.fps**2
        accel = np.r_[a[0], a, a[-1]]
    skeleton = motion.skeleton
    init = hybrid = np.zeros(T)
    if "quats_init" in extras:
        init = _disagreement(skeleton, extras["quats_init"], extras["root_t_init"], joints)
        if "quats_hybrid" in extras:
            hybrid = _disagreement(skeleton, extras["quats_hybrid"], extras["root_t_init"], joints)
    return np.stack([
        np.log1p(residual), conf.mean(1), (conf > 0.5).mean(1), (~fitted | hidden).astype(float),
        _near(flips, half), _near(switches, half), twins.astype(float), _near(changes, half), _near(edges, half),
        np.log1p(accel), np.log1p(init), np.log1p(hybrid),
    ], axis=1)  # fmt: skip


@dataclass
class TrustModel:
    """The logistic regression of a frame being wrong (over DOUBT_MM) on its TRUST_FEATURES:
    standardization (mean, scale) (F,), weights (F,), bias; with the scores it was fitted to."""

    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    bias: float

    def trust(self, features: np.ndarray) -> np.ndarray:
        """(T,) in [0, 1]: the probability each frame is right."""
        logit = ((features - self.mean) / self.scale) @ self.weights + self.bias
        return 1.0 / (1.0 + np.exp(np.clip(logit, -50, 50)))

    def to_dict(self) -> dict:
        return {"features": list(TRUST_FEATURES), "doubt_mm": DOUBT_MM, "mean": self.mean.tolist(),
                "scale": self.scale.tolist(), "weights": self.weights.tolist(), "bias": self.bias}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict) -> TrustModel:
        if list(d["features"]) != list(TRUST_FEATURES):
            raise ValueError(f"trust model features {d['features']} are not this version's {TRUST_FEATURES}")
        return cls(np.array(d["mean"]), np.array(d["scale"]), np.array(d["weights"]), float(d["bias"]))


def fit_trust_model(features: np.ndarray, wrong: np.ndarray, l2: float = 1e-2) -> TrustModel:
    """The TrustModel of features (N, F) and whether each frame was wrong (N,) bool."""
    from ..util.logistic import fit_logistic

    return TrustModel(*fit_logistic(features, wrong, l2))


def load_trust_model(path: str | Path = TRUST_MODEL) -> TrustModel:
    """The shipped trust model (scripts/models/fit_trust.py writes it)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no trust model; run scripts/models/fit_trust.py")
    return TrustModel.from_dict(json.loads(path.read_text()))


def frame_trust(motion: Motion, model: TrustModel | None = None) -> np.ndarray:
    """Each frame's trust (T,) in [0, 1] (the shipped model unless ``model``)."""
    return (model or load_trust_model()).trust(trust_features(motion))


def doubtful_stretches(trust: np.ndarray, threshold: float = DOUBTFUL, gap: int = 2) -> list[tuple[int, int, int]]:
    """The runs of frames under ``threshold`` (gaps of up to ``gap`` trusted frames joined), as
    (first, last, worst) positions."""
    low = np.flatnonzero(np.asarray(trust) < threshold)
    if not len(low):
        return []
    cuts = np.flatnonzero(np.diff(low) > gap + 1)
    runs = np.split(low, cuts + 1)
    return [(int(r[0]), int(r[-1]), int(r[np.argmin(np.asarray(trust)[r])])) for r in runs]


def capture_report(motion: Motion) -> dict:
    """A capture's summary for the panel and the command line: its doubtful stretches (first,
    last, worst video frame) and seconds, identity switches, flight phases and support levels."""
    trust = np.asarray(motion.extras["trust"], float) if "trust" in motion.extras else frame_trust(motion)
    frames = np.asarray(motion.frame_indices)
    stretches = doubtful_stretches(trust)
    return {
        "frames": len(motion),
        "doubtful_seconds": round(float((trust < DOUBTFUL).sum() / motion.fps), 2),
        "doubtful_stretches": [[int(frames[a]), int(frames[b]), int(frames[w])] for a, b, w in stretches],
        "identity_switches": int(len(np.asarray(motion.extras.get("identity_switches", [])))),
        "flight_phases": int(len(np.asarray(motion.extras.get("flight_phases", np.zeros((0, 2)))).reshape(-1, 2))),
        "support_levels": int(len(np.asarray(motion.extras.get("support_levels", np.zeros((0, 2)))).reshape(-1, 2))),
    }


def report_line(report: dict) -> str:
    """capture_report in one line of text."""
    stretches = report["doubtful_stretches"]
    where = ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b, _ in stretches[:6]) + (
        " ..." if len(stretches) > 6 else ""
    )
    doubt = (
        f"{report['doubtful_seconds']:g} s doubtful in {len(stretches)} stretches (frames {where})"
        if stretches
        else "no doubtful frames"
    )
    return (f"{doubt}; {report['identity_switches']} identity switches, {report['flight_phases']} flight phases, "
            f"{report['support_levels']} support levels")  # fmt: skip
