"""Props for ``synth``: a box or platform the performer stands on, and a motion staged on it.

``stage_motion`` takes a retargeted motion (world Y up) and its longest flight and re-times that
flight so the body falls from (``drop``) or onto (``step-up``) a box of a given height under
true gravity: the centre of mass (core/model/mass.py) follows a free-fall parabola from the
clip's own take-off velocity, the pose is time-warped over the longer or shorter flight, and the
frames before (drop) or after (step-up) stand on the box top. The box is placed under those
frames' feet and kept clear of the other ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.model.mass import centre_of_mass
from ..core.model.skeleton import JOINT_INDEX, hemisphere_continuous
from ..core.optimize.gravity import G

STAGES = ("flat", "drop", "step-up")
ANKLES = [JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]]
#: an ankle's height over the sole, as synth's camera placement assumes
ANKLE_OVER_SOLE = 0.08


@dataclass
class Box:
    """An axis-aligned box on the floor (world Y up, metres): ``low`` (3,) and ``high`` (3,) corners."""

    low: np.ndarray
    high: np.ndarray

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(8, 3) vertices and (12, 3) triangles (outward, counter-clockwise) of the box."""
        lo, hi = np.asarray(self.low, float), np.asarray(self.high, float)
        v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
        faces = [f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))]
        return v, np.array(faces)


def parse_stage(text: str | None) -> tuple[str, float]:
    """'flat', 'drop:H' or 'step-up:H' (H metres, the box's height) -> (kind, H)."""
    if not text:
        return "flat", 0.0
    kind, _, value = text.partition(":")
    kind = kind.strip().lower()
    if kind not in STAGES:
        raise ValueError(f"--stage: choose from {', '.join(STAGES)} (drop:H, step-up:H with H in metres); got {text!r}")
    if kind == "flat":
        return kind, 0.0
    try:
        height = float(value)
    except ValueError:
        raise ValueError(f"--stage {kind} needs the box height in metres, e.g. {kind}:0.8; got {text!r}") from None
    if not 0.05 <= height <= 3.0:
        raise ValueError(f"--stage: the box height must be within 0.05-3 m, got {height}")
    return kind, height


def floor_height(joints: np.ndarray) -> float:
    """The floor under joints (T, 15, 3) (Y up): the 2nd percentile of the lower ankle, less an
    ankle's height over its sole."""
    return float(np.percentile(joints[:, ANKLES, 1].min(1), 2) - ANKLE_OVER_SOLE)


def longest_flight(joints: np.ndarray, floor: float, clearance: float = 0.05) -> tuple[int, int] | None:
    """[first, last) of the longest run of at least 3 frames with both soles ``clearance`` m
    over ``floor``; None without one."""
    air = joints[:, ANKLES, 1].min(1) - ANKLE_OVER_SOLE > floor + clearance
    edges = np.diff(np.concatenate([[0], air.astype(int), [0]]))
    runs = [(a, b) for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True)]
    runs = [r for r in runs if r[1] - r[0] >= 3 and r[0] > 0 and r[1] < len(joints)]
    return max(runs, key=lambda r: r[1] - r[0]) if runs else None


def _nlerp(q: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Quaternions q (T, J, 4) at fractional frames ``at`` (n,): normalized linear blend."""
    q = hemisphere_continuous(q)
    i = np.clip(np.floor(at).astype(int), 0, len(q) - 2)
    f = (at - i)[:, None, None]
    out = (1 - f) * q[i] + f * q[i + 1]
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def stage_motion(skeleton, quats: np.ndarray, root_t: np.ndarray, fps: float, kind: str, height: float):
    """The motion (quats (T, 15, 4) wxyz, root_t (T, 3) m, world Y up) staged ``kind`` on a box
    ``height`` m high (module docstring). Returns (quats (T', 15, 4), root_t (T', 3), boxes
    [Box], flight (T',) bool: the frames of the re-timed free fall, support heights [floor,
    box top]). 'flat' returns the motion unchanged (with its floor). ValueError where the
    clip has no flight to stage, or too little take-off speed to step up that high."""
    joints = skeleton.joints_from_quats(quats, root_t)
    floor = floor_height(joints)
    flight_mask = np.zeros(len(quats), bool)
    if kind == "flat":
        phase = longest_flight(joints, floor)
        if phase is not None:
            flight_mask[phase[0] : phase[1]] = True
        return quats, root_t, [], flight_mask, [floor]
    phase = longest_flight(joints, floor)
    if phase is None:
        raise ValueError("--stage needs a clip with a flight (a jump, a flip): this one never leaves the ground")
    a, b = phase
    com = centre_of_mass(joints)
    dt = 1.0 / fps
    t = np.arange(b - a + 1) * dt  # the source flight, take-off frame a to landing frame b
    # take-off velocity: the source flight's free-fall fit (its own noise aside)
    fall = np.array([0.0, -G, 0.0])
    free = com[a : b + 1] - 0.5 * t[:, None] ** 2 * fall
    (c0, v0), *_ = np.linalg.lstsq(np.stack([np.ones_like(t), t], 1), free, rcond=None)
    start, land = com[a].copy(), com[b].copy()
    rise = height if kind == "drop" else 0.0  # the take-off frame's height over the source's
    drop = (start[1] + rise) - (land[1] + (height if kind == "step-up" else 0.0))
    disc = v0[1] ** 2 + 2 * G * drop
    if disc < 0:
        raise ValueError(f"--stage step-up:{height}: the clip's take-off is too slow to rise {height} m")
    duration = (v0[1] + np.sqrt(disc)) / G
    n = max(int(round(duration * fps)), 2)
    tn = np.arange(n + 1) / fps * (duration / (n / fps))  # n steps spanning the new flight exactly
    horizontal = (land - start) / ((b - a) * dt)
    horizontal[1] = 0.0
    path = (
        start
        + np.array([0.0, rise, 0.0])
        + tn[:, None] * horizontal
        + np.outer(tn, [0, v0[1], 0])
        + 0.5 * tn[:, None] ** 2 * fall
    )
    warp = a + np.arange(n + 1) * (b - a) / n
    q_flight = _nlerp(quats, warp)
    com_src = (
        np.interp(warp, np.arange(len(com)), com[:, 0]),
        np.interp(warp, np.arange(len(com)), com[:, 1]),
        np.interp(warp, np.arange(len(com)), com[:, 2]),
    )
    root_src = np.stack([np.interp(warp, np.arange(len(root_t)), root_t[:, k]) for k in range(3)], 1)
    root_flight = root_src - np.stack(com_src, 1) + path  # the body moved so its CoM is on the parabola
    shift_after = path[-1] - land  # where the landing lands now
    before = root_t[:a] + np.array([0.0, rise, 0.0])
    after = root_t[b + 1 :] + shift_after
    new_q = np.concatenate([quats[:a], q_flight, quats[b + 1 :]])
    new_t = np.concatenate([before, root_flight, after])
    flight = np.zeros(len(new_q), bool)
    flight[a + 1 : a + n] = True  # frames a and a+n are take-off and landing, on a support
    # the box: under the feet standing on it (before the take-off for a drop, after landing for a step-up)
    staged = skeleton.joints_from_quats(new_q, new_t)
    on_box = np.arange(len(new_q)) < a + 1 if kind == "drop" else np.arange(len(new_q)) > a + n - 1
    feet = staged[on_box][:, ANKLES].reshape(-1, 3)
    others = staged[~on_box & ~flight][:, ANKLES].reshape(-1, 3)
    lo, hi = feet.min(0) - 0.25, feet.max(0) + 0.25
    if len(others):  # keep the box clear of the floor's footprints, along the way the body travels
        axis = int(np.argmax(np.abs(horizontal[[0, 2]]))) * 2
        if horizontal[axis] >= 0 and kind == "drop":
            hi[axis] = min(hi[axis], others[:, axis].min() - 0.2)
        elif kind == "drop" or horizontal[axis] >= 0:
            lo[axis] = max(lo[axis], others[:, axis].max() + 0.2)
        else:
            hi[axis] = min(hi[axis], others[:, axis].min() - 0.2)
    lo[1], hi[1] = floor, floor + height
    return new_q, new_t, [Box(lo, hi)], flight, [floor, floor + height]
