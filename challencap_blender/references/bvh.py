"""BVH files (a user's Vicon / Rokoko / Mixamo / CMU library) as reference joint positions.

A small parser of the HIERARCHY / MOTION format (any channel order, positions on any joint, End
Sites) and forward kinematics. The capture skeleton's limbs are found by the file's naming
convention, or else its hierarchy (mocap_names.py); pelvis, neck and spine are derived from them
as in core/model/body.py.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.model.skeleton import JOINT_INDEX, NUM_JOINTS, _axis_rotmats
from .mocap_names import SkeletonMap, skeleton_map

_UP = {"y": np.eye(3), "z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])}  # file axes -> Y up


@dataclass
class BvhMotion:
    """Joint positions (T, J, 3) of every BVH joint (Y up, metres), names, parents, fps, and
    the rest pose's joint positions (J, 3) (the hierarchy's offsets, same axes and units)."""

    names: list[str]
    parents: list[int]
    positions: np.ndarray
    fps: float
    rest: np.ndarray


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
    # a joint's name is the rest of its line (3ds Max writes "JOINT Bip01 L Thigh"): spaces kept as \x00
    head = re.sub(r"(?m)^(\s*(?:ROOT|JOINT)\s+)([^{\n]*?)[ \t]*(\{?)[ \t]*$",
                  lambda m: m.group(1) + m.group(2).replace(" ", "\x00") + " " + m.group(3), head)  # fmt: skip
    names, parents, offsets, channels = _hierarchy(re.findall(r"[^\s{}]+|[{}]", head.split("HIERARCHY", 1)[1]))
    names = [n.replace("\x00", " ") for n in names]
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
    rest = np.zeros_like(offsets)
    for j, p in enumerate(parents):
        rest[j] = offsets[j] + (rest[p] if p >= 0 else 0.0)
    return BvhMotion(names, parents, (pos * scale) @ R.T, 1.0 / float(time_m.group(1)), (rest * scale) @ R.T)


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
    """(T, 15, 3) capture joints and (T, 15) confidence (1: every joint, the limbs found by
    skeleton_map, the pelvis, spine and neck derived); ValueError when the file has no humanoid
    skeleton."""
    return capture_joints_of(bvh.positions, skeleton_map(bvh.names, bvh.parents, bvh.rest))


def capture_joints_of(positions: np.ndarray, found: SkeletonMap) -> tuple[np.ndarray, np.ndarray]:
    """(T, 15, 3) capture joints and (T, 15) confidence from a mocap skeleton's joint positions
    (T, J, 3) and its SkeletonMap: the limbs as found, the pelvis between the hips, the neck
    between the shoulders, the spine halfway (core/model/body.py's definitions)."""
    J = JOINT_INDEX
    out = np.zeros((len(positions), NUM_JOINTS, 3))
    for joint, index in found.joints.items():
        out[:, J[joint]] = positions[:, index]
    out[:, J["pelvis"]] = 0.5 * (out[:, J["l_hip"]] + out[:, J["r_hip"]])
    out[:, J["neck"]] = 0.5 * (out[:, J["l_shoulder"]] + out[:, J["r_shoulder"]])
    out[:, J["spine"]] = 0.5 * (out[:, J["pelvis"]] + out[:, J["neck"]])
    return out, np.ones(out.shape[:2])


#: the capture joints' names in the BVH files save_bvh writes (Mixamo's / CMU's naming)
BVH_NAMES = {"pelvis": "Hips", "spine": "Spine", "neck": "Neck", "l_shoulder": "LeftArm", "l_elbow": "LeftForeArm",
             "l_wrist": "LeftHand", "r_shoulder": "RightArm", "r_elbow": "RightForeArm", "r_wrist": "RightHand",
             "l_hip": "LeftUpLeg", "l_knee": "LeftLeg", "l_ankle": "LeftFoot", "r_hip": "RightUpLeg",
             "r_knee": "RightLeg", "r_ankle": "RightFoot"}  # fmt: skip


def save_bvh(path: str | Path, skeleton, quats: np.ndarray, root_t: np.ndarray, fps: float) -> Path:
    """Write a motion of the capture skeleton (quats (T, 15, 4) wxyz local rotations, root_t
    (T, 3) m, Y up) as a BVH file (cm, Y up, ZXY Euler channels, BVH_NAMES) that load_bvh reads
    back to the same joint positions; atomically."""
    from scipy.spatial.transform import Rotation

    from ..core.model.skeleton import JOINT_NAMES, PARENTS
    from ..core.util.files import atomic_write_text

    quats, root_t = np.asarray(quats, float), np.asarray(root_t, float)
    T = len(quats)
    euler = Rotation.from_quat(quats.reshape(-1, 4)[:, [1, 2, 3, 0]]).as_euler("ZXY", degrees=True).reshape(T, -1, 3)
    offsets = skeleton.offsets * 100.0
    lines, order = ["HIERARCHY"], []  # order: the joints in the file's channel order

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        order.append(j)
        lines.extend([f"{pad}{'ROOT' if j == 0 else 'JOINT'} {BVH_NAMES[JOINT_NAMES[j]]}", f"{pad}{{",
                      f"{pad}  OFFSET {' '.join(f'{v:.5f}' for v in (offsets[j] if j else np.zeros(3)))}"])  # fmt: skip
        position = "Xposition Yposition Zposition " if j == 0 else ""
        lines.append(f"{pad}  CHANNELS {6 if j == 0 else 3} {position}Zrotation Xrotation Yrotation")
        children = [c for c in range(len(PARENTS)) if PARENTS[c] == j]
        for c in children:
            emit(c, depth + 1)
        if not children:  # a leaf's End Site: a tenth of its bone further on
            tip = 0.1 * offsets[j]
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {' '.join(f'{v:.5f}' for v in tip)}",
                          f"{pad}  }}"])  # fmt: skip
        lines.append(f"{pad}}}")

    emit(0, 0)
    lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / fps:.8f}"]
    for t in range(T):
        values = [*(root_t[t] * 100.0), *euler[t, 0]] + [v for j in order[1:] for v in euler[t, j]]
        lines.append(" ".join(f"{v:.5f}" for v in values))
    return atomic_write_text(Path(path), "\n".join(lines) + "\n")
