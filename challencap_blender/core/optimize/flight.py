"""Flight: the frames where nothing touches the ground, and what physics says of them.

A flight phase is a run of at least ``min_frames`` frames with no foot point and no hand in
contact. In flight the body's centre of mass (core/model/mass.py) falls freely: it follows a
parabola with the known gravity, c(t) = c0 + v0·t - ½·G·t²·up, whose start c0 and velocity v0
(take-off) are fitted to the motion (``ballistic_targets``); E_G (energies.flight_term) pulls
the CoM onto it.

Because G is metric, a flight phase also measures the scene's scale: a single camera sees the
scene only up to a scale about its centre, and the one scale s at which the CoM's image-space
path falls at G is what the phase says (``flight_scale``; 1 where the bone lengths' depth
is right).
"""

from __future__ import annotations

import numpy as np

from ..model.skeleton import JOINT_INDEX
from .gravity import G, unit

#: frames: the shortest flight phase (the issue's 4 frames; shorter gaps are contact noise)
FLIGHT_MIN_FRAMES = 4
#: metres: a wrist this close to a support level touches it (cartwheels, handsprings)
HAND_CONTACT_HEIGHT = 0.12
WRISTS = np.array([JOINT_INDEX["l_wrist"], JOINT_INDEX["r_wrist"]])


def hand_contacts(joints: np.ndarray, levels, up: np.ndarray) -> np.ndarray:
    """(T, 2) bool: each wrist (joints (T, 15, 3), camera frame) within HAND_CONTACT_HEIGHT of a
    support level (support.SupportLevels; all False without levels) along ``up``."""
    if levels is None or not len(levels):
        return np.zeros((len(joints), 2), bool)
    h = np.asarray(joints, float)[:, WRISTS] @ unit(up)
    return (np.abs(h[..., None] - levels.heights) < HAND_CONTACT_HEIGHT).any(-1)


def flight_phases(
    foot_contacts: np.ndarray, hands: np.ndarray | None = None, min_frames: int = FLIGHT_MIN_FRAMES,
    threshold: float = 0.5,
) -> list[tuple[int, int]]:  # fmt: skip
    """[first, last) frame ranges of at least ``min_frames`` frames where every foot point's
    contact probability (T, 4) is under ``threshold`` and no hand touches (``hands`` (T, 2)
    bool). A phase touching the clip's first or last frame still counts (a take may start or
    end in the air)."""
    c = np.nan_to_num(np.asarray(foot_contacts, float), nan=1.0)
    air = (c < threshold).all(1)
    if hands is not None:
        air &= ~np.asarray(hands, bool).any(1)
    edges = np.diff(np.concatenate([[0], air.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True) if b - a >= min_frames]


def falls_freely(com: np.ndarray, phase: tuple[int, int], fps: float, up: np.ndarray) -> bool:
    """Whether the CoM com (T, 3) m accelerates downwards at more than G/2 (along ``up``) over
    ``phase``, with a standard error under G/2, and sideways at less than G: the check that a
    run of frames without detected contacts is a flight, not a stance the contact model missed
    (a lunge, a squat: their CoM barely accelerates downwards, or a single view's depth jitter
    throws it about sideways, as on the demo clip's lunge: 15 m/s² down, 52 sideways)."""
    from .gravity import fit_acceleration

    a, b = phase
    acc, cov = fit_acceleration(np.asarray(com, float)[a:b], fps)
    if acc is None:
        return False
    n = unit(up)
    down, sideways = float(acc @ n), float(np.linalg.norm(acc - (acc @ n) * n))
    return down < -G / 2 and float(np.sqrt(n @ cov @ n)) < G / 2 and sideways < G  # and the fit says so clearly


#: metres: in a flight's middle third every foot point is at least this far over the level below it
#: (the training jump off a box: 4-9 cm for the lowest toe before the optimization; a stance: 0)
FLIGHT_CLEARANCE = 0.02


def feet_leave_ground(points: np.ndarray, levels, phase: tuple[int, int]) -> bool:
    """Whether the foot points (T, 4, 3) m are all more than FLIGHT_CLEARANCE over the support
    level below them (support.SupportLevels: the highest one whose footprint they are over)
    through the middle third of ``phase``: a body in the air has left the ground, where a
    stance the contact model missed keeps a foot on it (the demo's lunge: 5 frames without
    contacts, the CoM dropping at 6 m/s², a foot 0 cm over the floor). True without levels
    (nothing to leave, as on a trampoline seen only in the air)."""
    if levels is None or not len(levels):
        return True
    a, b = phase
    third = max((b - a) // 3, 1)
    mid = slice(a + (b - a - third) // 2, a + (b - a - third) // 2 + third)
    P = np.asarray(points, float)[mid]
    clearance = P @ levels.up - levels.height_below(P, FLIGHT_CLEARANCE, footprints=True)  # (n, 4)
    return bool(np.nanmedian(clearance.min(1)) > FLIGHT_CLEARANCE)


def ballistic_targets(com: np.ndarray, phases: list[tuple[int, int]], fps: float, up: np.ndarray) -> np.ndarray:
    """(T, 3) the free-fall parabola nearest the CoM path com (T, 3) m in each phase (least
    squares over c0 and v0 with the acceleration fixed at -G·up); NaN outside the phases."""
    out = np.full(np.shape(com), np.nan)
    fall = -G * unit(up)
    for a, b in phases:
        t = np.arange(b - a) / fps
        free = com[a:b] - 0.5 * t[:, None] ** 2 * fall  # what is left must be c0 + v0 t
        A = np.stack([np.ones_like(t), t], axis=1)
        coef, *_ = np.linalg.lstsq(A, free, rcond=None)
        out[a:b] = A @ coef + 0.5 * t[:, None] ** 2 * fall
    return out


def flight_scale(com: np.ndarray, phase: tuple[int, int], fps: float, up: np.ndarray) -> tuple[float, float]:
    """The scale s (and its standard deviation) at which the CoM path com (T, 3) (camera frame,
    so scaling about the camera keeps its image) falls at G during ``phase``: s·c(t) = c0 + v0·t
    - ½G·t²·up by linear least squares over (s, c0, v0). (nan, nan) under 5 frames."""
    a, b = phase
    n = b - a
    if n < 5:
        return float("nan"), float("nan")
    t = np.arange(n) / fps
    t = t - t.mean()
    c = np.asarray(com[a:b], float)
    fall = -G * unit(up)
    A = np.zeros((3 * n, 7))
    A[:, 0] = c.reshape(-1)
    for k in range(3):
        A[k::3, 1 + k] = -1.0
        A[k::3, 4 + k] = -t
    rhs = (0.5 * t[:, None] ** 2 * fall).reshape(-1)
    coef, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    resid = A @ coef - rhs
    var = float(resid @ resid) / max(3 * n - 7, 1)
    cov = var * np.linalg.pinv(A.T @ A)
    return float(coef[0]), float(np.sqrt(max(cov[0, 0], 0.0)))
