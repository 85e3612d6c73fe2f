"""BVH files (a user's Vicon / Rokoko / Mixamo / CMU library) as reference joint positions.

A small parser of the HIERARCHY / MOTION format (any channel order, positions on any joint, End
Sites) and forward kinematics. Joints are matched to the capture skeleton by name (BVH_ALIASES:
Mixamo/CMU/Rokoko conventions and this add-on's own bone names); pelvis, neck and spine are
derived as in core/model/body.py when the file lacks them. Joints no alias matches are reported as
missing (confidence 0), and stay at rest when retargeted.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.model.skeleton import JOINT_INDEX, NUM_JOINTS, _axis_rotmats

BVH_ALIASES = {
    "pelvis": ("hips", "pelvis", "hip", "root"),
    "l_shoulder": ("leftarm", "upper_arm.l", "leftupperarm", "l_upperarm", "lshoulder"),
    "l_elbow": ("leftforearm", "forearm.l", "leftlowerarm", "l_forearm", "lelbow"),
    "l_wrist": ("lefthand", "hand.l", "l_hand", "lwrist"),
    "r_shoulder": ("rightarm", "upper_arm.r", "rightupperarm", "r_upperarm", "rshoulder"),
    "r_elbow": ("rightforearm", "forearm.r", "rightlowerarm", "r_forearm", "relbow"),
    "r_wrist": ("righthand", "hand.r", "r_hand", "rwrist"),
    "l_hip": ("leftupleg", "thigh.l", "leftupperleg", "leftthigh", "l_thigh", "lhip"),
    "l_knee": ("leftleg", "shin.l", "leftlowerleg", "leftshin", "l_calf", "lknee"),
    "l_ankle": ("leftfoot", "foot.l", "l_foot", "lankle"),
    "r_hip": ("rightupleg", "thigh.r", "rightupperleg", "rightthigh", "r_thigh", "rhip"),
    "r_knee": ("rightleg", "shin.r", "rightlowerleg", "rightshin", "r_calf", "rknee"),
    "r_ankle": ("rightfoot", "foot.r", "r_foot", "rankle"),
}
_UP = {"y": np.eye(3), "z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])}  # file axes -> Y up


@dataclass
class BvhMotion:
    """Joint positions (T, J, 3) of every BVH joint (Y up, metres), names, parents, fps."""

    names: list[str]
    parents: list[int]
    positions: np.ndarray
    fps: float


def load_bvh(path: str | Path, scale: float | None = None, up: str = "y") -> BvhMotion:
    """Parse a BVH file and run its forward kinematics. ``scale`` converts file units to
    metres (default: from the hips' rest height, cm when it is above 3 units); ``up`` is the
    file's up axis ('y', the BVH convention, or 'z' as Blender writes it). A malformed file is a
    ValueError naming it."""
    try:
        return _load_bvh(path, scale, up)
    except (IndexError, KeyError, TypeError, ZeroDivisionError) as exc:  # a hierarchy or motion cut short
        raise ValueError(f"{path}: not a readable BVH file (malformed: {type(exc).__name__} {exc})") from None


def _load_bvh(path: str | Path, scale: float | None, up: str) -> BvhMotion:
    text = Path(path).read_text(errors="replace")
    if "HIERARCHY" not in text or "MOTION" not in text:
        raise ValueError(f"{path}: not a BVH file (no HIERARCHY / MOTION sections)")
    head, motion = text.split("MOTION", 1)
    names, parents, offsets, channels = _hierarchy(re.findall(r"[^\s{}]+|[{}]", head.split("HIERARCHY", 1)[1]))
    if not names:
        raise ValueError(f"{path}: the BVH hierarchy has no joints")
    frames_m = re.search(r"Frames:\s*(\d+)", motion)
    time_m = re.search(r"Frame Time:\s*([0-9.eE+-]+)", motion)
    if not frames_m or not time_m:
        raise ValueError(f"{path}: the MOTION section lacks 'Frames:' or 'Frame Time:'")
    body = motion[time_m.end() :]
    values = np.array(body.split(), dtype=np.float64)
    width = sum(len(c) for c in channels)
    T = int(frames_m.group(1))
    if width == 0 or values.size < T * width:
        raise ValueError(f"{path}: {values.size} motion values, {T} frames x {width} channels expected")
    values = values[: T * width].reshape(T, width)
    offsets = np.array(offsets)
    if scale is None:
        rest_height = np.abs(offsets[[j for j in range(len(names)) if parents[j] >= 0], :]).sum(0).max()
        scale = 0.01 if rest_height > 3.0 else 1.0
    pos = _joint_positions(parents, offsets, channels, values)
    R = _UP[up]
    return BvhMotion(names, parents, (pos * scale) @ R.T, 1.0 / float(time_m.group(1)))


def _hierarchy(tokens: list[str]) -> tuple[list[str], list[int], list[np.ndarray], list[list[str]]]:
    """The joints of a BVH HIERARCHY's tokens: (names, parent indices (-1: a root), offsets (3,),
    channel names, lower case); End Sites are parsed for their braces, not kept."""
    names, parents, offsets, channels = [], [], [], []
    stack, i, pending = [], 0, None
    while i < len(tokens):
        tok = tokens[i]
        if tok in ("ROOT", "JOINT", "End"):
            pending = tokens[i + 1] if tok != "End" else None
            i += 2
            continue
        if tok == "{":
            if pending is not None:
                names.append(pending)
                parents.append(stack[-1] if stack else -1)
                offsets.append(np.zeros(3))
                channels.append([])
            stack.append(len(names) - 1 if pending is not None else None)
            pending = None
        elif tok == "}":
            stack.pop()
        elif tok == "OFFSET":
            if stack and stack[-1] is not None:
                offsets[stack[-1]] = np.array([float(v) for v in tokens[i + 1 : i + 4]])
            i += 3
        elif tok == "CHANNELS":
            n = int(tokens[i + 1])
            channels[stack[-1]] = [c.lower() for c in tokens[i + 2 : i + 2 + n]]
            i += 1 + n
        i += 1
    return names, parents, offsets, channels


def _joint_positions(parents: list[int], offsets: np.ndarray, channels: list[list[str]], values: np.ndarray):
    """Every joint's position (T, J, 3), in the file's units and axes, from the channels' values (T, C)."""
    T, J = len(values), len(parents)
    glob = np.empty((T, J, 3, 3))
    pos = np.empty((T, J, 3))
    col = 0
    for j, chans in enumerate(channels):
        local = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        translation = np.broadcast_to(offsets[j], (T, 3)).copy()
        for c in chans:
            v = values[:, col]
            col += 1
            axis = "xyz".index(c[0])
            if c.endswith("rotation"):
                local = local @ _axis_rotmats(np.radians(v), axis)
            elif c.endswith("position"):
                translation[:, axis] = v
        p = parents[j]
        if p < 0:
            glob[:, j], pos[:, j] = local, translation
        else:
            glob[:, j] = glob[:, p] @ local
            pos[:, j] = pos[:, p] + (glob[:, p] @ translation[..., None])[..., 0]
    return pos


def to_capture_joints(bvh: BvhMotion) -> tuple[np.ndarray, np.ndarray]:
    """(T, 15, 3) capture joints and (T, 15) confidence (0 for joints the file lacks)."""
    lookup = {re.sub(r"^.*:", "", n).lower(): i for i, n in enumerate(bvh.names)}  # drop "mixamorig:"
    T = len(bvh.positions)
    out = np.zeros((T, NUM_JOINTS, 3))
    conf = np.zeros((T, NUM_JOINTS))
    for joint, aliases in BVH_ALIASES.items():
        for alias in aliases:
            if alias in lookup:
                out[:, JOINT_INDEX[joint]] = bvh.positions[:, lookup[alias]]
                conf[:, JOINT_INDEX[joint]] = 1.0
                break
    J = JOINT_INDEX
    if conf[0, J["l_hip"]] and conf[0, J["r_hip"]]:
        out[:, J["pelvis"]] = 0.5 * (out[:, J["l_hip"]] + out[:, J["r_hip"]])
        conf[:, J["pelvis"]] = 1.0
    if conf[0, J["l_shoulder"]] and conf[0, J["r_shoulder"]]:
        out[:, J["neck"]] = 0.5 * (out[:, J["l_shoulder"]] + out[:, J["r_shoulder"]])
        conf[:, J["neck"]] = 1.0
    if conf[0, J["pelvis"]] and conf[0, J["neck"]]:
        out[:, J["spine"]] = 0.5 * (out[:, J["pelvis"]] + out[:, J["neck"]])
        conf[:, J["spine"]] = 1.0
    if not conf[0].any():
        raise ValueError("no BVH joint name matches the capture skeleton (see BVH_ALIASES)")
    return out, conf
