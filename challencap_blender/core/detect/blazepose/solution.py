"""BlazePose as mediapipe's legacy ``solutions.pose`` runs it (pose_landmark_cpu.pbtxt), on our
own runtime: in video mode the detector runs only when no person is tracked, the next frame's
ROI comes from the smoothed auxiliary landmarks, and tracking is dropped when the landmark
model's presence falls under ``min_tracking_confidence``. Several independent streams step
together (``process_batch``), their crops through each network in one batch."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import graph
from .filters import LandmarkSmoother, object_scale, smooth_mask
from .models import DEFAULT_POSE_MODEL, pose_networks, run_network

NUM_BODY = 33
FRAME_SECONDS = 1.0 / 30.0  # mediapipe's Python solution stamps frames 33333 us apart


def _sigmoid(x: np.ndarray) -> np.ndarray:
    """float32 logistic without overflow warnings for large negative logits."""
    return (0.5 * (1.0 + np.tanh(0.5 * x))).astype(np.float32)


@dataclass
class PoseResult:
    """One frame's pose: ``landmarks`` (33, 3) normalized image x, y and z (z in the same
    scale as x), ``visibility`` and ``presence`` (33,), ``world`` (33, 3) m (hip-centred,
    camera-aligned axes), ``mask`` (H, W) float32 person probability over the whole image (a
    coarser grid with ``mask_max_side``; None without segmentation) and the ``rect`` the
    landmark model saw; ``score`` the landmark model's presence flag in [0, 1] and ``aux`` (2, 3)
    its two alignment landmarks (normalized image x, y, z; smoothed in video mode), which give
    the next frame's ROI (graph.roi_from_points)."""

    landmarks: np.ndarray
    visibility: np.ndarray
    presence: np.ndarray
    world: np.ndarray
    mask: np.ndarray | None
    rect: graph.Rect
    score: float = 1.0
    aux: np.ndarray | None = None


@dataclass
class _Stream:
    """What one video-mode stream carries from frame to frame."""

    roi: graph.Rect | None = None
    time: float = 0.0
    mask: np.ndarray | None = None
    image: LandmarkSmoother = field(default_factory=lambda: LandmarkSmoother(0.05, 80.0, scaled=True))
    world: LandmarkSmoother = field(default_factory=lambda: LandmarkSmoother(0.1, 40.0, scaled=False))
    aux: LandmarkSmoother = field(default_factory=lambda: LandmarkSmoother(0.01, 10.0, scaled=True))
    spin: list = field(default_factory=list)  # the rotations (rad) of the last two ROIs the landmark model kept
    carried_from: graph.Rect | None = None  # the next ROI before its spin was carried on (turned_rois)

    def lose(self) -> None:
        self.roi, self.mask, self.spin, self.carried_from = None, None, [], None
        for f in (self.image, self.world, self.aux):
            f.reset()


@dataclass(frozen=True)
class PoseSettings:
    """How the pose solution runs (mediapipe's ``Pose`` arguments): ``model`` 'lite' | 'full'
    | 'heavy'; ``static_image_mode``: detect every frame afresh, smooth nothing;
    ``smooth_segmentation`` off by default, as mediapipe 0.10.21's Python solution returns its
    masks unsmoothed (measured: every pixel equals the unsmoothed one); ``mask_max_side``: sample
    masks on a grid at most this many px on its longer side (0: the image's own size, as
    mediapipe does; a 1080p float mask costs ~13 ms a frame); ``turned_rois`` (not mediapipe's):
    in video mode, where the landmark model's flag falls under ``min_tracking_confidence``, try
    the ROI again turned on at its last frames' spin and by +-90 and 180 degrees, in one batch,
    and keep the turn the model is surest of (a tumbling body outturns the one-frame-late ROI,
    and the person detector rarely finds one upside down); a body spinning at MIN_CARRIED_SPIN
    or more has its next ROI turned on at its spin; and a stream that carried a spin or reads
    the body head down is checked against its ROI without the spin and turned 180 degrees
    (BlazePose._try_turns)."""

    model: str = DEFAULT_POSE_MODEL
    static_image_mode: bool = False
    smooth_landmarks: bool = True
    enable_segmentation: bool = True
    smooth_segmentation: bool = False
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    mask_max_side: int = 0
    turned_rois: bool = False


#: the turns (rad) tried on a ROI the landmark model lost (turned_rois); the spin carried on comes first
ROI_TURNS = (math.pi / 2, -math.pi / 2, math.pi)
#: a body turning in the image by at least this much a frame (rad; 6 degrees) has its next ROI
#: turned on by as much (turned_rois): the ROI from its last landmarks lags a spin by a frame
MIN_CARRIED_SPIN = 0.1
#: a tracked stream moves to a checked ROI only where the model's flag is this much higher there
FLAG_MARGIN = 0.05


class BlazePose:
    """The pose solution. ``process(frame)`` runs one RGB frame (H, W, 3) uint8 through stream
    0; ``process_batch(frames)`` runs frame i through stream i (``streams`` of them), batched;
    ``device``: torch's ('cuda' where it has a GPU, else 'cpu', by default)."""

    def __init__(self, settings: PoseSettings | None = None, streams: int = 1, device: str | None = None):
        settings = settings or PoseSettings()
        self.settings = settings
        self.detector, self.landmarker, self.device = pose_networks(settings.model, device)
        self.anchors = graph.ssd_anchors()
        self.static = settings.static_image_mode
        self.smooth = settings.smooth_landmarks and not self.static
        self.segmentation = settings.enable_segmentation
        self.smooth_segmentation = settings.smooth_segmentation and not self.static
        self.min_detection, self.min_tracking = settings.min_detection_confidence, settings.min_tracking_confidence
        self.mask_max_side = int(settings.mask_max_side)
        self.turned = settings.turned_rois and not self.static
        self.streams = [_Stream() for _ in range(streams)]
        #: the frames on which a turned ROI (turned_rois) kept a body the landmark model had lost
        self.turned_frames = 0

    def close(self) -> None:
        """Nothing to release (kept for the mediapipe solution's interface)."""

    def reset(self) -> None:
        """Forget every stream's tracking and smoothing."""
        self.streams = [_Stream() for _ in self.streams]

    def track_from(self, rect: graph.Rect, stream: int = 0) -> None:
        """Track from ``rect`` (normalized, rotated) in ``stream``'s next frame: where something
        else found the body (a re-detection), instead of the person detector's next try."""
        if not self.static:
            self.streams[stream].roi = rect

    def process(self, frame: np.ndarray) -> PoseResult | None:
        """One RGB frame (H, W, 3) uint8 through stream 0 -> its pose, or None if nobody."""
        return self.process_batch([frame])[0]

    def _run(self, network, batch: list[np.ndarray]) -> list[np.ndarray]:
        return run_network(network, batch, self.device)

    def detect_rois(self, frames: list[np.ndarray]) -> list[graph.Rect | None]:
        """The detector on whole frames (letterboxed, batched) -> the best person's landmark
        ROI per frame, or None."""
        if not frames:
            return []
        tensors, paddings = [], []
        for frame in frames:
            h, w = frame.shape[:2]
            rect, padding = graph.letterbox((w, h))
            tensors.append(graph.crop(frame, rect, graph.DETECTOR_SIZE, (-1.0, 1.0), zero_border=True))
            paddings.append(padding)
        boxes, scores = self._run(self.detector, tensors)
        rois = []
        for frame, padding, b, s in zip(frames, paddings, boxes, scores, strict=True):
            box, kp, score = graph.decode_detections(b, s, self.anchors, self.min_detection)
            _, kp, score = graph.weighted_nms(box, kp, score)
            if not len(score):
                rois.append(None)
                continue
            kp = graph.remove_letterbox(kp[0], padding)
            h, w = frame.shape[:2]
            rois.append(graph.roi_from_points(kp[0], kp[1], (w, h)))
        return rois

    def process_batch(self, frames: list[np.ndarray]) -> list[PoseResult | None]:
        """Frame i through stream i (fewer frames than streams: the first ones step)."""
        found = self.process_streams(dict(enumerate(frames)))
        return [found[i] for i in range(len(frames))]

    def process_streams(self, frames: dict[int, np.ndarray]) -> dict[int, PoseResult | None]:
        """Each stream's next frame ({stream index: RGB frame}), the streams not named standing
        still; the detector and the landmark network each run once, on all their crops."""
        for i in frames:
            if not 0 <= i < len(self.streams):
                raise ValueError(f"stream {i}: this BlazePose has {len(self.streams)}")
        for i in frames:
            self.streams[i].time += FRAME_SECONDS
            if self.static:
                self.streams[i].lose()
        need = [i for i in frames if self.streams[i].roi is None]
        for i, roi in zip(need, self.detect_rois([frames[i] for i in need]), strict=True):
            self.streams[i].roi = roi
        results: dict[int, PoseResult | None] = dict.fromkeys(frames)
        live = [i for i in frames if self.streams[i].roi is not None]
        for i in frames:
            if self.streams[i].roi is None:
                self.streams[i].lose()
        if not live:
            return results
        outputs = self._landmark_outputs([(frames[i], self.streams[i].roi) for i in live])
        if self.turned:
            self._try_turns(live, frames, outputs)
        for k, i in enumerate(live):
            results[i] = self._landmarks(self.streams[i], frames[i], outputs[k])
        return results

    def _landmark_outputs(self, jobs: list[tuple[np.ndarray, graph.Rect]]) -> list[list[np.ndarray]]:
        """The landmark network on each (frame, ROI), in one batch -> each one's outputs."""
        crops = []
        for frame, roi in jobs:
            padded = graph.pad_roi(roi, frame.shape[1::-1])[0]
            crops.append(graph.crop(frame, padded, graph.LANDMARK_SIZE, (0.0, 1.0), zero_border=False))
        outputs = self._run(self.landmarker, crops)
        return [[o[k] for o in outputs] for k in range(len(jobs))]

    def _try_turns(self, live: list[int], frames: dict[int, np.ndarray], outputs: list[list[np.ndarray]]) -> None:
        """turned_rois, all in one batch: each live stream whose flag fell under min_tracking
        gets its ROI turned (the spin of its last two ROIs carried on, then ROI_TURNS), and the
        surest turn that passes replaces its ROI and outputs in place. A stream still tracked
        whose ROI was turned on at a spin, or which reads the body upside down in the image, is
        checked against its ROI without the carried spin and turned by 180 degrees, and moves
        to one the model is surer of by FLAG_MARGIN: the model reads a body along its crop, so
        a turned ROI would otherwise keep a spin that stopped, or a body read head down."""
        flags = [float(out[1].ravel()[0]) for out in outputs]
        jobs, owners = [], []
        for k, i in enumerate(live):
            stream, roi = self.streams[i], self.streams[i].roi
            if flags[k] >= self.min_tracking:
                rois = [] if stream.carried_from is None else [stream.carried_from]
                if stream.carried_from is not None or abs(roi.rotation) > math.pi / 2:
                    rois.append(replace(roi, rotation=graph.normalize_radians(roi.rotation + math.pi)))
            else:
                turns = list(ROI_TURNS)
                if len(stream.spin) == 2:
                    turns.insert(0, graph.normalize_radians(stream.spin[1] - stream.spin[0]))
                rois = [replace(roi, rotation=graph.normalize_radians(roi.rotation + t)) for t in turns]
            jobs += [(frames[i], r) for r in rois]
            owners += [k] * len(rois)
        if not jobs:
            return
        tried = self._landmark_outputs(jobs)
        best: dict[int, tuple[float, int]] = {}
        for j, k in enumerate(owners):
            flag = float(tried[j][1].ravel()[0])
            floor = self.min_tracking if flags[k] < self.min_tracking else flags[k] + FLAG_MARGIN
            if flag >= floor and (k not in best or flag > best[k][0]):
                best[k] = (flag, j)
        for k, (_, j) in best.items():
            self.streams[live[k]].roi = jobs[j][1]
            outputs[k] = tried[j]
            self.turned_frames += 1

    def _mask_size(self, w: int, h: int) -> tuple[int, int]:
        side = self.mask_max_side
        if not side or max(w, h) <= side:
            return w, h
        scale = side / max(w, h)
        return max(1, round(w * scale)), max(1, round(h * scale))

    def _landmarks(self, stream: _Stream, frame: np.ndarray, out: list[np.ndarray]) -> PoseResult | None:
        """One crop's network outputs (landmarks, flag, mask, heatmap, world) -> the pose,
        decoded, projected, smoothed; updates the stream's next ROI."""
        raw, flag, mask, heatmap, world = out
        score = float(flag.ravel()[0])
        if score < self.min_tracking:
            stream.lose()
            return None
        h, w = frame.shape[:2]
        rect = stream.roi
        raw = raw.reshape(graph.NUM_POSE_LANDMARKS, 5).astype(np.float32)
        visibility, presence = _sigmoid(raw[:, 3]), _sigmoid(raw[:, 4])
        points = raw[:, :3] / graph.LANDMARK_SIZE
        points[:, :2] = graph.refine_from_heatmap(points[:, :2], heatmap)
        image = graph.project_landmarks(points, rect)
        world_points = graph.rotate_world(world.reshape(graph.NUM_POSE_LANDMARKS, 3)[:NUM_BODY], rect.rotation)
        aux = image[NUM_BODY : NUM_BODY + 2]
        alignment = graph.alignment_rect(aux[0], aux[1], (w, h))
        scale = object_scale(alignment, (w, h))
        stream.spin = [*stream.spin[-1:], alignment.rotation]  # the body's own turn, for turned_rois
        body, body_vis = image[:NUM_BODY], visibility[:NUM_BODY]
        px = np.array([w, h, w], np.float64)
        t = stream.time
        if self.smooth:
            filtered, body_vis = stream.image(t, body * px, body_vis, scale)
            body = filtered / px
            world_points, _ = stream.world(t, world_points, visibility[:NUM_BODY])
        if not self.static:  # the ROI's own filter runs whether or not the landmarks are smoothed
            aux_px, _ = stream.aux(t, aux * px, visibility[NUM_BODY : NUM_BODY + 2], scale)
            aux = aux_px / px
        stream.roi = None if self.static else graph.roi_from_points(aux[0], aux[1], (w, h))
        stream.carried_from = None
        if self.turned and len(stream.spin) == 2:  # a spinning body: its next ROI turned on at its spin
            spin = graph.normalize_radians(stream.spin[1] - stream.spin[0])
            if abs(spin) >= MIN_CARRIED_SPIN:
                stream.carried_from = stream.roi
                stream.roi = replace(stream.roi, rotation=graph.normalize_radians(stream.roi.rotation + spin))
        full_mask = None
        if self.segmentation:
            padded = graph.pad_roi(rect, (w, h))[0]
            full_mask = graph.mask_to_image(_sigmoid(mask[..., 0]), padded, (w, h), self._mask_size(w, h))
            if self.smooth_segmentation:
                full_mask = smooth_mask(full_mask, stream.mask)
            stream.mask = full_mask
        return PoseResult(body, body_vis, presence[:NUM_BODY], world_points, full_mask, rect, score, aux)


def unturned(result: PoseResult, turns: int) -> PoseResult:
    """A pose found in ``np.rot90(image, turns)`` (counter-clockwise quarter turns), in the
    image's own coordinates: normalized points, world axes and mask turned back. ``rect`` stays
    the ROI in the turned image."""
    landmarks, world = result.landmarks.copy(), result.world.copy()
    aux = None if result.aux is None else result.aux.copy()
    mask = result.mask
    for _ in range(turns % 4):  # each step undoes one quarter turn: (x, y) -> (1 - y, x)
        for points in (landmarks, aux):
            if points is not None:
                points[:, 0], points[:, 1] = 1.0 - points[:, 1], points[:, 0].copy()
        world[:, 0], world[:, 1] = -world[:, 1], world[:, 0].copy()
        mask = None if mask is None else np.ascontiguousarray(np.rot90(mask, -1))
    return replace(result, landmarks=landmarks, world=world, aux=aux, mask=mask)


__all__ = ["BlazePose", "PoseResult", "PoseSettings", "unturned"]
