"""Temporal filters on motion tracks: the One-Euro filter (Casiez et al., CHI 2012), the
smoothing VIBE/ROMP users apply to per-frame estimates - the baseline HybridNet must beat."""

from __future__ import annotations

import numpy as np

from .skeleton import hemisphere_continuous


def _alpha(cutoff: np.ndarray, fps: float) -> np.ndarray:
    tau = 1.0 / (2.0 * np.pi * cutoff)
    return 1.0 / (1.0 + tau * fps)


def one_euro(
    x: np.ndarray, fps: float, min_cutoff: float = 1.0, beta: float = 0.0, d_cutoff: float = 1.0, group: int = 1
) -> np.ndarray:
    """One-Euro filter of a track x (T, ..., D) sampled at ``fps``: a low-pass whose cutoff
    (Hz) rises from ``min_cutoff`` with the filtered speed (``beta`` per unit/s), so slow motion
    is smoothed and fast motion keeps up. The speed is the norm over the last axis, taken in
    groups of ``group`` numbers (4: one per quaternion)."""
    x = np.asarray(x, dtype=np.float64)
    if min_cutoff <= 0 or d_cutoff <= 0 or fps <= 0:
        raise ValueError("cutoffs and fps must be positive")
    out = np.empty_like(x)
    out[0] = x[0]
    dx_hat = np.zeros_like(x[0])
    a_d = _alpha(np.asarray(d_cutoff), fps)
    shape = x.shape[1:-1] + (x.shape[-1] // group, group)
    for t in range(1, len(x)):
        dx = (x[t] - out[t - 1]) * fps
        dx_hat = a_d * dx + (1 - a_d) * dx_hat
        speed = np.linalg.norm(dx_hat.reshape(shape), axis=-1, keepdims=True)
        cutoff = np.broadcast_to(min_cutoff + beta * speed, shape).reshape(x.shape[1:])
        a = _alpha(cutoff, fps)
        out[t] = a * x[t] + (1 - a) * out[t - 1]
    return out


def one_euro_quats(quats: np.ndarray, fps: float, min_cutoff: float = 1.0, beta: float = 0.0) -> np.ndarray:
    """One-Euro smoothing of quaternion tracks (T, J, 4) wxyz: filtered on hemisphere-continuous
    tracks, one adaptive cutoff per joint, renormalized."""
    q = hemisphere_continuous(quats)
    T, J, _ = q.shape
    f = one_euro(q.reshape(T, J * 4), fps, min_cutoff, beta, group=4).reshape(T, J, 4)
    return f / np.linalg.norm(f, axis=-1, keepdims=True)
