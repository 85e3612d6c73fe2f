"""Observations: what detection found and what capture's scoring made of it (label flips undone,
calibrated confidence, contact probabilities), as the fit, HybridNet and the optimization take it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .confidence import calibrated_confidence, confidence_features, mirror_world
from .contacts import contact_probabilities, torso_lengths_px
from .keypoints import fix_label_flips, mirror_landmarks
from .silhouette import Silhouettes


@dataclass
class ScoredDetections:
    """Detections after capture's label-flip fix and confidence: keypoints (T, 15, 2) px, C
    (T, 15), the detector's visibility (T, 15), its world joints (T, 15, 3) m mirrored with the
    keypoints (None without), the mirrored frames (T,) bool, and core.confidence's features
    (T, 15, F) where they were computed (None otherwise), and mediapipe's 33 landmarks (T, 33,
    3) [px, px, visibility] and their world positions (T, 33, 3) m, mirrored likewise (None
    where not given)."""

    keypoints: np.ndarray
    confidence: np.ndarray
    visibility: np.ndarray
    world: np.ndarray | None
    flips: np.ndarray
    features: np.ndarray | None
    landmarks: np.ndarray | None = None
    landmarks_world: np.ndarray | None = None
    contacts: np.ndarray | None = None


def score_detections(
    keypoints: np.ndarray,
    visibility: np.ndarray,
    world: np.ndarray | None = None,
    silhouettes: Silhouettes | None = None,
    fix_flips: bool = True,
    confidence: str = "calibrated",
    features: bool = False,
    landmarks: np.ndarray | None = None,
    landmarks_world: np.ndarray | None = None,
    fps: float | None = None,
) -> ScoredDetections:
    """Capture's steps between detection and the fit, shared by everything that must see what
    capture sees (the rendered training takes, the benchmarks): the label-flip fix on keypoints
    (T, 15, 2), visibility (T, 15) and world joints (T, 15, 3), then the confidence C
    ('calibrated': core/confidence.py, which needs the world joints; 'visibility': the
    detector's score). ``features``: also return the confidence's features. mediapipe's 33
    ``landmarks`` (T, 33, 3) and ``landmarks_world`` (T, 33, 3), where given, are mirrored in
    the same frames; with them and the video's ``fps``, also the feet's contact probabilities
    (T, 4) (core/contacts.py)."""
    if fix_flips:
        keypoints, visibility, flips = fix_label_flips(keypoints, visibility)
    else:
        flips = np.zeros(len(keypoints), bool)
    if world is not None:
        world = mirror_world(world, flips)
    landmarks, landmarks_world = (
        None if a is None else mirror_landmarks(a, flips) for a in (landmarks, landmarks_world)
    )
    f = None
    if confidence == "calibrated" or features:
        f = confidence_features(keypoints, visibility, world, flips, silhouettes)
    conf = (
        calibrated_confidence(keypoints, visibility, world, flips, features=f)
        if confidence == "calibrated"
        else visibility
    )
    contacts = None
    if landmarks is not None and landmarks_world is not None and fps:
        contacts = contact_probabilities(landmarks, landmarks_world, torso_lengths_px(keypoints), fps)
    return ScoredDetections(
        keypoints, conf, visibility, world, flips, f if features else None, landmarks, landmarks_world, contacts
    )
