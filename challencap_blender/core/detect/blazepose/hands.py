"""mediapipe's legacy hand landmarker (``solutions.hands`` with one hand, model complexity 1:
hand_landmark_tracking_cpu.pbtxt of v0.10.21) on our runtime: the palm detector runs only
when no hand is tracked; the next frame's ROI comes from the landmarks (no smoothing, as in
that graph); tracking drops when the hand flag falls under ``min_tracking_confidence``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import graph
from .models import hand_networks, run_network

PALM_SIZE = 192
HAND_SIZE = 224
NUM_HAND = 21
#: the landmarks HandLandmarksToRectCalculator sizes the next ROI from (wrist, thumb, and the
#: base two joints of each finger) and, among those, the wrist and the three finger bases
#: (index, middle, ring) its rotation points along
PARTIAL = (0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18)
_WRIST, _INDEX, _MIDDLE, _RING = 0, 4, 6, 8


@dataclass
class HandResult:
    """One frame's hand: ``landmarks`` (21, 3) normalized image x, y, z; ``world`` (21, 3) m
    (hand-centred, camera-aligned axes); ``score`` the hand flag in [0, 1]."""

    landmarks: np.ndarray
    world: np.ndarray
    score: float


def palm_rect(box: np.ndarray, keypoints: np.ndarray, image_size: tuple[int, int]) -> graph.Rect:
    """A palm detection (normalized box (4,), keypoints (7, 2)) -> the hand landmark ROI
    (DetectionsToRects on the box, turned wrist -> middle finger base up, then shifted half
    its height towards the fingers, squared and scaled 2.6)."""
    w, h = image_size
    (x0, y0), (x1, y1) = keypoints[0] * [w, h], keypoints[2] * [w, h]
    rotation = graph.normalize_radians(math.pi / 2 - math.atan2(-(y1 - y0), x1 - x0))
    rect = graph.Rect((box[0] + box[2]) / 2, (box[1] + box[3]) / 2, box[2] - box[0], box[3] - box[1], rotation)
    return graph.scale_rect(rect, image_size, 2.6, shift_y=-0.5)


def landmarks_rect(landmarks: np.ndarray, image_size: tuple[int, int]) -> graph.Rect:
    """The next frame's ROI from this frame's (21, 2+) normalized landmarks
    (HandLandmarksToRectCalculator on the partial landmarks, then shift -0.1, square, 2.0)."""
    w, h = image_size
    p = landmarks[list(PARTIAL), :2].astype(np.float64)
    x0, y0 = p[_WRIST] * [w, h]
    mid = ((p[_INDEX] + p[_RING]) / 2 + p[_MIDDLE]) / 2 * [w, h]
    rotation = graph.normalize_radians(math.pi / 2 - math.atan2(-(mid[1] - y0), mid[0] - x0))
    centre = (p.max(0) + p.min(0)) / 2
    c, s = math.cos(-rotation), math.sin(-rotation)
    local = (p - centre) * [w, h]
    proj = np.stack([local[:, 0] * c - local[:, 1] * s, local[:, 0] * s + local[:, 1] * c], -1)
    pc = (proj.max(0) + proj.min(0)) / 2
    cr, sr = math.cos(rotation), math.sin(rotation)
    cx = pc[0] * cr - pc[1] * sr + w * centre[0]
    cy = pc[0] * sr + pc[1] * cr + h * centre[1]
    size = proj.max(0) - proj.min(0)
    rect = graph.Rect(cx / w, cy / h, size[0] / w, size[1] / h, rotation)
    return graph.scale_rect(rect, image_size, 2.0, shift_y=-0.1)


class BlazeHand:
    """One tracked hand in video mode; ``process(frame)`` -> HandResult or None."""

    def __init__(self, min_detection_confidence: float = 0.5, min_tracking_confidence: float = 0.5, device=None):
        self.palm, self.landmarker, self.device = hand_networks(device)
        self.anchors = graph.ssd_anchors(PALM_SIZE, strides=(8, 16, 16, 16))
        self.min_detection, self.min_tracking = min_detection_confidence, min_tracking_confidence
        self.roi: graph.Rect | None = None

    def close(self) -> None:
        """Nothing to release (kept for the mediapipe solution's interface)."""

    def detect_rois(self, frames: list[np.ndarray]) -> list[graph.Rect | None]:
        """The palm detector on whole frames (one batch) -> each frame's best palm's hand ROI, or None."""
        if not frames:
            return []
        tensors, paddings = [], []
        for frame in frames:
            rect, padding = graph.letterbox(frame.shape[1::-1])
            tensors.append(graph.crop(frame, rect, PALM_SIZE, (0.0, 1.0), zero_border=True))
            paddings.append(padding)
        rois = []
        for frame, padding, boxes, scores in zip(frames, paddings, *run_network(self.palm, tensors, self.device),
                                                 strict=True):  # fmt: skip
            box, kp, score = graph.decode_detections(boxes, scores, self.anchors, self.min_detection, PALM_SIZE)
            box, kp, score = graph.weighted_nms(box, kp, score)
            if not len(score):
                rois.append(None)
                continue
            corners = graph.remove_letterbox(box[0].reshape(2, 2), padding).ravel()
            rois.append(palm_rect(corners, graph.remove_letterbox(kp[0], padding), frame.shape[1::-1]))
        return rois

    def process(self, frame: np.ndarray) -> HandResult | None:
        """One RGB frame (H, W, 3) uint8 -> the tracked hand, or None."""
        return process_hands([self], [frame])[0]

    def _landmarks(self, frame: np.ndarray, out: list[np.ndarray]) -> HandResult | None:
        """One crop's network outputs (landmarks, flag, handedness, world) -> the hand, and the
        next frame's ROI."""
        raw, flag, _handedness, world = out
        if float(flag.ravel()[0]) < self.min_tracking:
            self.roi = None
            return None
        rect = self.roi
        points = raw.reshape(NUM_HAND, 3).astype(np.float64) / HAND_SIZE
        points[:, 2] /= 0.4  # TensorsToLandmarks normalize_z
        image = graph.project_landmarks(points, rect)
        world = graph.rotate_world(world.reshape(NUM_HAND, 3).astype(np.float64), rect.rotation)
        self.roi = landmarks_rect(image, frame.shape[1::-1])
        return HandResult(image, world, float(flag.ravel()[0]))


def process_hands(trackers: list[BlazeHand], frames: list[np.ndarray]) -> list[HandResult | None]:
    """Tracker i on frame i, all at once: the palm detector once on the frames of the trackers
    that hold no hand, the landmark network once on every crop (the trackers share networks:
    the first one's run them)."""
    if not trackers:
        return []
    first = trackers[0]
    need = [i for i, t in enumerate(trackers) if t.roi is None]
    for i, roi in zip(need, first.detect_rois([frames[i] for i in need]), strict=True):
        trackers[i].roi = roi
    live = [i for i, t in enumerate(trackers) if t.roi is not None]
    results: list[HandResult | None] = [None] * len(trackers)
    if not live:
        return results
    crops = []
    for i in live:
        padded = graph.pad_roi(trackers[i].roi, frames[i].shape[1::-1])[0]
        crops.append(graph.crop(frames[i], padded, HAND_SIZE, (0.0, 1.0), zero_border=False))
    outputs = run_network(first.landmarker, crops, first.device)
    for k, i in enumerate(live):
        results[i] = trackers[i]._landmarks(frames[i], [o[k] for o in outputs])
    return results
