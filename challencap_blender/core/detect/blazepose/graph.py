"""mediapipe's legacy pose graph, the geometry half, in numpy (pose_detection_cpu.pbtxt,
pose_detection_to_roi.pbtxt, pose_landmark_by_roi_cpu.pbtxt, pose_landmarks_to_roi.pbtxt and
the calculators they name): the letterboxed crop, SSD anchors, box and keypoint decoding,
weighted NMS, the rotated ROI from two alignment points, landmark decoding with heatmap
refinement, and the projections back into the image. A ``Rect`` is mediapipe's NormalizedRect:
centre, size (fractions of the image) and rotation (radians)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

DETECTOR_SIZE = 224
LANDMARK_SIZE = 256
NUM_POSE_LANDMARKS = 39  # 33 body + 2 auxiliary (alignment) + 4 unused
ROI_SCALE = 1.25  # RectTransformationCalculator scale_x/scale_y, square_long
MIN_SUPPRESSION_IOU = 0.3
#: the refinement window: mediapipe 0.10.21's .pbtxt says 7, but its wheel behaves as the proto
#: default, 9 (measured: 9 reproduces its landmarks to 0.02 px, 7 only to 3 px)
HEATMAP_KERNEL = 9
MIN_CONFIDENCE_TO_REFINE = 0.5


@dataclass(frozen=True)
class Rect:
    """A rotated rectangle in normalized image coordinates (mediapipe's NormalizedRect)."""

    x_center: float
    y_center: float
    width: float
    height: float
    rotation: float = 0.0


def normalize_radians(angle: float) -> float:
    """angle in radians -> [-pi, pi) (mediapipe's NormalizeRadians)."""
    return angle - 2 * math.pi * math.floor((angle + math.pi) / (2 * math.pi))


def ssd_anchors(input_size: int = DETECTOR_SIZE, strides=(8, 16, 32, 32, 32)) -> np.ndarray:
    """(A, 2) anchor centres (x, y), normalized (SsdAnchorsCalculator with fixed_anchor_size,
    aspect ratio 1 and its interpolated second anchor per layer: 2254 for the pose detector).
    With fixed_anchor_size every anchor is 1 x 1, so its min/max scales do not matter."""
    centres, layer = [], 0
    while layer < len(strides):
        last = layer
        while last < len(strides) and strides[last] == strides[layer]:
            last += 1
        per_cell = 2 * (last - layer)
        side = math.ceil(input_size / strides[layer])
        ys, xs = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
        cells = np.stack([(xs + 0.5) / side, (ys + 0.5) / side], -1).reshape(-1, 1, 2)
        centres.append(np.repeat(cells, per_cell, axis=1).reshape(-1, 2))
        layer = last
    return np.concatenate(centres).astype(np.float32)


def letterbox(image_size: tuple[int, int]) -> tuple[Rect, np.ndarray]:
    """The whole image as a square ROI (PadRoi of keep_aspect_ratio) and its letterbox padding
    [left, top, right, bottom] as fractions of the tensor."""
    return pad_roi(Rect(0.5, 0.5, 1.0, 1.0), image_size)


def pad_roi(rect: Rect, image_size: tuple[int, int]) -> tuple[Rect, np.ndarray]:
    """Grow a ROI to a square tensor's aspect ratio (every BlazePose tensor is square):
    (padded rect, [l, t, r, b] padding)."""
    w, h = image_size
    rw, rh = rect.width * w, rect.height * h
    roi_aspect = rh / rw
    pad_h = pad_v = 0.0
    if roi_aspect < 1.0:
        new_w, new_h = rw, rw
        pad_v = (1.0 - roi_aspect) / 2.0
    else:
        new_w, new_h = rh, rh
        pad_h = (1.0 - 1.0 / roi_aspect) / 2.0
    padded = Rect(rect.x_center, rect.y_center, new_w / w, new_h / h, rect.rotation)
    return padded, np.array([pad_h, pad_v, pad_h, pad_v])


def crop_matrix(rect: Rect, image_size: tuple[int, int], tensor_size: int) -> np.ndarray:
    """(3, 3) the perspective map from image px to tensor px that ImageToTensor warps with
    (OpenCV's boxPoints of the rotated rect onto the tensor's corners)."""
    w, h = image_size
    box = cv2.RotatedRect(
        (rect.x_center * w, rect.y_center * h), (rect.width * w, rect.height * h), rect.rotation * 180.0 / math.pi
    )
    src = cv2.boxPoints(box).astype(np.float32)
    s = float(tensor_size)
    dst = np.array([[0.0, s], [0.0, 0.0], [s, 0.0], [s, s]], np.float32)
    return cv2.getPerspectiveTransform(src, dst)


def crop(image: np.ndarray, rect: Rect, tensor_size: int, value_range: tuple[float, float], zero_border: bool):
    """ImageToTensor: the rect's pixels (H, W, 3) uint8 -> (tensor_size, tensor_size, 3) float32
    in ``value_range``, bilinear, outside the image zero or the nearest edge pixel."""
    h, w = image.shape[:2]
    matrix = crop_matrix(rect, (w, h), tensor_size)
    border = cv2.BORDER_CONSTANT if zero_border else cv2.BORDER_REPLICATE
    out = cv2.warpPerspective(image, matrix, (tensor_size, tensor_size), flags=cv2.INTER_LINEAR, borderMode=border)
    lo, hi = value_range
    return out.astype(np.float32) * np.float32((hi - lo) / 255.0) + np.float32(lo)


def decode_detections(
    boxes: np.ndarray, scores: np.ndarray, anchors: np.ndarray, min_score: float, size: int = DETECTOR_SIZE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An SSD detector's raw (A, 4 + 2K) boxes and (A, 1) scores -> the kept detections' boxes
    (D, 4) [xmin, ymin, xmax, ymax], keypoints (D, K, 2) and scores (D,), normalized to the
    letterboxed tensor (TensorsToDetections: reverse order, coordinates in tensor px of
    ``size``, fixed 1 x 1 anchors, sigmoid score clipped at 100)."""
    score = 1.0 / (1.0 + np.exp(-np.clip(scores[:, 0], -100.0, 100.0).astype(np.float64)))
    keep = score >= min_score
    raw, anchor, score = boxes[keep] / size, anchors[keep], score[keep]
    centre = raw[:, :2] + anchor
    half = raw[:, 2:4] / 2
    box = np.concatenate([centre - half, centre + half], axis=1)
    keypoints = raw[:, 4:].reshape(len(raw), (boxes.shape[1] - 4) // 2, 2) + anchor[:, None, :]
    return box, keypoints, score


def _iou(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    lo = np.maximum(box[:2], others[:, :2])
    hi = np.minimum(box[2:], others[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    area = lambda b: np.prod(np.clip(b[..., 2:] - b[..., :2], 0, None), axis=-1)  # noqa: E731
    union = area(box) + area(others) - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def weighted_nms(box: np.ndarray, keypoints: np.ndarray, score: np.ndarray, iou: float = MIN_SUPPRESSION_IOU):
    """mediapipe's WEIGHTED non-max suppression: repeatedly the best remaining detection, its
    box and keypoints the score-weighted mean of all it overlaps by more than ``iou`` (itself
    included). Returns boxes (D, 4), keypoints (D, K, 2), scores (D,), best first."""
    order = np.argsort(-score, kind="stable")
    out_box, out_kp, out_score = [], [], []
    while order.size:
        top = order[0]
        similar = _iou(box[top], box[order]) > iou
        members, order = order[similar], order[~similar]
        wts = score[members]
        if members.size:
            out_box.append((box[members] * wts[:, None]).sum(0) / wts.sum())
            out_kp.append((keypoints[members] * wts[:, None, None]).sum(0) / wts.sum())
        else:
            out_box.append(box[top])
            out_kp.append(keypoints[top])
        out_score.append(score[top])
    if not out_score:
        return np.zeros((0, 4)), np.zeros((0, *keypoints.shape[1:])), np.zeros(0)
    return np.array(out_box), np.array(out_kp), np.array(out_score)


def remove_letterbox(points: np.ndarray, padding: np.ndarray) -> np.ndarray:
    """(..., 2) normalized tensor points -> normalized image points (letterbox removal)."""
    left, top, right, bottom = padding
    return (points - [left, top]) / [1.0 - left - right, 1.0 - top - bottom]


def alignment_rect(start: np.ndarray, end: np.ndarray, image_size: tuple[int, int]) -> Rect:
    """AlignmentPointsRectsCalculator (target 90 deg): a square centred on ``start`` with side
    twice its distance to ``end`` (normalized points (2,)), turned so start->end points up."""
    w, h = image_size
    x0, y0 = float(start[0]) * w, float(start[1]) * h
    x1, y1 = float(end[0]) * w, float(end[1]) * h
    side = 2.0 * math.hypot(x1 - x0, y1 - y0)
    rotation = normalize_radians(math.pi / 2 - math.atan2(-(y1 - y0), x1 - x0))
    return Rect(x0 / w, y0 / h, side / w, side / h, rotation)


def scale_rect(rect: Rect, image_size: tuple[int, int], scale: float = ROI_SCALE, shift_y: float = 0.0) -> Rect:
    """RectTransformationCalculator: shifted by ``shift_y`` of its height along its own
    (rotated) y axis, squared on the long side in px, then scaled."""
    w, h = image_size
    x, y = rect.x_center, rect.y_center
    if shift_y:
        if rect.rotation == 0.0:
            y += rect.height * shift_y
        else:
            x += -h * rect.height * shift_y * math.sin(rect.rotation) / w
            y += h * rect.height * shift_y * math.cos(rect.rotation) / h
    long_side = max(rect.width * w, rect.height * h)
    return Rect(x, y, long_side / w * scale, long_side / h * scale, rect.rotation)


def roi_from_points(start: np.ndarray, end: np.ndarray, image_size: tuple[int, int]) -> Rect:
    """The landmark model's ROI from two alignment points (detector keypoints 0 and 1, or the
    auxiliary landmarks 33 and 34)."""
    return scale_rect(alignment_rect(start, end, image_size), image_size)


def refine_from_heatmap(points: np.ndarray, heatmap: np.ndarray) -> np.ndarray:
    """RefineLandmarksFromHeatmap (kernel 9, min confidence 0.5): (L, 2) normalized crop points,
    heatmap (64, 64, L) logits -> refined (L, 2): the sigmoid-weighted mean cell of the 9 x 9
    window around each point, where that window's peak is confident enough."""
    hh, hw, n = heatmap.shape
    out = points.copy()
    off = (HEATMAP_KERNEL - 1) // 2
    cols = (points[:, 0] * hw).astype(np.int64)  # C++ float -> int truncates towards zero
    rows = (points[:, 1] * hh).astype(np.int64)
    inside = (cols >= 0) & (cols < hw) & (rows >= 0) & (rows < hh)
    # every point's window at once (L, k, k), cells off the heatmap weighing nothing
    r = rows[:, None] + np.arange(-off, off + 1)
    c = cols[:, None] + np.arange(-off, off + 1)
    on = ((r >= 0) & (r < hh))[:, :, None] & ((c >= 0) & (c < hw))[:, None, :]
    logits = heatmap[r.clip(0, hh - 1)[:, :, None], c.clip(0, hw - 1)[:, None, :], np.arange(n)[:, None, None]]
    conf = np.where(on, 1.0 / (1.0 + np.exp(-logits.astype(np.float32))), np.float32(0.0))
    total = conf.sum(axis=(1, 2), dtype=np.float64)
    use = inside & (conf.max(axis=(1, 2)) >= MIN_CONFIDENCE_TO_REFINE) & (total > 0)
    if use.any():
        out[use, 0] = (c[:, None, :] * conf).sum(axis=(1, 2))[use] / hw / total[use]
        out[use, 1] = (r[:, :, None] * conf).sum(axis=(1, 2))[use] / hh / total[use]
    return out


def project_landmarks(points: np.ndarray, rect: Rect) -> np.ndarray:
    """(L, 3) normalized crop landmarks (x, y, z) -> normalized image landmarks
    (LandmarkProjection: rotate about the crop's centre, scale by the rect; z by its width)."""
    c, s = math.cos(rect.rotation), math.sin(rect.rotation)
    x, y = points[:, 0] - 0.5, points[:, 1] - 0.5
    out = np.empty_like(points)
    out[:, 0] = (c * x - s * y) * rect.width + rect.x_center
    out[:, 1] = (s * x + c * y) * rect.height + rect.y_center
    out[:, 2] = points[:, 2] * rect.width
    return out


def rotate_world(points: np.ndarray, rotation: float) -> np.ndarray:
    """(L, 3) world landmarks in the crop's axes -> the image's (WorldLandmarkProjection)."""
    c, s = math.cos(rotation), math.sin(rotation)
    out = points.copy()
    out[:, 0] = c * points[:, 0] - s * points[:, 1]
    out[:, 1] = s * points[:, 0] + c * points[:, 1]
    return out


def mask_to_image(
    mask: np.ndarray, rect: Rect, image_size: tuple[int, int], out_size: tuple[int, int] | None = None
) -> np.ndarray:
    """The landmark model's (256, 256) mask probabilities -> (H, W) float32 over the image
    (WarpAffine of the inverse crop matrix, bilinear, zero outside the crop); ``out_size``
    (w, h): sample the same image-covering mask on a coarser grid (default: the image's)."""
    w, h = image_size
    ow, oh = out_size or image_size
    a, b = rect.width * w, rect.height * h
    c, d = math.cos(rect.rotation), math.sin(rect.rotation)
    e, f = rect.x_center * w, rect.y_center * h
    # GetRotatedSubRectToRectTransformMatrix: normalized tensor (u, v) -> normalized image
    forward = np.array(
        [[a * c / w, -b * d / w, (-0.5 * a * c + 0.5 * b * d + e) / w],
         [a * d / h, b * c / h, (-0.5 * b * c - 0.5 * a * d + f) / h],
         [0.0, 0.0, 1.0]]
    )  # fmt: skip
    size = mask.shape[1]
    # output px -> normalized image: OpenCV-compatible corners at full size; on a coarser grid
    # each cell's centre, where a bilinear resize of the full-size mask would sample it
    grid = np.array([[1.0 / ow, 0.0, 0.5 / ow - 0.5 / w], [0.0, 1.0 / oh, 0.5 / oh - 0.5 / h], [0.0, 0.0, 1.0]])
    absolute = np.diag([size, size, 1.0]) @ np.linalg.inv(forward) @ grid
    return cv2.warpAffine(
        mask.astype(np.float32), absolute[:2].astype(np.float32), (ow, oh),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0,
    )  # fmt: skip
