"""Observations: what detection found in a take and what capture's scoring made of it (label flips
undone, calibrated confidence, contact probabilities), one object from detection to the initial
fit, HybridNet and the robust optimization."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from ..model.landmarks import LANDMARK_LEGS_SWAP, LANDMARK_UPPER_SWAP
from ..model.skeleton import LEGS_SWAP, UPPER_SWAP, swap_halves, swap_sides
from .confidence import calibrated_confidence, confidence_features
from .contacts import contact_probabilities, torso_lengths_px
from .keypoints import fix_label_flips
from .silhouette import Silhouettes

#: the two hands' order swapped (core/detect/fingers.py: left, right)
HANDS_SWAP = np.array([1, 0])


@dataclass
class Observations:
    """What the solving stages see of T frames. Per frame:

    * ``keypoints`` (T, 15, 2) px and ``confidence`` (T, 15): capture's C (core/detect/confidence.py's
      calibrated P(right), or the detector's score);
    * ``visibility`` (T, 15): the detector's own score (HybridNet weights trained on it take it);
    * ``world`` (T, 15, 3) m: BlazePose's metric, hip-centred joints (NaN where nobody);
    * ``landmarks`` (T, 33, 3) [x px, y px, visibility] and ``landmarks_world`` (T, 33, 3) m:
      all of BlazePose's landmarks;
    * ``silhouettes``: the person's masks, always in the video's own (distorted) pixels;
    * ``contacts`` (T, 4): heel and toe contact probabilities, left then right (core/detect/contacts.py);
    * ``hands``: ((T, 2, 21, 3) m, (T, 2, 21, 2) px), the left and right hand's landmarks;
    * ``frame_times`` (T,) s: each frame's timestamp in the video (NaN: none);
    * ``flips`` (T,) bool: the frames whose left/right labels the flip fix swapped;
    * ``features`` (T, 15, F): the confidence model's inputs, where asked for.

    For the whole take: ``fps``, its frame rate; ``image_up`` (4,): the scene's vertical
    vanishing direction (unit, camera frame, undistorted) and its sigma in radians
    (core/optimize/gravity.image_lines_cue), where the background had straight vertical lines.
    ``distortion``: the lens distortion between the silhouettes' pixels and the keypoints' (set by
    ``undistorted``; None where they share one pixel space). Anything not observed is None."""

    keypoints: np.ndarray
    confidence: np.ndarray
    visibility: np.ndarray | None = None
    world: np.ndarray | None = None
    landmarks: np.ndarray | None = None
    landmarks_world: np.ndarray | None = None
    silhouettes: Silhouettes | None = None
    contacts: np.ndarray | None = None
    hands: tuple[np.ndarray, np.ndarray] | None = None
    frame_times: np.ndarray | None = None
    flips: np.ndarray | None = None
    features: np.ndarray | None = None
    distortion: np.ndarray | None = None
    fps: float | None = None
    image_up: np.ndarray | None = None
    pins: tuple[np.ndarray, np.ndarray] | None = None

    #: fields that are the whole take's, not per frame
    _WHOLE_TAKE = ("distortion", "fps", "image_up")

    def __len__(self) -> int:
        return len(self.keypoints)

    def undistorted(self, camera) -> Observations:
        """The keypoints and landmarks in ``camera``'s undistorted pixels (the solving stages'
        pinhole K); the silhouettes stay as detected, with ``distortion`` saying how to move them.
        Without distortion, the same arrays (no stage writes into them)."""
        if not camera.has_distortion:
            return self
        landmarks = None
        if self.landmarks is not None:
            landmarks = np.array(self.landmarks, dtype=np.float64, copy=True)
            landmarks[..., :2] = camera.undistort_pixels(landmarks[..., :2])
        return replace(
            self, keypoints=camera.undistort_pixels(self.keypoints), landmarks=landmarks, distortion=camera.dist
        )

    def frames(self, rows: slice) -> Observations:
        """These observations over the frames ``rows`` only (views of the arrays)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None or f.name in self._WHOLE_TAKE:
                out[f.name] = value
            elif f.name == "silhouettes":
                out[f.name] = value.subset(rows)
            elif f.name in ("hands", "pins"):
                out[f.name] = tuple(a[rows] for a in value)
            else:
                out[f.name] = value[rows]
        return Observations(**out)


def score_detections(
    found,
    fps: float | None = None,
    fix_flips: bool = True,
    confidence: str = "calibrated",
    features: bool = False,
) -> Observations:
    """Capture's steps between detection and the fit, shared by everything that must see what
    capture sees (the rendered training takes, the benchmarks). ``found``: what the detection
    pass returned (core.detect.detection.Detections: keypoints (T, 15, 2), the detector's scores (T, 15),
    and where it had them its world joints, masks, 33 landmarks, hands and frame times). The
    label-flip fix swaps every per-frame side at once; then the confidence C ('calibrated':
    core/detect/confidence.py, which needs the world joints; 'visibility': the detector's score), with
    its ``features`` kept where asked; with the landmarks and the video's ``fps``, the feet's
    contact probabilities (T, 4) (core/detect/contacts.py)."""
    keypoints, visibility = found.keypoints, found.confidence
    if fix_flips:
        keypoints, visibility, halves = fix_label_flips(keypoints, visibility)
    else:
        halves = np.zeros((len(keypoints), 2), bool)
    flips = halves.any(1)
    world = None if found.world is None else swap_halves(found.world, halves, UPPER_SWAP, LEGS_SWAP)
    landmarks, landmarks_world = (
        None if a is None else swap_halves(a, halves, LANDMARK_UPPER_SWAP, LANDMARK_LEGS_SWAP)
        for a in (found.landmarks, found.landmarks_world)
    )
    hands = None
    if getattr(found, "hands_world", None) is not None:  # the hands go with the upper body
        hands = tuple(swap_sides(a, halves[:, 0], HANDS_SWAP) for a in (found.hands_world, found.hands_pixels))
    f = None
    if confidence == "calibrated" or features:
        f = confidence_features(keypoints, visibility, world, flips, found.silhouettes)
    conf = (
        calibrated_confidence(keypoints, visibility, world, flips, features=f)
        if confidence == "calibrated"
        else visibility
    )
    contacts = None
    if landmarks is not None and landmarks_world is not None and fps:
        contacts = contact_probabilities(landmarks, landmarks_world, torso_lengths_px(keypoints), fps)
    return Observations(
        keypoints, conf, visibility, world, landmarks, landmarks_world, found.silhouettes, contacts, hands,
        getattr(found, "times", None), flips, f if features else None, fps=float(fps) if fps else None,
    )  # fmt: skip
