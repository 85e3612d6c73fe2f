"""C3D marker files (Vicon, Qualisys, Motion Analysis, OpenCap exports) as capture joints.

Read with the ``c3d`` package (py-c3d: pure Python, MIT, any NumPy). A C3D file holds labelled
3D points, no hierarchy; its points become the capture skeleton's joints in one of two ways:

- **named joint centres** (a solver's or a markerless system's output: ``LHJC``/``LKJC``/...,
  ``LeftUpLeg``/..., ``l_hip``/..., ``LHip``/``LKnee``/...): mocap_names.CONVENTIONS' tables and
  JOINT_CENTRE_NAMES;
- **Plug-in Gait's full-body marker set** (Vicon's and most labs' default): the hip joint
  centres from the pelvis markers by Harrington et al. (2007)'s regression, the shoulders,
  elbows, knees and ankles at their lateral markers, each wrist between its two bar markers. A
  marker sits on the skin a few centimetres from its joint centre, so the limbs keep their motion
  (what an unpaired reference teaches) but not their exact length.

Points the file marks invalid (a negative residual) are gaps; gaps of up to MAX_GAP_S are
interpolated, longer ones leave the joint's confidence 0 there. The vertical is the file's own
(POINT:Y_SCREEN '+Z' or '+Y'), else the axis the body stands along.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.model.skeleton import JOINT_INDEX, NUM_JOINTS
from .mocap_names import CONVENTIONS, LIMB_JOINTS, normalize_name

#: the longest gap (s) in a point's track filled by interpolation
MAX_GAP_S = 0.25
#: joint-centre labels of solvers and markerless systems, {side} 'L'/'R' (then 'Left'/'Right', 'l'/'r')
JOINT_CENTRE_NAMES = {
    "shoulder": ("{s}SJC", "{s}Shoulder", "{s}_shoulder", "{s}GH", "{s}ShoulderJC"),
    "elbow": ("{s}EJC", "{s}Elbow", "{s}_elbow", "{s}ElbowJC"),
    "wrist": ("{s}WJC", "{s}Wrist", "{s}_wrist", "{s}WristJC"),
    "hip": ("{s}HJC", "{s}Hip", "{s}_hip", "{s}HipJC"),
    "knee": ("{s}KJC", "{s}Knee", "{s}_knee", "{s}KneeJC"),
    "ankle": ("{s}AJC", "{s}Ankle", "{s}_ankle", "{s}AnkleJC"),
}
#: Plug-in Gait's markers used: the pelvis (hips), and each limb joint's lateral marker
PLUG_IN_GAIT = {"shoulder": "{s}SHO", "elbow": "{s}ELB", "knee": "{s}KNE", "ankle": "{s}ANK"}
PIG_PELVIS = ("LASI", "RASI", "LPSI", "RPSI")


@dataclass
class C3dPoints:
    """A C3D file's labelled points: labels (M,), positions (T, M, 3) in metres in the file's
    axes (NaN where invalid), the point rate (Hz) and the file's up axis (0-2, or None)."""

    labels: list[str]
    positions: np.ndarray
    fps: float
    up: int | None


def load_c3d(path: str | Path) -> C3dPoints:
    """Read a C3D file's points (c3d.Reader); ValueError naming the file when it is not one."""
    import struct
    import warnings

    import c3d

    path = Path(path)
    try:
        with path.open("rb") as handle, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "No analog data found in file": marker files need none
            reader = c3d.Reader(handle)
            labels = [str(label).strip() for label in reader.point_labels]
            frames = [points[:, :4].copy() for _, points, _ in reader.read_frames()]
            units = _parameter(reader, "POINT:UNITS") or "mm"
            screen_y = (_parameter(reader, "POINT:Y_SCREEN") or "").upper()
            fps = float(reader.point_rate)
    except (ValueError, AssertionError, OSError, EOFError, KeyError, IndexError, TypeError, struct.error) as exc:
        raise ValueError(f"{path}: not a readable C3D file ({type(exc).__name__}: {exc})") from None
    if not frames or not labels:
        raise ValueError(f"{path}: the C3D file has no 3D points")
    data = np.stack(frames)  # (T, M, 4) x, y, z, residual
    positions = np.where(data[..., 3:4] >= 0, data[..., :3], np.nan)
    positions *= {"mm": 1e-3, "cm": 1e-2, "m": 1.0}.get(units.strip().lower(), 1e-3)
    up = "XYZ".index(screen_y[-1]) if screen_y[-1:] in ("X", "Y", "Z") else None
    return C3dPoints(labels, positions, fps, up)


def _parameter(reader, name: str) -> str | None:
    param = reader.get(name)
    if param is None:
        return None
    try:
        return str(param.string_value).strip()
    except (ValueError, AttributeError, UnicodeDecodeError):
        return None


def c3d_capture_joints(points: C3dPoints, name: str = "") -> tuple[np.ndarray, np.ndarray, str]:
    """The capture joints (T, 15, 3) (Y up, metres), their confidence (T, 15) (0 where a long
    gap leaves a joint unknown) and how they were found; ValueError when the labels are neither
    named joint centres nor Plug-in Gait's markers."""
    lookup = {normalize_name(label): i for i, label in reversed(list(enumerate(points.labels)))}
    tracks = _fill_gaps(points.positions, int(round(MAX_GAP_S * points.fps)))
    limbs, method = _named_centres(lookup, tracks), "named joint centres"
    if limbs is None:
        limbs, method = _plug_in_gait(lookup, tracks), "Plug-in Gait markers"
    if limbs is None:
        shown = ", ".join(points.labels[:12]) + (", ..." if len(points.labels) > 12 else "")
        raise ValueError(f"{name or 'the C3D file'}: no humanoid skeleton: its points ({shown}) are neither "
                         f"named joint centres nor Plug-in Gait's markers")  # fmt: skip
    joints = np.zeros((len(tracks), NUM_JOINTS, 3))
    for joint, track in limbs.items():
        joints[:, JOINT_INDEX[joint]] = track
    J = JOINT_INDEX
    joints[:, J["pelvis"]] = 0.5 * (joints[:, J["l_hip"]] + joints[:, J["r_hip"]])
    joints[:, J["neck"]] = 0.5 * (joints[:, J["l_shoulder"]] + joints[:, J["r_shoulder"]])
    joints[:, J["spine"]] = 0.5 * (joints[:, J["pelvis"]] + joints[:, J["neck"]])
    joints = joints @ _to_y_up(joints, points.up).T
    conf = np.isfinite(joints).all(-1).astype(float)
    return np.nan_to_num(joints), conf, method


def _named_centres(lookup: dict[str, int], tracks: np.ndarray) -> dict[str, np.ndarray] | None:
    """The limb joints from labels naming them (JOINT_CENTRE_NAMES, then mocap_names' tables)."""
    tables = [
        {
            f"{side}_{joint}": [pattern.format(s=s) for s in spellings for pattern in JOINT_CENTRE_NAMES[joint]]
            for side, spellings in (("l", ("L", "Left", "l")), ("r", ("R", "Right", "r")))
            for joint in LIMB_JOINTS
        }
    ]
    tables += [{joint: [name] for joint, name in table.items()} for table, _ in CONVENTIONS.values()]  # fmt: skip
    for table in tables:
        found = {}
        for joint, names in table.items():
            index = next((lookup[normalize_name(n)] for n in names if normalize_name(n) in lookup), None)
            if index is None:
                break
            found[joint] = tracks[:, index]
        else:
            return found
    return None


def _plug_in_gait(lookup: dict[str, int], tracks: np.ndarray) -> dict[str, np.ndarray] | None:
    """The limb joints from Plug-in Gait's full-body markers, or None where some are missing."""
    need = [*PIG_PELVIS, *(m.format(s=s) for m in PLUG_IN_GAIT.values() for s in "LR"), "LWRA", "LWRB", "RWRA", "RWRB"]
    if not all(normalize_name(m) in lookup for m in need):
        return None
    at = {m: tracks[:, lookup[normalize_name(m)]] for m in need}
    found = {f"{side.lower()}_{joint}": at[marker.format(s=side)] for joint, marker in PLUG_IN_GAIT.items()
             for side in "LR"}  # fmt: skip
    found["l_wrist"] = 0.5 * (at["LWRA"] + at["LWRB"])
    found["r_wrist"] = 0.5 * (at["RWRA"] + at["RWRB"])
    found["l_hip"], found["r_hip"] = harrington_hips(at["LASI"], at["RASI"], at["LPSI"], at["RPSI"])
    return found


def harrington_hips(lasi, rasi, lpsi, rpsi) -> tuple[np.ndarray, np.ndarray]:
    """The left and right hip joint centres (T, 3) m from the pelvis markers (T, 3) m, by
    Harrington et al. 2007 (J Biomech 40): in the pelvis frame (origin between the ASIS, x
    forward, y to the left, z up) the centre lies 0.24 PD + 9.9 mm behind, 0.30 PW + 10.9 mm
    below and 0.33 PW + 7.3 mm to the side, PW the ASIS' distance, PD the ASIS-PSIS depth."""
    origin = 0.5 * (lasi + rasi)
    left = lasi - rasi
    width = np.linalg.norm(left, axis=-1, keepdims=True)
    y = left / np.maximum(width, 1e-9)
    back = 0.5 * (lpsi + rpsi)
    forward = origin - back
    depth = np.linalg.norm(forward, axis=-1, keepdims=True)
    x = forward - (forward * y).sum(-1, keepdims=True) * y
    x /= np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-9)
    z = np.cross(x, y)
    behind, below, side = 0.24 * depth + 0.0099, 0.30 * width + 0.0109, 0.33 * width + 0.0073
    centre = origin - behind * x - below * z
    return centre + side * y, centre - side * y


def _fill_gaps(positions: np.ndarray, longest: int) -> np.ndarray:
    """Each point's track (T, M, 3) with its gaps of at most ``longest`` frames interpolated
    linearly between the frames around them (gaps at either end are left)."""
    out = positions.copy()
    T = len(out)
    frames = np.arange(T)
    for m in range(out.shape[1]):
        seen = np.isfinite(out[:, m]).all(-1)
        if seen.all() or not seen.any():
            continue
        missing = np.flatnonzero(~seen)
        starts = missing[np.r_[True, np.diff(missing) > 1]]
        stops = missing[np.r_[np.diff(missing) > 1, True]] + 1
        for a, b in zip(starts, stops, strict=True):
            if b - a <= longest and a > 0 and b < T:
                for k in range(3):
                    out[a:b, m, k] = np.interp(frames[a:b], [a - 1, b], [out[a - 1, m, k], out[b, m, k]])
    return out


def _to_y_up(joints: np.ndarray, up: int | None) -> np.ndarray:
    """(3, 3) the rotation taking the file's axes to Y up: its up axis where the file says it,
    else the axis the shoulders lie above the ankles along (the sign too)."""
    if up is None:
        J = JOINT_INDEX
        rise = np.nanmean(joints[:, J["neck"]] - 0.5 * (joints[:, J["l_ankle"]] + joints[:, J["r_ankle"]]), axis=0)
        up = int(np.nanargmax(np.abs(rise)))
        sign = np.sign(rise[up]) or 1.0
    else:
        sign = 1.0
    if up == 1:
        return np.diag([1.0, sign, sign])
    if up == 2:  # Z up: (x, y, z) -> (x, z, -y)
        return np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]) * np.array([1.0, sign, sign])[:, None]
    return np.array([[0, 1.0, 0], [1.0, 0, 0], [0, 0, -1.0]]) * np.array([1.0, sign, sign])[:, None]  # X up
