"""DeepMimic humanoid clips (the 15 real mocap clips shipped in pybullet_data/data/motions).

A clip is JSON with ``"Frames"``: per frame 44 numbers - duration (s), root position (3, m),
root rotation (wxyz), then local rotations of chest, neck, right hip (wxyz), right knee (1 angle),
right ankle, right shoulder (wxyz), right elbow (1), left hip, left knee, left ankle, left
shoulder, left elbow. The humanoid is Y up, faces +X, its right side is +Z; its rest pose has
the arms hanging down. Bone offsets are those of pybullet's humanoid.urdf (at 1/4 scale, the
scale pybullet's DeepMimic environment loads it with).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.model.skeleton import _axis_rotmats, quat_to_rotmat

#: joint -> (parent, rest offset from the parent in metres, humanoid frame)
SKELETON = {
    "root": (None, (0.0, 0.0, 0.0)),
    "chest": ("root", (0.0, 0.236151, 0.0)),
    "neck": ("chest", (0.0, 0.223894, 0.0)),
    "right_hip": ("root", (0.0, 0.0, 0.084887)),
    "right_knee": ("right_hip", (0.0, -0.421546, 0.0)),
    "right_ankle": ("right_knee", (0.0, -0.40987, 0.0)),
    "right_shoulder": ("chest", (-0.02405, 0.2435, 0.18311)),
    "right_elbow": ("right_shoulder", (0.0, -0.274788, 0.0)),
    "right_wrist": ("right_elbow", (0.0, -0.258947, 0.0)),
    "left_hip": ("root", (0.0, 0.0, -0.084887)),
    "left_knee": ("left_hip", (0.0, -0.421546, 0.0)),
    "left_ankle": ("left_knee", (0.0, -0.40987, 0.0)),
    "left_shoulder": ("chest", (-0.02405, 0.2435, -0.18311)),
    "left_elbow": ("left_shoulder", (0.0, -0.274788, 0.0)),
    "left_wrist": ("left_elbow", (0.0, -0.258947, 0.0)),
}
#: the frame layout after the duration: (joint, number of values)
LAYOUT = (
    ("root_pos", 3),
    ("root", 4),
    ("chest", 4),
    ("neck", 4),
    ("right_hip", 4),
    ("right_knee", 1),
    ("right_ankle", 4),
    ("right_shoulder", 4),
    ("right_elbow", 1),
    ("left_hip", 4),
    ("left_knee", 1),
    ("left_ankle", 4),
    ("left_shoulder", 4),
    ("left_elbow", 1),
)
#: the humanoid's axes (x forward, y up, z right) -> the body frame (x left, y up, z forward)
TO_BODY_FRAME = np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])
CLIPS = (
    "backflip",
    "cartwheel",
    "crawl",
    "dance_a",
    "dance_b",
    "getup_facedown",
    "getup_faceup",
    "jump",
    "kick",
    "punch",
    "roll",
    "run",
    "spin",
    "spinkick",
    "walk",
)


@dataclass
class Clip:
    """A DeepMimic clip: joint positions (T, 15 source joints, 3) in the body-frame axes (Y up),
    metres, the source joint names, and the frame rate."""

    name: str
    positions: np.ndarray
    joint_names: tuple[str, ...]
    fps: float


def clip_dir() -> Path:
    """pybullet_data's motion folder (the dev/bench data package)."""
    try:
        import pybullet_data
    except ImportError:
        raise FileNotFoundError("the DeepMimic clips need the pybullet data package: run scripts/setup.sh") from None
    return Path(pybullet_data.getDataPath()) / "data" / "motions"


def clip_path(name: str) -> Path:
    if name not in CLIPS:
        raise ValueError(f"unknown DeepMimic clip {name!r}; there are {', '.join(CLIPS)}")
    return clip_dir() / f"humanoid3d_{name}.txt"


def load_clip(path_or_name: str | Path) -> Clip:
    """Read a clip (a name from CLIPS or a path) and run its forward kinematics."""
    path = clip_path(str(path_or_name)) if str(path_or_name) in CLIPS else Path(path_or_name)
    try:
        frames = np.asarray(json.loads(path.read_text())["Frames"], dtype=np.float64)
    except (OSError, KeyError, TypeError, json.JSONDecodeError, ValueError) as exc:  # TypeError: not a JSON object
        raise ValueError(f"{path}: not a DeepMimic motion file ({exc})") from None
    if frames.ndim != 2 or frames.shape[1] != 44 or len(frames) == 0:
        raise ValueError(f"{path}: frames must have 44 values (the humanoid's), got {frames.shape}")
    if not np.isfinite(frames).all() or not np.median(frames[:, 0]) > 0:  # (the last frame's may be 0)
        raise ValueError(f"{path}: frames must be finite, with positive frame durations")
    fps = 1.0 / float(np.median(frames[:, 0]))
    values, col = {}, 1
    for name, n in LAYOUT:
        values[name] = frames[:, col : col + n]
        col += n
    T = len(frames)
    rot, pos = {}, {}
    for joint, (parent, offset) in SKELETON.items():
        if joint == "root":
            rot[joint] = quat_to_rotmat(values["root"])
            pos[joint] = values["root_pos"]
            continue
        if joint.endswith(("knee", "elbow")):  # revolute about the humanoid's z (lateral) axis
            local = _axis_rotmats(values[joint][:, 0], 2)
        elif joint in values:
            local = quat_to_rotmat(values[joint])
        else:  # wrists are fixed
            local = np.broadcast_to(np.eye(3), (T, 3, 3))
        pos[joint] = pos[parent] + (rot[parent] @ np.asarray(offset))
        rot[joint] = rot[parent] @ local
    names = tuple(SKELETON)
    positions = np.stack([pos[n] for n in names], axis=1) @ TO_BODY_FRAME.T
    return Clip(path.stem.replace("humanoid3d_", ""), positions, names, fps)


def to_capture_joints(clip: Clip) -> np.ndarray:
    """(T, 15, 3) the capture skeleton's joint positions as the source defines them (pelvis =
    root = mid-hips, neck = mid-shoulders, spine = mid pelvis-neck; see core/model/body.py)."""
    from ..core.model.skeleton import JOINT_INDEX, NUM_JOINTS

    src = {n: clip.positions[:, i] for i, n in enumerate(clip.joint_names)}
    out = np.zeros((len(clip.positions), NUM_JOINTS, 3))
    for ours, theirs in (
        ("l_shoulder", "left_shoulder"),
        ("l_elbow", "left_elbow"),
        ("l_wrist", "left_wrist"),
        ("r_shoulder", "right_shoulder"),
        ("r_elbow", "right_elbow"),
        ("r_wrist", "right_wrist"),
        ("l_hip", "left_hip"),
        ("l_knee", "left_knee"),
        ("l_ankle", "left_ankle"),
        ("r_hip", "right_hip"),
        ("r_knee", "right_knee"),
        ("r_ankle", "right_ankle"),
    ):
        out[:, JOINT_INDEX[ours]] = src[theirs]
    out[:, JOINT_INDEX["pelvis"]] = 0.5 * (src["left_hip"] + src["right_hip"])
    out[:, JOINT_INDEX["neck"]] = 0.5 * (src["left_shoulder"] + src["right_shoulder"])
    out[:, JOINT_INDEX["spine"]] = 0.5 * (out[:, JOINT_INDEX["pelvis"]] + out[:, JOINT_INDEX["neck"]])
    return out
