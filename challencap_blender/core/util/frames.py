"""Per-frame computations on long takes in chunks of frames: the same result, with the
intermediates (posed vertices, rotation stacks) bounded by the chunk instead of the take."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: frames per chunk: intermediates of a few KB a frame stay in the tens of MB
FRAME_CHUNK = 4096


def in_frame_chunks(fn: Callable, *arrays: np.ndarray, chunk: int | None = None, **kwargs):
    """``fn(*arrays, **kwargs)`` for a function that treats frames independently: every
    array in ``arrays`` is per frame (T, ...), and fn returns one per-frame array (T, ...) or a
    tuple of them. Evaluated on ``chunk`` frames (default FRAME_CHUNK) at a time and
    concatenated along the frames; a take of at most ``chunk`` frames is one call."""
    chunk = chunk or FRAME_CHUNK
    T = len(arrays[0])
    if any(len(a) != T for a in arrays):
        raise ValueError(f"per-frame arrays of different lengths: {[len(a) for a in arrays]}")
    if chunk >= T:
        return fn(*arrays, **kwargs)
    parts = [fn(*(a[i : i + chunk] for a in arrays), **kwargs) for i in range(0, T, chunk)]
    if isinstance(parts[0], tuple):
        return tuple(np.concatenate(p) for p in zip(*parts, strict=False))
    return np.concatenate(parts)
