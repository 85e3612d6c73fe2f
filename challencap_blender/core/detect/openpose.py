"""OpenPose BODY_25 per-frame JSON folders as capture keypoints (15 joints, px + confidence):
read (``load_openpose``, ``openpose_people`` for the person scan) and written (``save_openpose``).
The mapping to the capture joints is keypoints.py's: OpenPose's MidHip and Neck are measured."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ..model.skeleton import JOINT_INDEX, NUM_JOINTS
from .keypoints import SubjectTracker, bounding_box, from_landmarks

BODY25 = {
    "neck": 1,
    "r_shoulder": 2,
    "r_elbow": 3,
    "r_wrist": 4,
    "l_shoulder": 5,
    "l_elbow": 6,
    "l_wrist": 7,
    "pelvis": 8,
    "r_hip": 9,
    "r_knee": 10,
    "r_ankle": 11,
    "l_hip": 12,
    "l_knee": 13,
    "l_ankle": 14,
}


_FRAME_NUMBER = re.compile(r"(\d+)(?=_keypoints\.json$)")


def _openpose_files(folder: Path) -> dict[int, Path]:
    """Frame number -> file. OpenPose names files ``<name>_<frame:012d>_keypoints.json``; for
    other names the sorted position is the frame number."""
    if not folder.is_dir():
        raise FileNotFoundError(f"OpenPose keypoint folder not found: {folder}")
    files = sorted(folder.glob("*.json"))
    if not files:
        raise ValueError(f"{folder}: no OpenPose *.json files")
    numbers = [_FRAME_NUMBER.search(p.name) for p in files]
    if all(numbers) and len({int(m.group(1)) for m in numbers}) == len(files):
        return dict(sorted((int(m.group(1)), p) for m, p in zip(numbers, files, strict=False)))
    return dict(enumerate(files))


def _read_people(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    try:
        people = json.loads(path.read_text()).get("people", [])
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as exc:
        raise ValueError(f"{path}: not an OpenPose JSON file ({exc})") from None
    out = []
    for person in people:
        flat = np.asarray(person.get("pose_keypoints_2d", []), dtype=np.float64)
        if flat.size < 75:
            if flat.size:
                raise ValueError(f"{path}: pose_keypoints_2d has {flat.size} numbers, BODY_25 needs 75")
            continue
        arr = flat[:75].reshape(25, 3).copy()
        arr[~np.isfinite(arr).all(axis=1)] = 0.0  # a NaN or inf coordinate or score: not detected
        kp, conf = from_landmarks(arr[:, :2], arr[:, 2], BODY25, have_pelvis=True, have_neck=True)
        out.append((kp, conf))
    return out


def openpose_people(folder: str | Path, frames: range, scan: list[int]) -> list[tuple[int, list[np.ndarray]]]:
    """[(index within ``frames``, the boxes of the people in that frame's file)] for the frame
    indices ``scan`` (core.detect.people.match_people's input)."""
    by_frame = _openpose_files(Path(folder))
    out = []
    for i in scan:
        frame = frames[i]
        people = _read_people(by_frame[frame]) if frame in by_frame else []
        out.append((i, [b for b in (bounding_box(kp, c) for kp, c in people) if b is not None]))
    return out


def load_openpose(
    folder: str | Path, frames: range | None = None, subject_box: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """An OpenPose BODY_25 JSON folder (one ``*_keypoints.json`` per frame) -> keypoints
    (T, 15, 2) px, conf (T, 15) for the video frames ``frames`` (default: every file). Files are
    matched to frames by the frame number in their name (OpenPose's own naming), else by order;
    a frame without a file has nobody in it. The main subject is kept when several people are
    in a frame (``subject_box``: the chosen person's first box, core/detect/people.py)."""
    by_frame = _openpose_files(Path(folder))
    wanted = list(frames) if frames is not None else list(by_frame)
    if not any(f in by_frame for f in wanted):
        raise ValueError(
            f"{folder}: no keypoint file for frames {wanted[0]}..{wanted[-1]} "
            f"(files cover {min(by_frame)}..{max(by_frame)})"
        )
    tracker = SubjectTracker()
    if subject_box is not None:
        tracker.last_box, tracker.keep = np.asarray(subject_box, float), True
    kp = np.zeros((len(wanted), NUM_JOINTS, 2))
    conf = np.zeros((len(wanted), NUM_JOINTS))
    for t, frame in enumerate(wanted):
        people = _read_people(by_frame[frame]) if frame in by_frame else []
        pick = tracker.choose(people)
        if pick is not None:
            kp[t], conf[t] = people[pick]
    return kp, conf


def save_openpose(
    folder: str | Path,
    people_per_frame: list[list[tuple[np.ndarray, np.ndarray]]],
    stem: str = "frame",
    first_frame: int = 0,
) -> list[Path]:
    """Write BODY_25 JSON files (``{stem}_{frame:012d}_keypoints.json``, frames numbered from
    ``first_frame``) for lists of (keypoints (15, 2), conf (15,)) people per frame; joints
    BODY_25 has but the capture skeleton lacks (face, feet) are written as 0."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for t, people in enumerate(people_per_frame):
        entries = []
        for kp, conf in people:
            arr = np.zeros((25, 3))
            for joint, i in BODY25.items():
                arr[i] = (*kp[JOINT_INDEX[joint]], conf[JOINT_INDEX[joint]])
            entries.append({"person_id": [-1], "pose_keypoints_2d": arr.ravel().round(4).tolist()})
        path = folder / f"{stem}_{first_frame + t:012d}_keypoints.json"
        path.write_text(json.dumps({"version": 1.3, "people": entries}))
        paths.append(path)
    return paths
