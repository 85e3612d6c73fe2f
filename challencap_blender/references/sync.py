"""Synchronizing a reference session's unsynchronized clips (phones started by hand) from the
performer's own motion, in the spirit of pose2sim's synchronization: each view's 2D keypoint
motion is cross-correlated against the first view's over the lags allowed, the best integer lag
refined to a sub-frame offset by the parabola through the correlation peak and its neighbours.

The signal is each joint's vertical image velocity, in the view's own upright (its image turned
so that the performer's median torso points up: a rolled phone is undone), over the body's
height in the image, low-passed. Cameras standing around a performer mostly differ by a turn
about the vertical, which leaves vertical motion alike in every view, while speed magnitudes
mix in the view-dependent horizontal and depth motion (on synthetic views 70-115 degrees
apart: sub-frame error 0.02 frames against 0.1-0.4 for the speeds).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: keypoint confidence under which a joint does not count towards a frame's speed
MIN_CONFIDENCE = 0.3
#: the low-pass cutoff of the speeds, Hz (the motion's own band; detector jitter is above it)
CUTOFF_HZ = 6.0
#: the correlation a found offset must reach (below it, the views do not share a motion)
MIN_CORRELATION = 0.5


@dataclass(frozen=True)
class Offset:
    """A view's offset against the reference view: ``frames`` (sub-frame) such that the view's
    frame f shows the reference's frame f + frames; ``correlation`` at the peak (0-1)."""

    frames: float
    correlation: float

    def seconds(self, fps: float) -> float:
        return self.frames / fps


def motion_signal(keypoints: np.ndarray, confidence: np.ndarray, fps: float) -> np.ndarray:
    """(T, J) each joint's vertical image velocity per frame (keypoints (T, J, 2) px, confidence
    (T, J)), in the view's upright (the median torso, pelvis -> neck, turned to point up), in body
    heights per frame, low-passed at CUTOFF_HZ; a joint's unconfident frames interpolated from
    its confident ones (a joint never confident: 0)."""
    from ..core.model.skeleton import JOINT_INDEX

    kp = np.asarray(keypoints, float).copy()
    ok = np.asarray(confidence, float) >= MIN_CONFIDENCE
    T, J = ok.shape
    frames = np.arange(T)
    for j in range(J):  # interpolate each joint through the frames it is doubted
        if ok[:, j].any():
            for c in range(2):
                kp[:, j, c] = np.interp(frames, frames[ok[:, j]], kp[ok[:, j], j, c])
    torso = ok[:, JOINT_INDEX["pelvis"]] & ok[:, JOINT_INDEX["neck"]]
    up = np.array([0.0, -1.0])  # image y points down
    if torso.any():
        d = np.median(kp[torso, JOINT_INDEX["neck"]] - kp[torso, JOINT_INDEX["pelvis"]], axis=0)
        if np.linalg.norm(d) > 1e-9:
            up = d / np.linalg.norm(d)
    ys = np.where(ok, kp @ up, np.nan)
    seen = ok.sum(1) >= 2
    height = float(np.median(np.nanmax(ys[seen], 1) - np.nanmin(ys[seen], 1))) if seen.any() else 1.0
    velocity = np.diff(kp @ up, axis=0, prepend=(kp @ up)[:1]) / max(height, 1e-6)
    velocity[:, ~ok.any(0)] = 0.0
    return np.stack([_low_pass(velocity[:, j], fps) for j in range(J)], axis=1)


def _low_pass(x: np.ndarray, fps: float) -> np.ndarray:
    from scipy.signal import butter, filtfilt

    if fps <= 2 * CUTOFF_HZ or len(x) < 16:
        return x
    b, a = butter(2, CUTOFF_HZ / (fps / 2))
    return filtfilt(b, a, x, padlen=min(len(x) - 1, 9))


def find_offset(reference: np.ndarray, other: np.ndarray, max_lag: int, min_overlap: int = 30) -> Offset:
    """The sub-frame offset of ``other``'s motion_signal (T2, J) against ``reference``'s (T1, J)
    (see Offset), searched over integer lags of at most ``max_lag`` frames whose overlap is at
    least ``min_overlap`` frames (the joints' pooled Pearson correlation over the overlap), refined
    by a parabola through the peak. ValueError when no lag correlates over MIN_CORRELATION."""
    a, b = np.asarray(reference, float), np.asarray(other, float)
    lags = np.arange(-max_lag, max_lag + 1)
    corr = np.array([_correlation(a, b, int(lag), min_overlap) for lag in lags])
    if not np.isfinite(corr).any():
        raise ValueError(f"cannot find the views' offset: they overlap by under {min_overlap} frames at every lag")
    k = int(np.nanargmax(corr))
    best = float(corr[k])
    if best < MIN_CORRELATION:
        raise ValueError(
            f"cannot find the views' offset: their motions correlate at most {best:.2f} (need {MIN_CORRELATION}); "
            "do they film the same performance, and does the performer move?"
        )
    shift = 0.0
    if 0 < k < len(lags) - 1 and np.isfinite(corr[k - 1]) and np.isfinite(corr[k + 1]):
        curve = corr[k - 1] - 2 * corr[k] + corr[k + 1]
        if curve < 0:
            shift = float(np.clip(0.5 * (corr[k - 1] - corr[k + 1]) / curve, -0.5, 0.5))
    return Offset(float(lags[k]) + shift, best)


def _correlation(a: np.ndarray, b: np.ndarray, lag: int, min_overlap: int) -> float:
    """The Pearson correlation of a[t + lag] and b[t] (T, J) over their overlap, pooled over the
    joints (each joint weighs by how much it moves: a swinging arm speaks, a still hip's
    jitter does not); NaN when under min_overlap or nothing moves."""
    start, stop = max(0, -lag), min(len(b), len(a) - lag)
    if stop - start < min_overlap:
        return np.nan
    x, y = a[start + lag : stop + lag], b[start:stop]
    x, y = x - x.mean(0), y - y.mean(0)
    scale = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / scale) if scale > 1e-18 else np.nan


def synchronize(signals: list[np.ndarray], fps: float, max_lag_seconds: float = 5.0) -> list[Offset]:
    """Each view's Offset against the first (which gets 0) from their motion_signal arrays."""
    max_lag = max(1, int(round(max_lag_seconds * fps)))
    min_overlap = max(8, min(int(fps), min(len(s) for s in signals) // 2))
    return [Offset(0.0, 1.0)] + [find_offset(signals[0], s, max_lag, min_overlap) for s in signals[1:]]
