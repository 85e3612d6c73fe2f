"""Fingers (``--hands``): the BlazePose hand landmarker (mediapipe's legacy ``solutions.hands``
graph on our runtime, core/detect/blazepose/hands.py) on the tracked person's hands, and each
finger's curl.

The pose landmarker already knows where the subject's hands are (its wrist, pinky, index and
thumb landmarks). Each hand is cropped from the frame around those, square and upright, and
the hand landmarker (palm detector and Full landmark model, pinned files shipped with the
package: offline) runs on the crop, one tracker per hand, so a bystander's hand or the
subject's other hand is not taken for it (a result whose wrist is far from the pose's wrist is
dropped). It returns 21 landmarks per hand (HAND_LANDMARKS' order), in pixels and in metres.

Curls are bends between the finger's bones, from the metric landmarks: for each finger
(FINGERS) the angle at each of its three joints from the bone before to the bone after it,
about the finger's flexion axis (across its metacarpal and the palm's direction; sideways
spread does not count): the thumb at CMC, MCP and IP (the bake leaves the CMC's turn as the
rig has it), the other fingers at MCP, PIP and DIP; radians, 0 for a straight finger, + towards
the palm. They are smoothed over time and gaps are bridged (``finalize_curls``); a
hand never seen stays straight. The bake turns each finger bone of the target rig about the
axis across its palm by the curl less the rig's own rest bend (rigging/retarget.py).
"""

from __future__ import annotations

import numpy as np

from ..model.landmarks import MEDIAPIPE_LANDMARK_NAMES

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")
#: BlazePose's hand landmarks: 0 the wrist, then four per finger from the palm out
HAND_LANDMARKS: tuple[str, ...] = ("wrist",) + tuple(
    f"{finger}_{k}"
    for finger in FINGERS
    for k in (("cmc", "mcp", "ip", "tip") if finger == "thumb" else ("mcp", "pip", "dip", "tip"))
)
NUM_HAND_LANDMARKS = len(HAND_LANDMARKS)  # 21
#: per finger, the landmark chain whose consecutive bones meet at its three curl joints
FINGER_CHAINS = np.array([[0, 1 + 4 * f, 2 + 4 * f, 3 + 4 * f, 4 + 4 * f] for f in range(5)])
SIDES = ("l", "r")
#: which of each finger's three curl joints the bake drives: not the thumb's CMC, whose turn
#: is no bend across the palm
DRIVEN_CURLS = {f: (f != "thumb", True, True) for f in FINGERS}
#: a curl's range (radians): fingers do not bend backwards much, nor past ~110 degrees a joint
CURL_LIMITS = (-0.2, 1.9)
_POSE = {n: i for i, n in enumerate(MEDIAPIPE_LANDMARK_NAMES)}


def hand_box(pose_landmarks: np.ndarray, side: str, image_size: tuple[int, int]) -> np.ndarray | None:
    """The square crop (4,) [x0, y0, x1, y1] px around the ``side`` ('l'/'r') hand of one
    frame's pose landmarks (33, 3) [x px, y px, visibility]: centred on the hand's landmarks,
    4 x the wrist-to-knuckles distance across (at least 48 px), inside the image; None where
    the pose does not see that hand."""
    names = [f"{side}_wrist", f"{side}_pinky", f"{side}_index", f"{side}_thumb"]
    pts = pose_landmarks[[_POSE[n] for n in names]]
    if not np.isfinite(pts[:, :2]).all() or pts[0, 2] < 0.1:
        return None
    wrist, knuckles = pts[0, :2], pts[1:3, :2].mean(0)
    centre = wrist + 0.9 * (knuckles - wrist)  # the pose's knuckles sit short of the fingertips
    half = max(2.0 * np.linalg.norm(knuckles - wrist), 24.0)
    w, h = image_size
    x0, y0 = np.clip(centre - half, 0, [w, h])
    x1, y1 = np.clip(centre + half, 0, [w, h])
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    return np.array([x0, y0, x1, y1])


class HandDetector:
    """The hand landmarker on the tracked person's two hands (module docstring)."""

    CROP_SIDE = 224  # px the crop is resized to (the landmark model's own input size)

    def __init__(self, min_confidence: float = 0.5, device: str | None = None):
        from .blazepose.hands import BlazeHand

        self._hands = {side: BlazeHand(min_confidence, min_confidence, device=device) for side in SIDES}

    def close(self) -> None:
        for hands in self._hands.values():
            hands.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def detect(self, frame_rgb: np.ndarray, pose_landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One RGB frame (H, W, 3) uint8 and its pose landmarks (33, 3) -> the hands' landmarks
        (2, 21, 3) m (hand-centred, camera-aligned axes; NaN where not found) and (2, 21, 2) px."""
        import cv2

        from .blazepose.hands import process_hands

        h, w = frame_rgb.shape[:2]
        world = np.full((2, NUM_HAND_LANDMARKS, 3), np.nan)
        pixels = np.full((2, NUM_HAND_LANDMARKS, 2), np.nan)
        sides, boxes, crops = [], [], []
        for s, side in enumerate(SIDES):
            box = hand_box(pose_landmarks, side, (w, h))
            if box is None:
                continue
            x0, y0, x1, y1 = box.astype(int)
            crops.append(cv2.resize(np.ascontiguousarray(frame_rgb[y0:y1, x0:x1]), (self.CROP_SIDE, self.CROP_SIDE)))
            sides.append((s, side))
            boxes.append((x0, y0, x1, y1))
        found = process_hands([self._hands[side] for _, side in sides], crops)  # both hands in one batch
        for (s, side), (x0, y0, x1, y1), result in zip(sides, boxes, found, strict=True):
            if result is None:
                continue
            px = result.landmarks[:, :2] * [x1 - x0, y1 - y0] + [x0, y0]
            wrist = pose_landmarks[_POSE[f"{side}_wrist"], :2]
            if np.linalg.norm(px[0] - wrist) > 0.35 * (x1 - x0):  # another hand in the crop
                continue
            pixels[s] = px
            world[s] = result.world
        return world, pixels


def palm_direction(index_base: np.ndarray, pinky_base: np.ndarray, side: str) -> np.ndarray:
    """(..., 3) unit: the way a ``side`` ('l'/'r') palm faces, from the index's and the pinky's
    first joints (..., 3) relative to the wrist: for a left hand index x pinky is the back of the
    hand, for a right hand the palm (any right-handed frame: BlazePose's camera axes, Blender's)."""
    n = np.cross(index_base, pinky_base)
    n = -n if side == "l" else n
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def flexion_axes(chains: np.ndarray, palm: np.ndarray) -> np.ndarray:
    """(..., 5, 3) each finger's flexion axis: turning about it by + bends the finger towards
    the palm. chains (..., 5, 5, 3): per finger the wrist and its four points from the palm out
    (FINGER_CHAINS' order); palm (..., 3). The axis is across the finger's metacarpal (wrist to
    its base; the thumb: its CMC to MCP bone) and the palm's direction, so it does not move as
    the finger curls."""
    metacarpal = chains[..., :, 2, :] - chains[..., :, 1, :]
    fingers = chains[..., 1:, 1, :] - chains[..., 1:, 0, :]
    metacarpal = np.concatenate([metacarpal[..., :1, :], fingers], axis=-2)
    axis = np.cross(metacarpal, palm[..., None, :])
    return axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)


def signed_bends(chains: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(..., 5, 3) radians: at each finger's three joints the angle from the bone before to the
    bone after, about the finger's flexion axis (..., 5, 3), in the plane across it (+ towards
    the palm; the finger's sideways spread does not count)."""
    bones = np.diff(chains, axis=-2)  # (..., 5, 4, 3)
    a = axes[..., None, :]
    bones = bones - a * np.sum(bones * a, axis=-1, keepdims=True)
    before, after = bones[..., :-1, :], bones[..., 1:, :]
    sin = np.sum(a * np.cross(before, after), axis=-1)
    return np.arctan2(sin, np.sum(before * after, axis=-1))


def finger_curls(hand_world: np.ndarray) -> np.ndarray:
    """Curls (..., 2, 5, 3) radians of both hands' landmarks (..., 2, 21, 3) m (left, right):
    per finger (FINGERS) the signed bend at each of its three joints about its flexion axis
    (NaN where the hand was not found)."""
    hands = np.asarray(hand_world, float)
    out = []
    for s, side in enumerate(SIDES):
        h = hands[..., s, :, :]
        chains = h[..., FINGER_CHAINS, :]  # (..., 5, 5, 3)
        palm = palm_direction(h[..., 5, :] - h[..., 0, :], h[..., 17, :] - h[..., 0, :], side)
        out.append(signed_bends(chains, flexion_axes(chains, palm)))
    return np.stack(out, axis=-3)


def finalize_curls(curls: np.ndarray, fps: float, min_cutoff: float = 2.0) -> np.ndarray:
    """Curls (T, 2, 5, 3) with NaN gaps -> the bake's curls: gaps bridged linearly between the
    frames that saw the hand (held at the ends), a hand never seen straight (0), One-Euro
    smoothed at ``min_cutoff`` Hz, inside CURL_LIMITS."""
    from ..model.filters import one_euro

    c = np.array(curls, dtype=np.float64, copy=True)
    T = len(c)
    flat = c.reshape(T, -1)
    frames = np.arange(T)
    for k in range(flat.shape[1]):
        seen = np.isfinite(flat[:, k])
        flat[:, k] = np.interp(frames, frames[seen], flat[seen, k]) if seen.any() else 0.0
    if T > 1:
        flat = one_euro(flat, fps, min_cutoff=min_cutoff, beta=0.5)
    return np.clip(flat.reshape(c.shape), *CURL_LIMITS)
