"""Depth twins: the poses one camera can hardly tell from the one it sees.

Seen from one camera, a pose has twins that project (almost) the same:

* the **body twin**: every joint mirrored in depth about the pelvis (turned towards instead of
  away from the camera). The 2D detector makes the same confusion when it mistakes the back for
  the front, and mediapipe's own world landmarks often mirror with it;
* the **limb twins**, of each arm and leg (LIMB_TWINS):

  - ``bend``: the elbow or knee turned about the line through its limb's ends (shoulder and
    wrist, hip and ankle) onto the other side of that line in depth. The ends and the bend stay;
    only the upper bone's twist changes, which the joint limits often forbid;
  - ``limb``: the whole limb mirrored in depth about its upper joint (a leg swinging towards the
    camera for one swinging away);
  - ``both``: the limb mirrored, then its bend turned.

  Each keeps the limb's bone lengths and its bend angle, so the upper joint's rotation alone
  reaches it.

The geometry here works on joint positions (T, 15, 3) m in a camera frame (OpenCV axes: z
into the view). core.fit.twins chooses between the twins over a whole take; core.model.metrics
counts the frames a capture got on the wrong side.
"""

from __future__ import annotations

import numpy as np

from .skeleton import JOINT_INDEX

#: (upper joint, middle joint, end joint) of each limb whose middle joint has a depth twin
LIMB_CHAINS: dict[str, tuple[int, int, int]] = {
    limb: tuple(JOINT_INDEX[side + n] for n in names)
    for limb, side, names in (
        ("left_arm", "l_", ("shoulder", "elbow", "wrist")),
        ("right_arm", "r_", ("shoulder", "elbow", "wrist")),
        ("left_leg", "l_", ("hip", "knee", "ankle")),
        ("right_leg", "r_", ("hip", "knee", "ankle")),
    )
}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def limb_twin_angle(upper: np.ndarray, middle: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The turn that takes a limb to its depth twin: the axis (..., 3) (unit, from ``upper``
    towards ``end``) and the angle (...,) radians by which turning the middle joint about the
    line through the ends mirrors its offset from that line across the plane holding the line
    and the line's sideways direction in the image, i.e. flips the offset's depth component.
    Positions (..., 3) in a camera frame. Exact in 2D for a limb whose ends are at one depth."""
    axis = _unit(end - upper)
    offset = middle - upper
    offset = offset - (offset * axis).sum(-1, keepdims=True) * axis
    ray = _unit(middle)
    depth = _unit(ray - (ray * axis).sum(-1, keepdims=True) * axis)  # across the line, towards the camera's z
    mirrored = offset - 2.0 * (offset * depth).sum(-1, keepdims=True) * depth
    angle = np.arctan2((axis * np.cross(offset, mirrored)).sum(-1), (offset * mirrored).sum(-1))
    return axis, angle


def _turn(points: np.ndarray, centre: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: points (..., 3) turned by ``angle`` (...,) about the line through ``centre`` along ``axis``."""
    v = points - centre
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    along = (v * axis).sum(-1, keepdims=True) * axis
    return centre + along + c * (v - along) + s * np.cross(axis, v)


#: the kinds of limb twin (see the module's docstring)
LIMB_TWINS = ("bend", "limb", "both")


def mirror_limb(joints: np.ndarray, limb: str, kind: str = "bend") -> np.ndarray:
    """Joints (..., 15, 3) camera frame with ``limb``'s middle and end joints on its twin of
    ``kind`` (LIMB_TWINS); its upper joint and every other joint unchanged."""
    a, m, e = LIMB_CHAINS[limb]
    out = np.array(joints, dtype=float)
    if kind in ("limb", "both"):
        out[..., [m, e], 2] = 2.0 * out[..., [a], 2] - out[..., [m, e], 2]
    if kind in ("bend", "both"):
        axis, angle = limb_twin_angle(out[..., a, :], out[..., m, :], out[..., e, :])
        out[..., m, :] = _turn(out[..., m, :], out[..., a, :], axis, angle)
    elif kind != "limb":
        raise ValueError(f"a limb twin is one of {LIMB_TWINS}, not {kind!r}")
    return out


def mirror_body(joints: np.ndarray) -> np.ndarray:
    """Joints (..., 15, 3) camera frame mirrored in depth about the pelvis (the body twin)."""
    out = np.array(joints, dtype=float)
    root_z = out[..., :1, 2]
    out[..., 2] = 2.0 * root_z - out[..., 2]
    return out


def body_twin_frames(pred: np.ndarray, ref: np.ndarray, margin: float = 0.02) -> np.ndarray:
    """(T,) True where ``pred`` (T, 15, 3) camera frame is nearer ``ref``'s (T, 15, 3) depth twin
    than ``ref`` itself, by more than ``margin`` m of root-aligned mean joint error and by at
    least half: the frames where a capture mirrored the whole body in depth (a pose wrong
    every way is not counted). NaN joints are left out."""
    rel = lambda x: x - x[:, :1]  # noqa: E731
    as_is = np.nanmean(np.linalg.norm(rel(pred) - rel(ref), axis=-1), axis=-1)
    twin = np.nanmean(np.linalg.norm(rel(pred) - rel(mirror_body(ref)), axis=-1), axis=-1)
    return (twin + margin < as_is) & (twin < 0.5 * as_is)


def limb_twin_frames(pred: np.ndarray, ref: np.ndarray, margin: float = 0.03) -> np.ndarray:
    """(T, 4) True where a limb of ``pred`` (T, 15, 3) camera frame - its middle and end joints
    relative to its upper joint - sits nearer one of ``ref``'s limb twins (LIMB_TWINS) than
    ``ref``'s own limb, by more than ``margin`` m of mean joint error and by at least half (a
    limb wrong every way is not counted); columns in LIMB_CHAINS order."""
    out = np.zeros((len(pred), len(LIMB_CHAINS)), bool)
    for k, (limb, (a, m, e)) in enumerate(LIMB_CHAINS.items()):
        rel = lambda x: x[:, [m, e]] - x[:, [a]]  # noqa: E731,B023
        error = lambda x: np.linalg.norm(rel(pred) - rel(x), axis=-1).mean(-1)  # noqa: E731,B023
        nearest_twin = np.min([error(mirror_limb(ref, limb, kind)) for kind in LIMB_TWINS], axis=0)
        out[:, k] = (nearest_twin + margin < error(ref)) & (nearest_twin < 0.5 * error(ref))
    return out
