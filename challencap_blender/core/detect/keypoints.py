"""2D keypoints on the 15 capture joints (pixels + a confidence in [0, 1] per joint).

Sources: BlazePose (Google's pose networks run by our own runtime, core/detect/blazepose: the
graph of mediapipe's legacy ``solutions.pose`` in video mode; model lite, full or heavy, pinned
files shipped with the package - fully offline) and OpenPose BODY_25 per-frame JSON folders
(core/detect/openpose.py).

Mapping to the capture joints (the same definitions body.py uses for the template):
  shoulders, elbows, wrists, hips, knees, ankles: the detector's landmarks of those names;
  pelvis = midpoint of the hips (OpenPose: its MidHip), confidence = the lower hip confidence;
  neck = midpoint of the shoulders (OpenPose: its Neck), confidence likewise;
  spine = midpoint of pelvis and neck, confidence = SPINE_CONFIDENCE_SCALE x the lower of the two
    (it is a derived point that is off when the back bends, so it counts less).
A frame without a person has confidence 0 on every joint (keypoints 0): never an error.
Whole-body left/right label flips (BlazePose mistaking the performer's back for their front)
are undone by ``fix_label_flips``, which capture applies to every source.
Several people: the main subject - at the start the largest, most confident person - is kept,
and later frames take whoever overlaps that subject's last box (SubjectTracker).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..model.landmarks import MEDIAPIPE_LANDMARKS, NUM_LANDMARKS
from ..model.skeleton import JOINT_INDEX, LEGS_SWAP, NUM_JOINTS, UPPER_SWAP, swap_halves
from ..util.images import fit_within
from ..util.viterbi import viterbi
from .blazepose.models import DEFAULT_POSE_MODEL

SPINE_CONFIDENCE_SCALE = 0.5
#: the tracking's version (PoseDetector's ROIs and searches): the rendered training sets are keyed
#: by it, so a set detected before the tracking changed is built again
TRACKING_VERSION = "turned-rois-1"
#: below this a keypoint is treated as not detected (for boxes and subject tracking)
MIN_KEYPOINT_CONFIDENCE = 0.2


_J = JOINT_INDEX


def complete_torso(kp: np.ndarray, conf: np.ndarray, have_pelvis: bool = False, have_neck: bool = False):
    """Fill pelvis, neck and spine of keypoints (..., 15, 2) / confidences (..., 15) in place
    from hips and shoulders (module docstring); ``have_*``: the source measured that joint."""
    for joint, (a, b), have in (
        ("pelvis", ("l_hip", "r_hip"), have_pelvis),
        ("neck", ("l_shoulder", "r_shoulder"), have_neck),
    ):
        if not have:
            kp[..., _J[joint], :] = 0.5 * (kp[..., _J[a], :] + kp[..., _J[b], :])
            conf[..., _J[joint]] = np.minimum(conf[..., _J[a]], conf[..., _J[b]])
    kp[..., _J["spine"], :] = 0.5 * (kp[..., _J["pelvis"], :] + kp[..., _J["neck"], :])
    conf[..., _J["spine"]] = SPINE_CONFIDENCE_SCALE * np.minimum(conf[..., _J["pelvis"]], conf[..., _J["neck"]])
    return kp, conf


def from_landmarks(
    points: np.ndarray, scores: np.ndarray, mapping: dict[str, int], have_pelvis: bool = False, have_neck: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """A detector's landmarks (N, D) (2D px or 3D m) + scores (N,) -> capture keypoints (15, D), conf (15,)."""
    kp = np.zeros((NUM_JOINTS, points.shape[1]))
    conf = np.zeros(NUM_JOINTS)
    for joint, i in mapping.items():
        kp[_J[joint]] = points[i]
        conf[_J[joint]] = scores[i]
    conf = np.clip(np.nan_to_num(conf), 0.0, 1.0)
    return complete_torso(kp, conf, have_pelvis, have_neck)


def bounding_box(kp: np.ndarray, conf: np.ndarray) -> np.ndarray | None:
    """(x0, y0, x1, y1) px of the confident keypoints (15, 2), or None with fewer than 3."""
    ok = conf >= MIN_KEYPOINT_CONFIDENCE
    if ok.sum() < 3:
        return None
    p = kp[ok]
    return np.concatenate([p.min(0), p.max(0)])


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    lo = np.maximum(a[:2], b[:2])
    hi = np.minimum(a[2:], b[2:])
    inter = float(np.prod(np.clip(hi - lo, 0, None)))
    area = lambda r: float(np.prod(np.clip(r[2:] - r[:2], 0, None)))  # noqa: E731
    union = area(a) + area(b) - inter
    return inter / union if union > 0 else 0.0


def torso_boxes(keypoints: np.ndarray, confidence: np.ndarray, min_confidence: float = 0.3):
    """Per frame the torso's centre (T, 2) px and length (T,) px (mid-shoulders to mid-hips),
    NaN where a shoulder or hip is not confident."""
    i = [JOINT_INDEX[n] for n in ("l_shoulder", "r_shoulder", "l_hip", "r_hip")]
    ok = (confidence[:, i] >= min_confidence).all(1)
    shoulders = keypoints[:, i[:2]].mean(1)
    hips = keypoints[:, i[2:]].mean(1)
    centre = np.where(ok[:, None], (shoulders + hips) / 2, np.nan)
    length = np.where(ok, np.linalg.norm(shoulders - hips, axis=-1), np.nan)
    return centre, length


@dataclass
class SubjectTracker:
    """Keeps the main subject across frames: the first pick is the largest x most confident
    person; afterwards only a candidate of similar size overlapping where the subject is
    expected (its last box moved on at its recent speed; IoU >= min_iou, or a centre within half
    a box height) can be the subject, and a frame with only other people gets none. Similar
    size: where both torsos are seen, the torso's length within ``torso_step`` x its full
    length (the 80th percentile of its last TORSO_FRAMES, which one frame's slide onto someone
    else cannot move) and not under a quarter of it (leaning to or from the camera shortens a
    torso, nothing lengthens it); else the box's size within ``box_step`` x of the last one.
    Both allowances grow 2 % a frame the subject is hidden (to 2x; someone walking towards the
    camera grows about 1 % a frame). Nobody grows by a third in
    half a second, but the nearer person who walks in front of them does. Where they are
    expected is never smaller than their full extent (the 80th percentile of their last
    TORSO_FRAMES boxes' widths and heights): a partial view while they pass behind someone, a
    head and shoulders, must not shrink the search so far that they are not found again."""

    min_iou: float = 0.1
    max_missed: int = 30  # frames without the subject before the largest person is taken again
    torso_step: float = 1.3
    box_step: float = 1.6
    last_box: np.ndarray | None = field(default=None, repr=False)
    missed: int = 0
    #: a chosen subject (--person): never given up for the largest person, however long it is hidden
    keep: bool = False
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2), repr=False)  # px per frame, the box centre
    torsos: list = field(default_factory=list, repr=False)  # the last TORSO_FRAMES torso lengths seen, px
    steps: list = field(default_factory=list, repr=False)  # the box centre's last STEP_FRAMES steps, px per frame
    extents: list = field(default_factory=list, repr=False)  # the last TORSO_FRAMES boxes' (width, height), px

    TORSO_FRAMES = 60
    STEP_FRAMES = 15

    def expected_box(self) -> np.ndarray | None:
        """Where the subject's box should be in the frame being chosen for (x0, y0, x1, y1) px."""
        if self.last_box is None:
            return None
        centre = (self.last_box[:2] + self.last_box[2:]) / 2 + self.velocity * (self.missed + 1)
        size = self.last_box[2:] - self.last_box[:2]
        if self.extents:
            size = np.maximum(size, np.percentile(self.extents, 80, axis=0))
        return np.concatenate([centre - size / 2, centre + size / 2])

    def _scores(self, candidates: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[float, int, np.ndarray, float]]:
        """(score, index, box, torso length) of the candidates that may be the subject."""
        lost = self.last_box is None or (self.missed >= self.max_missed and not self.keep)
        expected = None if lost else self.expected_box()
        scored = []
        for i, (kp, c) in enumerate(candidates):
            box = bounding_box(kp, c)
            if box is None:
                continue
            torso = float(torso_boxes(kp[None], c[None])[1][0])
            size = float(np.sqrt(np.prod(box[2:] - box[:2]) + 1e-9))
            if expected is None:
                scored.append((size * float(c.mean()), i, box, torso))
                continue
            iou = box_iou(box, expected)
            height = max(float(expected[3] - expected[1]), 1.0)
            last_size = float(np.sqrt(np.prod(expected[2:] - expected[:2]) + 1e-9))
            dist = float(np.linalg.norm((box[:2] + box[2:]) / 2 - (expected[:2] + expected[2:]) / 2))
            growth = 1.02**self.missed
            if self.torsos and np.isfinite(torso) and torso > 1.0:
                # a torso looks shorter when it leans to or from the camera, never longer than it is
                full = float(np.percentile(self.torsos, 80))
                similar_size = full / 4 <= torso <= min(self.torso_step * growth, 2.0) * full
            else:  # the box, which a pose or a partial view changes faster than the torso
                allowed = min(self.box_step * growth, 2.0)
                similar_size = 1 / allowed <= size / max(last_size, 1e-6) <= allowed
            if similar_size and (iou >= self.min_iou or dist <= 0.5 * height):
                scored.append((iou - dist / height, i, box, torso))
        return scored

    def would_choose(self, candidates: list[tuple[np.ndarray, np.ndarray]]) -> bool:
        """Whether ``choose`` would find the subject among these candidates (changes nothing)."""
        return bool(self._scores(candidates))

    def choose(self, candidates: list[tuple[np.ndarray, np.ndarray]]) -> int | None:
        """Index of the subject among (keypoints (15, 2), conf (15,)) candidates, or None; call
        it once per frame (a frame without candidates too: the subject was not seen)."""
        if self.missed >= self.max_missed and not self.keep:
            self.last_box, self.missed, self.torsos, self.steps, self.extents = None, 0, [], [], []
            self.velocity = np.zeros(2)
        scored = self._scores(candidates)
        if not scored:
            self.missed += 1
            return None
        _, best, box, torso = max(scored, key=lambda s: s[0])
        if self.last_box is not None:  # the centre's speed: the median of its recent steps (frames hidden count)
            step = ((box[:2] + box[2:]) - (self.last_box[:2] + self.last_box[2:])) / 2 / (self.missed + 1)
            self.steps = [*self.steps[-(self.STEP_FRAMES - 1) :], step]
            self.velocity = np.median(self.steps, axis=0)
        self.last_box, self.missed = box, 0
        self.extents = [*self.extents[-(self.TORSO_FRAMES - 1) :], box[2:] - box[:2]]
        if np.isfinite(torso) and torso > 1.0:
            self.torsos = [*self.torsos[-(self.TORSO_FRAMES - 1) :], torso]
        return best


def _blanked(frame_rgb: np.ndarray, others: list) -> np.ndarray:
    """A copy of the frame with other people painted out in its mean colour: each detection in
    ``others`` (keypoints, conf, mask, ...) by its mask grown a little, or without one its
    keypoints' box grown by a fifth, so a still detector looks past whoever hides the subject."""
    import cv2

    h, w = frame_rgb.shape[:2]
    out = frame_rgb.copy()
    fill = frame_rgb.reshape(-1, 3).mean(0).astype(frame_rgb.dtype)
    for kp, conf, mask, *_ in others:
        if mask is not None:
            region = cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
            grow = max(3, int(0.02 * max(h, w))) | 1
            out[cv2.dilate(region, np.ones((grow, grow), np.uint8)) > 0] = fill
            continue
        box = bounding_box(kp, conf)
        if box is not None:
            pad = 0.1 * (box[2:] - box[:2])
            x0, y0 = np.maximum(box[:2] - pad, 0).astype(int)
            x1, y1 = np.minimum(box[2:] + pad, [w, h]).astype(int)
            out[y0:y1, x0:x1] = fill
    return out


def _no_landmarks() -> np.ndarray:
    out = np.zeros((NUM_LANDMARKS, 3))
    out[:, :2] = np.nan
    return out


class PoseDetector:
    """BlazePose in video mode (``model``: 'lite', 'full' or 'heavy'), tracking the main
    subject (see SubjectTracker).

    When the video-mode tracker jumps to someone else, or loses the subject, the region around
    the subject's last box is searched again with a still-image detector, so a bystander never
    replaces the performer. With ``turned`` (the default) a tumbling body is kept: the tracker
    tries its ROI turned where the landmark model loses it (PoseSettings.turned_rois), and the
    search near the last box runs on the crop turned in quarter turns too, at the lower
    TURNED_DETECTION threshold (the person detector rarely finds a body upside down), the
    surest turn seeding the tracker's next ROI."""

    #: the still detector's threshold in the turned search near the last box
    TURNED_DETECTION = 0.3

    def __init__(
        self,
        min_detection_confidence: float = 0.5,
        min_tracking_confidence: float = 0.5,
        segmentation: bool = True,
        subject_box: np.ndarray | None = None,
        input_max_side: int = 0,
        model: str = DEFAULT_POSE_MODEL,
        device: str | None = None,
        turned: bool = True,
    ):
        from .blazepose.solution import BlazePose, PoseSettings
        from .silhouette import MASK_MAX_SIDE

        settings = PoseSettings(
            model=model,
            enable_segmentation=segmentation,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence,
            mask_max_side=2 * MASK_MAX_SIDE,  # what downsample_mask needs, not a 1080p float mask
            turned_rois=turned,
        )
        self.turned = turned
        still = replace(settings, static_image_mode=True)
        near = replace(still, min_detection_confidence=min(min_detection_confidence, self.TURNED_DETECTION))
        self._still_pose = lambda: BlazePose(still, device=device)
        self._near_pose = lambda: BlazePose(near if turned else still, device=device)
        self._video = BlazePose(settings, device=device)
        self._near = None
        self._still = None
        #: whole frames are shrunk to this many px on their longer side before the video-mode
        #: tracker sees them (0: never; the detect_max_side option says what it costs)
        self.input_max_side = int(input_max_side)
        self.tracker = SubjectTracker()
        self.redetections = 0
        #: a chosen subject (core/detect/people.py): the video-mode tracker runs on a crop following them
        self.follow_crop = subject_box is not None
        if subject_box is not None:
            self.tracker.last_box, self.tracker.keep = np.asarray(subject_box, float), True
        #: after each detect(): the subject's mask (h, w) bool at silhouette.MASK_MAX_SIDE (None
        #: without segmentation or nobody), and BlazePose's own 3D joints (15, 3) m, hip-centred,
        #: camera-aligned axes (what BlendArMocap bakes; NaN when nobody)
        self.last_mask: np.ndarray | None = None
        self.last_world = np.full((NUM_JOINTS, 3), np.nan)
        #: all 33 of BlazePose's landmarks: (33, 3) [x px, y px, visibility] (visibility 0 when
        #: nobody) and their world positions (33, 3) m (NaN when nobody)
        self.last_landmarks = _no_landmarks()
        self.last_landmarks_world = np.full((NUM_LANDMARKS, 3), np.nan)

    def close(self) -> None:
        for pose in (self._video, self._still, self._near):
            if pose is not None:
                pose.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @staticmethod
    def _convert(result, width: int, height: int, offset=(0.0, 0.0), frame_size=None):
        """(keypoints, conf, mask, world, landmarks, landmarks_world) of a BlazePose result, or
        None if nobody; ``offset`` and ``frame_size`` (w, h) place a crop's result in the whole
        frame."""
        if result is None:
            return None
        pts = result.landmarks[:, :2] * [width, height] + np.asarray(offset, float)
        vis = np.asarray(result.visibility, float)
        kp, conf = from_landmarks(pts, vis, MEDIAPIPE_LANDMARKS)
        landmarks_world = np.asarray(result.world, float)
        world, _ = from_landmarks(landmarks_world, vis, MEDIAPIPE_LANDMARKS)
        mask = None
        if result.mask is not None:
            from .silhouette import downsample_mask

            seg = result.mask
            if frame_size is not None:  # a crop: paste it into the whole frame, on the mask's grid
                sx, sy = seg.shape[1] / width, seg.shape[0] / height
                full = np.zeros((max(1, round(frame_size[1] * sy)), max(1, round(frame_size[0] * sx))), np.float32)
                x0, y0 = round(offset[0] * sx), round(offset[1] * sy)
                part = full[y0 : y0 + seg.shape[0], x0 : x0 + seg.shape[1]]
                part[...] = seg[: part.shape[0], : part.shape[1]]
                seg = full
            mask = downsample_mask(seg, image_size=frame_size or (width, height))
        landmarks = np.concatenate([pts, np.clip(np.nan_to_num(vis), 0.0, 1.0)[:, None]], axis=1)
        return kp, conf, mask, world, landmarks, landmarks_world

    def detect(self, frame_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One RGB frame (H, W, 3) uint8 -> keypoints (15, 2) px, conf (15,) (zeros: nobody).
        Also sets ``last_mask``, ``last_world``, ``last_landmarks`` and ``last_landmarks_world``."""
        h, w = frame_rgb.shape[:2]
        candidates = []
        expected = self.tracker.expected_box()
        if self.follow_crop:
            tracked = self._track_in_crop(frame_rgb, expected)
        else:
            side = self.input_max_side
            tracked = self._convert(self._video.process(fit_within(frame_rgb, side) if side else frame_rgb), w, h)
        if tracked is not None:
            candidates.append(tracked)
        seeds = [None] * len(candidates)
        if expected is not None and not self.tracker.would_choose([c[:2] for c in candidates]):
            found = self._search_near(frame_rgb, expected)  # the video tracker lost them, or took someone else
            if found is not None and not self.tracker.would_choose([found[0][:2]]):  # someone else, in front?
                found = self._search_near(_blanked(frame_rgb, [*candidates, found[0]]), expected) or found
            if found is not None:
                candidates.append(found[0])
                seeds.append(found[1])
        pick = self.tracker.choose([c[:2] for c in candidates])
        if pick is None:
            self.last_mask, self.last_world = None, np.full((NUM_JOINTS, 3), np.nan)
            self.last_landmarks, self.last_landmarks_world = _no_landmarks(), np.full((NUM_LANDMARKS, 3), np.nan)
            return np.zeros((NUM_JOINTS, 2)), np.zeros(NUM_JOINTS)
        if seeds[pick] is not None and not self.follow_crop:  # the tracker takes up the body the search found
            self._video.track_from(seeds[pick])
        kp, conf, self.last_mask, self.last_world, self.last_landmarks, self.last_landmarks_world = candidates[pick]
        return kp, conf

    CROP_SIDE = 512  # px the followed subject's crop is resized to (a fixed size keeps the tracker's ROI steady)

    def _track_in_crop(self, frame_rgb: np.ndarray, box: np.ndarray):
        """The video-mode tracker on a square crop centred on the subject's last ``box`` (1.6 x
        its longer side, padded black outside the frame), resized to CROP_SIDE: the subject stays
        in the middle of what it sees, so it keeps tracking them whoever else is larger."""
        import cv2

        h, w = frame_rgb.shape[:2]
        centre = (box[:2] + box[2:]) / 2
        side = int(max(1.6 * float(np.max(box[2:] - box[:2])), 64.0))
        x0, y0 = (int(round(c - side / 2)) for c in centre)
        canvas = np.zeros((side, side, 3), frame_rgb.dtype)
        sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + side, w), min(y0 + side, h)
        if sx1 <= sx0 or sy1 <= sy0:
            return None
        canvas[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = frame_rgb[sy0:sy1, sx0:sx1]
        result = self._video.process(cv2.resize(canvas, (self.CROP_SIDE, self.CROP_SIDE)))
        found = self._convert(result, side, side, offset=(x0, y0), frame_size=None)
        if found is None:
            return None
        kp, conf, _, world, landmarks, landmarks_world = found
        mask = None
        if result.mask is not None:  # back into the whole frame
            from .silhouette import downsample_mask

            seg = cv2.resize(result.mask, (side, side))
            full = np.zeros((h, w), np.float32)
            full[sy0:sy1, sx0:sx1] = seg[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0]
            mask = downsample_mask(full)
        return kp, conf, mask, world, landmarks, landmarks_world

    def detect_still(self, frame_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The still-image detector's most prominent person in ``frame_rgb``: (keypoints (15, 2)
        px, conf (15,)), or None (core.detect.people.people_in_frame runs it again and again)."""
        if self._still is None:
            self._still = self._still_pose()
        h, w = frame_rgb.shape[:2]
        found = self._convert(self._still.process(np.ascontiguousarray(frame_rgb)), w, h)
        return None if found is None else found[:2]

    def _search_near(self, frame_rgb: np.ndarray, box: np.ndarray):
        """The still detector on a crop around ``box`` (x0, y0, x1, y1) px; with ``turned``, on
        the crop in each quarter turn, keeping the surest: (the detection as _convert gives it,
        the tracker's next ROI in the whole frame or None), or None."""
        from .blazepose import graph
        from .blazepose.solution import unturned

        h, w = frame_rgb.shape[:2]
        centre = (box[:2] + box[2:]) / 2
        half = 0.8 * max(box[2] - box[0], box[3] - box[1]) + 20
        x0, y0 = (max(int(centre[i] - half), 0) for i in (0, 1))
        x1, y1 = min(int(centre[0] + half), w), min(int(centre[1] + half), h)
        if x1 - x0 < 32 or y1 - y0 < 32:
            return None
        if self._near is None:
            self._near = self._near_pose()
        self.redetections += 1
        crop = frame_rgb[y0:y1, x0:x1]
        best = None
        for turns in range(4 if self.turned else 1):
            result = self._near.process(np.ascontiguousarray(np.rot90(crop, turns)))
            if result is not None and (best is None or result.score > best.score):
                best = unturned(result, turns)
        found = self._convert(best, x1 - x0, y1 - y0, offset=(x0, y0), frame_size=(w, h))
        if found is None:
            return None
        seed = None
        if best.aux is not None:  # the crop's alignment points, in the whole frame's normalized coordinates
            aux = (best.aux[:, :2] * [x1 - x0, y1 - y0] + [x0, y0]) / [w, h]
            seed = graph.roi_from_points(aux[0], aux[1], (w, h))
        return found, seed


# --- temporal label consistency ---------------------------------------------------------------


#: torso lengths charged per frame a half's labels are swapped: the fix prefers the detector's
#: labels unless swapping them spares jumps (a swap's jump is ~0.5-1 torso lengths)
RELABEL_COST = 0.01
#: ...and per frame the two halves are labelled differently: a detector swaps the whole body
#: far more often than one half, which it does for a frame or two (BlazePose in a crop)
SPLIT_COST = 0.1


def fix_label_flips(
    kp: np.ndarray, conf: np.ndarray, relabel_cost: float = RELABEL_COST, split_cost: float = SPLIT_COST
):
    """Undo a 2D detector's left/right label swaps (BlazePose swaps every label when it mistakes
    a performer's back for their front; tracking a crop, it may swap the arms and the legs a
    frame apart). Each frame's upper body and legs (skeleton.UPPER_SWAP, LEGS_SWAP) are labelled
    as detected or swapped by dynamic programming (Viterbi over the four combinations): the path
    whose labels jump least between consecutive frames (each half's mean joint jump over its
    confident joints, in torso lengths), charged ``relabel_cost`` per half and frame swapped and
    ``split_cost`` per frame the halves differ. A swap is an instant jump that the swapped
    labels do not make; a real turn is gradual and never pays off. kp (T, 15, 2) px, conf
    (T, 15). Returns the corrected keypoints and confidences and the swapped halves (T, 2) bool
    [upper body, legs]."""
    kp = np.array(kp, dtype=np.float64, copy=True)
    conf = np.array(conf, dtype=np.float64, copy=True)
    P, N = JOINT_INDEX["pelvis"], JOINT_INDEX["neck"]
    seen = (conf[:, P] > MIN_KEYPOINT_CONFIDENCE) & (conf[:, N] > MIN_KEYPOINT_CONFIDENCE)
    torso = np.linalg.norm(kp[:, N] - kp[:, P], axis=-1)
    fallback = float(np.median(torso[seen])) if seen.any() else 1.0
    torso = np.maximum(np.where(seen, torso, fallback), 1.0)
    halves = []
    for perm in (UPPER_SWAP, LEGS_SWAP):
        moved = np.flatnonzero(perm != np.arange(len(perm)))
        labels = np.stack([kp[:, moved], kp[:, perm[moved]]], axis=1)  # (T, 2 labellings, n, 2)
        sure = np.stack([conf[:, moved], conf[:, perm[moved]]], axis=1) > MIN_KEYPOINT_CONFIDENCE
        halves.append((labels, sure))
    flips = _cheapest_labels(halves, torso, relabel_cost, split_cost)
    return swap_halves(kp, flips, UPPER_SWAP, LEGS_SWAP), swap_halves(conf, flips, UPPER_SWAP, LEGS_SWAP), flips


#: the four states of fix_label_flips: (upper body swapped, legs swapped)
_STATES = np.array([(0, 0), (1, 0), (0, 1), (1, 1)])


def _cheapest_labels(halves, torso: np.ndarray, relabel_cost: float, split_cost: float) -> np.ndarray:
    """(T, 2) bool: the Viterbi path of fix_label_flips over the frames where each half
    [(labels (T, 2, n, 2), sure (T, 2, n))] has 2 sure joints in both labellings; a frame
    between them keeps the state of the last one before it."""
    T = len(torso)
    usable = np.flatnonzero(np.all([(sure.sum(-1) >= 2).all(1) for _, sure in halves], axis=0))
    out = np.zeros((T, 2), bool)
    if len(usable) < 2:
        return out
    unary = relabel_cost * _STATES.sum(1) + split_cost * (_STATES[:, 0] != _STATES[:, 1])
    jumps = np.zeros((len(usable) - 1, 4, 4))  # [step, previous state, this state]
    for k in range(1, len(usable)):
        a, b = usable[k - 1], usable[k]
        for h, (labels, sure) in enumerate(halves):
            per = np.zeros((2, 2))
            for i in range(2):
                for j in range(2):
                    both = sure[a, i] & sure[b, j]
                    d = np.linalg.norm(labels[b, j] - labels[a, i], axis=-1)[both]
                    per[i, j] = d.mean() / torso[b] if len(d) else 0.0
            jumps[k - 1] += per[_STATES[:, h][:, None], _STATES[:, h][None, :]]
    path = viterbi(np.tile(unary, (len(usable), 1)), jumps)
    for k, t in enumerate(usable):
        end = usable[k + 1] if k + 1 < len(usable) else T
        out[t:end] = _STATES[path[k]].astype(bool)
    return out
