"""Support at several heights: the horizontal surfaces the feet stand on (the floor, a box, a
stage, steps), each a plane perpendicular to gravity at its own height.

Contact points (the template's heel and toe points while the detector says they touch) are
grouped along the up axis: RANSAC-like, the height with the most contact frames within
``tolerance`` becomes a level, its points are taken out, and so on, while a level keeps at least
``min_frames`` frames; levels closer than two tolerances merge. Every contact point is then
assigned to its nearest level. A level is the plane [up, -height] (n·X + d = height over it).

The contact points also give gravity a cue (``contact_cue``): the normal of their scatter
about the centre of each ground phase.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .gravity import Cue, unit

#: metres: contact points this close (along up) belong to one level
LEVEL_TOLERANCE = 0.06
#: the fewest frames with a foot point on a level for it to count
LEVEL_MIN_FRAMES = 6
#: contact probability over which a foot point counts as on the ground
CONTACT_THRESHOLD = 0.5


@dataclass
class SupportLevels:
    """K support levels sorted low to high: ``up`` (3,) unit (camera frame), ``heights`` (K,)
    m along up from the camera centre (each level is the plane [up, -height]); ``level_of``
    (T, 4) int: the level each foot point (l heel, l toe, r heel, r toe) stands on in each
    frame, -1 where it is not in contact; ``footprints`` (K, 4, 3): each level's extent
    (corners, camera frame) under the points on it, 0.2 m wider on each side."""

    up: np.ndarray
    heights: np.ndarray
    level_of: np.ndarray
    footprints: np.ndarray

    def __len__(self) -> int:
        return len(self.heights)

    def plane(self, k: int) -> np.ndarray:
        """Level k's plane (4,) [n, d]: n·X + d is the height of X over it, m."""
        return np.concatenate([self.up, [-self.heights[k]]])

    @property
    def relative_heights(self) -> np.ndarray:
        """(K,) each level's height over the lowest, m."""
        return self.heights - self.heights[0]

    def offsets(self, points: np.ndarray) -> np.ndarray:
        """(T, 4) the height (m) the foot points (T, 4, 3) stand at: their level's, and where
        they are not in contact the nearest level below them (or the lowest)."""
        below = self.height_below(points, LEVEL_TOLERANCE)
        return np.where(self.level_of >= 0, self.heights[np.maximum(self.level_of, 0)], below)

    def height_below(self, points: np.ndarray, margin: float, footprints: bool = False) -> np.ndarray:
        """(...,) the height (m) of the highest level at most ``margin`` above each point (..., 3)
        (with ``footprints``, only levels whose footprint the point is over), or of the lowest
        level where none is."""
        P = np.asarray(points, float)
        h = P @ self.up
        under = self.heights <= h[..., None] + margin
        if footprints:
            under &= self.over(P)
        below = np.where(under, self.heights, -np.inf).max(-1)
        return np.where(np.isfinite(below), below, self.heights[0])

    def over(self, points: np.ndarray) -> np.ndarray:
        """(..., K) bool: whether each point (..., 3) is over each level's footprint (seen along
        up); the lowest level is the floor and reaches everywhere."""
        X = np.asarray(points, float)[..., None, :] - self.footprints[:, 0]  # (..., K, 3)
        inside = np.ones(X.shape[:-1], bool)
        for corner in (1, 3):
            edge = self.footprints[:, corner] - self.footprints[:, 0]  # (K, 3)
            length = np.linalg.norm(edge, axis=-1)
            u = (X * edge).sum(-1) / np.maximum(length, 1e-12)
            inside &= (u >= 0.0) & (u <= length)
        inside[..., 0] = True
        return inside

    def arrays(self) -> dict[str, np.ndarray]:
        """motion.npz's arrays: support_levels (K, 2) [height over the lowest, plane d],
        support_level_of (T, 4), support_footprints (K, 4, 3)."""
        levels = np.stack([self.relative_heights, -self.heights], axis=1)
        return {"support_levels": levels, "support_level_of": self.level_of, "support_footprints": self.footprints}


def _levels_1d(h: np.ndarray, frames: np.ndarray, weights: np.ndarray, tolerance: float, min_frames: int,
               max_levels: int) -> list[float]:  # fmt: skip
    """Heights of the levels among heights ``h`` (N,) of contact points of ``frames`` (N,)."""
    levels: list[float] = []
    left = np.ones(len(h), bool)
    order = np.argsort(h)
    while left.sum() and len(levels) < max_levels:
        idx = order[left[order]]
        hs = h[idx]
        # weight within +-tolerance of every candidate height (a sliding window on the sorted heights)
        lo = np.searchsorted(hs, hs - tolerance)
        hi = np.searchsorted(hs, hs + tolerance, side="right")
        cum = np.concatenate([[0.0], np.cumsum(weights[idx])])
        score = cum[hi] - cum[lo]
        best = int(np.argmax(score))
        members = idx[lo[best] : hi[best]]
        if len(np.unique(frames[members])) < min_frames:
            break
        w = weights[members]
        centre = float(np.average(h[members], weights=w))
        near = left & (np.abs(h - centre) <= tolerance)
        if near.any():
            centre = float(np.average(h[near], weights=weights[near]))
        levels.append(centre)
        left &= np.abs(h - centre) > 2 * tolerance
    levels.sort()
    merged: list[float] = []
    for level in levels:
        if merged and level - merged[-1] < 2 * tolerance:
            merged[-1] = 0.5 * (merged[-1] + level)
        else:
            merged.append(level)
    return merged


def find_levels(
    points: np.ndarray,
    contacts: np.ndarray,
    up: np.ndarray,
    tolerance: float = LEVEL_TOLERANCE,
    min_frames: int = LEVEL_MIN_FRAMES,
    max_levels: int = 4,
) -> SupportLevels | None:
    """The support levels under foot points (T, 4, 3) (camera frame, m) with their contact
    probabilities (T, 4), perpendicular to ``up`` (3,) (module docstring); None where no level
    gathers ``min_frames`` frames of contact."""
    up = unit(up)
    P = np.asarray(points, float)
    c = np.nan_to_num(np.asarray(contacts, float))
    on = (c > CONTACT_THRESHOLD) & np.isfinite(P).all(-1)
    if not on.any():
        return None
    h = P @ up
    frames = np.broadcast_to(np.arange(len(P))[:, None], on.shape)
    heights = _levels_1d(h[on], frames[on], c[on], tolerance, min_frames, max_levels)
    if not heights:
        return None
    heights = np.array(heights)
    nearest = np.argmin(np.abs(h[..., None] - heights), axis=-1)
    close = np.abs(h - heights[nearest]) <= 3 * tolerance
    level_of = np.where(on & close, nearest, -1)
    # each level's footprint: the points on it, in a basis of the level's plane
    e1 = unit(np.cross(up, [0.0, 0.0, 1.0]) if abs(up[2]) < 0.9 else np.cross(up, [1.0, 0.0, 0.0]))
    e2 = np.cross(up, e1)
    corners = np.empty((len(heights), 4, 3))
    for k, height in enumerate(heights):
        X = P[level_of == k]
        u, v = X @ e1, X @ e2
        (u0, u1), (v0, v1) = (u.min() - 0.2, u.max() + 0.2), (v.min() - 0.2, v.max() + 0.2)
        corners[k] = [height * up + a * e1 + b * e2 for a, b in ((u0, v0), (u1, v0), (u1, v1), (u0, v1))]
    return SupportLevels(up, heights, level_of.astype(int), corners)


def contact_cue(
    points: np.ndarray,
    contacts: np.ndarray,
    prior_up: np.ndarray,
    flights: list[tuple[int, int]] | None = None,
    min_frames: int = LEVEL_MIN_FRAMES,
    scale: float = 0.03,
) -> Cue | None:
    """Gravity's cue from the contact points (T, 4, 3) with probabilities (T, 4): the normal of
    the ground the feet stand on, from the scatter of the contact points about the centre of
    their own ground phase (the runs of frames between the ``flights``, [first, last) ranges),
    re-weighted (Cauchy, ``scale`` m) against points off it, on ``prior_up``'s side. Each ground
    phase may stand on its own level: a box and the floor it was jumped from would otherwise
    make one tilted plane (a jump off a box towards the camera tips such a plane by tens of
    degrees). None where the contacts span too little ground to fix a normal (a foot planted
    in one spot, a line of footprints: their second-largest spread under 15 cm)."""
    P = np.asarray(points, float)
    c = np.nan_to_num(np.asarray(contacts, float))
    on = (c > CONTACT_THRESHOLD) & np.isfinite(P).all(-1)
    if on.sum() < 2 * min_frames:
        return None
    phase = np.zeros(len(P), int)
    for _, b in flights or []:
        phase[b:] += 1
    X, w, g = P[on], c[on], np.broadcast_to(phase[:, None], on.shape)[on]
    robust = np.ones(len(X))
    prior_up = unit(prior_up)
    n = prior_up
    for _ in range(5):
        ww = w * robust
        A = np.empty_like(X)
        for k in np.unique(g):
            rows = g == k
            A[rows] = X[rows] - np.average(X[rows], axis=0, weights=np.maximum(ww[rows], 1e-12))
        scatter = (ww[:, None] * A).T @ A / ww.sum()
        vals, vecs = np.linalg.eigh(scatter)
        n = vecs[:, 0] if vecs[:, 0] @ prior_up >= 0 else -vecs[:, 0]
        robust = 1.0 / (1.0 + ((A @ n) / scale) ** 2)
    if np.sqrt(max(vals[1], 0.0)) < 0.15:
        return None
    frames = np.broadcast_to(np.arange(len(P))[:, None], on.shape)[on]
    noise = float(np.sqrt(max(vals[0], 1e-8)))
    independent = max(len(np.unique(frames)) / 3.0, 1.0)  # neighbouring frames are not independent
    sigma = float(np.arctan(noise / (np.sqrt(vals[1]) * np.sqrt(independent))))
    return Cue("contacts", n, max(sigma, np.radians(3.0)), int(on.sum()))
