"""Who capture follows (``--person``): the people in the clip's first second, the choice among
them, and identity switches in the tracked keypoints.

``find_subject`` (core/pipeline/capture.py) looks at SCAN_FRAMES frames spread over the first second. In
each it runs BlazePose detector again and again (still-image mode), painting over each
person it finds, so the next-most-prominent person comes out (``people_in_frame``; in the first
of them also in four tiles, for small people); up to MAX_PEOPLE. The people are matched across those
frames by their boxes' overlap. A person's box is the bounding box of their confident
keypoints, in the first frame they appear; their size is the mean box area over the frames
they appear in.

``--person`` picks one (``choose_person``):
- ``largest`` (the default): the largest box over the first second.
- ``center``: the box whose centre is nearest the image centre.
- ``N``: the N-th from the left, 1-based, as the panel numbers them.
- ``X,Y``: the person nearest that pixel (0 inside their box), in the first frame they appear.

The keypoint tracker (keypoints.PoseDetector) then starts from that person's box and
follows it, even where someone else is larger or more prominent to the detector.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .keypoints import bounding_box, box_iou, torso_boxes

MAX_PEOPLE = 4
SCAN_SECONDS = 1.0
SCAN_FRAMES = 3
#: a box jump between seen frames that counts as a suspected identity switch: the torso's centre
#: moving more than this many torso lengths, or its length changing by more than this factor
SWITCH_JUMP = 0.8
SWITCH_SCALE = 1.7


@dataclass
class Person:
    """One person of the clip's first second: ``box`` (4,) [x0, y0, x1, y1] px in ``first_frame``
    (the index, within the captured frames, of the first scanned frame they appear in), and
    ``area`` their mean box area (px²) over the scanned frames they appear in."""

    box: np.ndarray
    first_frame: int
    area: float

    @property
    def centre(self) -> np.ndarray:
        return (self.box[:2] + self.box[2:]) / 2


def parse_person(text: str) -> str | int | tuple[float, float]:
    """``--person``'s value: 'largest', 'center', a 1-based index N, or a pixel (x, y)."""
    value = str(text).strip().lower()
    if value in ("largest", "center", "centre"):
        return "center" if value == "centre" else value
    if re.fullmatch(r"\d+", value):
        if int(value) < 1:
            raise ValueError("--person N counts from 1 (the leftmost person)")
        return int(value)
    m = re.fullmatch(r"(-?\d+(?:\.\d*)?)\s*,\s*(-?\d+(?:\.\d*)?)", value)
    if m:
        return float(m.group(1)), float(m.group(2))
    raise ValueError(f"--person is largest, center, N (1 = the leftmost) or X,Y (a pixel), got {text!r}")


def scan_frame_indices(frame_count: int, fps: float) -> list[int]:
    """Up to SCAN_FRAMES evenly stepped indices (within the captured frames) over the first
    SCAN_SECONDS (evenly stepped, so the video is decoded once up to the last of them)."""
    n = max(1, min(frame_count, int(round(SCAN_SECONDS * fps))))
    k = min(SCAN_FRAMES, n)
    step = max(1, (n - 1) // max(k - 1, 1))
    return [i * step for i in range(k)]


def people_in_frame(
    detect, frame_rgb: np.ndarray, max_people: int = MAX_PEOPLE, tiles: bool = True
) -> list[np.ndarray]:
    """The boxes (4,) px of up to ``max_people`` people in one RGB frame: ``detect(frame) ->
    (keypoints (15, 2), conf (15,)) or None`` (a still-image pose detector) runs again and again,
    each person found painted over (their box, widened by 15 %, filled with the frame's median
    colour) before the next try; with ``tiles``, then in four overlapping tiles of 60 % of the
    frame, for people too small for the detector's view of the whole frame."""
    image = np.array(frame_rgb, copy=True)
    fill = np.median(image.reshape(-1, image.shape[-1]), axis=0).astype(image.dtype)
    h, w = image.shape[:2]
    boxes: list[np.ndarray] = []

    def paint(box):
        pad = 0.15 * (box[2:] - box[:2]) + 10
        x0, y0 = np.clip(box[:2] - pad, 0, [w, h]).astype(int)
        x1, y1 = np.clip(box[2:] + pad, 0, [w, h]).astype(int)
        image[y0:y1, x0:x1] = fill

    def search(x0: int, y0: int, x1: int, y1: int) -> None:
        while len(boxes) < max_people:
            found = detect(np.ascontiguousarray(image[y0:y1, x0:x1]))
            box = None if found is None else bounding_box(*found)
            if box is None:
                return
            box = box + np.array([x0, y0, x0, y0], float)
            if any(box_iou(box, b) > 0.5 for b in boxes):
                return
            boxes.append(box)
            paint(box)

    search(0, 0, w, h)
    if tiles:  # people too small for the detector's whole-frame view: four overlapping 60 % tiles
        tw, th = int(0.6 * w), int(0.6 * h)
        for x0, y0 in ((0, 0), (w - tw, 0), (0, h - th), (w - tw, h - th)):
            search(x0, y0, x0 + tw, y0 + th)
    return boxes


def match_people(per_frame: list[tuple[int, list[np.ndarray]]], min_iou: float = 0.3) -> list[Person]:
    """People from each scanned frame's boxes [(frame index, boxes)], in frame order: a box joins
    the person whose latest box it overlaps most (IoU >= ``min_iou``), else starts a new one.
    Returned left to right by their first box's centre."""
    tracks: list[dict] = []
    for frame, boxes in per_frame:
        taken: set[int] = set()
        for box in boxes:
            scores = [(box_iou(box, tr["last"]), k) for k, tr in enumerate(tracks) if k not in taken]
            best = max(scores, default=(0.0, -1))
            if best[0] >= min_iou:
                tr = tracks[best[1]]
                tr["last"] = box
                tr["areas"].append(float(np.prod(box[2:] - box[:2])))
                taken.add(best[1])
            else:
                tracks.append({"first": box, "frame": frame, "last": box, "areas": [float(np.prod(box[2:] - box[:2]))]})
                taken.add(len(tracks) - 1)
    people = [Person(np.asarray(t["first"], float), int(t["frame"]), float(np.mean(t["areas"]))) for t in tracks]
    return sorted(people, key=lambda p: float(p.centre[0]))


def choose_person(people: list[Person], spec: str, image_size: tuple[int, int]) -> int:
    """The index into ``people`` (left to right) that ``--person`` ``spec`` picks; ValueError for
    a person index that does not exist, a pixel outside the frame or nobody found."""
    choice = parse_person(spec)
    if not people:
        raise ValueError("nobody was found in the clip's first second to choose from")
    w, h = image_size
    if choice == "largest":
        return int(np.argmax([p.area for p in people]))
    if choice == "center":
        centre = np.array([w / 2, h / 2])
        return int(np.argmin([np.linalg.norm(p.centre - centre) for p in people]))
    if isinstance(choice, int):
        if choice > len(people):
            found = f"1-{len(people)}" if len(people) > 1 else "1"
            raise ValueError(
                f"--person {choice}: there is no person {choice}; {len(people)} found in the first second ({found}, "
                "from the left)"
            )
        return choice - 1
    x, y = choice
    if not (0 <= x < w and 0 <= y < h):
        raise ValueError(f"--person {x:g},{y:g} is outside the {w}x{h} frame")
    pixel = np.array([x, y])
    gaps = [float(np.linalg.norm(np.maximum(np.maximum(p.box[:2] - pixel, pixel - p.box[2:]), 0.0))) for p in people]
    return int(np.argmin(gaps))


def identity_switches(
    keypoints: np.ndarray, confidence: np.ndarray, max_gap: int = 3, max_scale_gap: int = 15
) -> np.ndarray:
    """Frame indices (within the track) where the tracked person seems to become someone else:
    from one seen frame to the next, the torso jumps more than SWITCH_JUMP torso lengths per
    frame (at most ``max_gap`` frames apart), or changes length by more than SWITCH_SCALE x (at
    most ``max_scale_gap`` frames apart: nobody doubles in size in half a second, but someone
    nearer who hid them for a few frames does). keypoints (T, 15, 2) px, confidence (T, 15)."""
    centre, length = torso_boxes(np.asarray(keypoints, float), np.asarray(confidence, float))
    seen = np.flatnonzero(np.isfinite(length) & (length > 1.0))
    out = []
    for a, b in zip(seen[:-1], seen[1:], strict=False):
        if b - a > max(max_gap, max_scale_gap):
            continue
        scale = length[b] / length[a]
        jump = np.linalg.norm(centre[b] - centre[a]) / max(length[a], length[b])
        jumped = b - a <= max_gap and jump > SWITCH_JUMP * (b - a)
        if jumped or not (1 / SWITCH_SCALE <= scale <= SWITCH_SCALE):
            out.append(int(b))
    return np.array(out, dtype=int)
