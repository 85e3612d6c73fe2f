"""mediapipe's temporal filters for the pose graph (pose_landmark_filtering.pbtxt,
pose_segmentation_filtering.pbtxt), vectorized over landmarks: the One Euro filter of
landmarks (px, scaled by the object's size) and of world landmarks (m, unscaled), the low-pass
filter of visibility, and the uncertainty-weighted blend of a mask with the previous one."""

from __future__ import annotations

import math

import numpy as np


class LowPass:
    """Exponential smoothing: the first value passes, later ones alpha * new + (1 - alpha) * old."""

    def __init__(self):
        self.raw: np.ndarray | None = None
        self.value: np.ndarray | None = None

    def __call__(self, x: np.ndarray, alpha) -> np.ndarray:
        self.value = x.copy() if self.value is None else alpha * x + (1.0 - alpha) * self.value
        self.raw = x.copy()
        return self.value


class OneEuro:
    """The One Euro filter (Casiez et al. 2012) as mediapipe runs it, on arrays of any shape;
    ``value_scale`` turns a value's speed into object sizes per second (1 / object size)."""

    def __init__(self, min_cutoff: float, beta: float, derivate_cutoff: float = 1.0, frequency: float = 30.0):
        self.min_cutoff, self.beta, self.derivate_cutoff = min_cutoff, beta, derivate_cutoff
        self.frequency = frequency
        self.last_time: float | None = None
        self.x, self.dx = LowPass(), LowPass()

    def _alpha(self, cutoff):
        te = 1.0 / self.frequency
        tau = 1.0 / (2 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / te)

    def __call__(self, t: float, x: np.ndarray, value_scale: float = 1.0) -> np.ndarray:
        """Filter ``x`` seen at time ``t`` seconds (later than the last call, else unfiltered)."""
        x = np.asarray(x, np.float64)
        if self.last_time is not None:
            if t <= self.last_time:
                return x
            self.frequency = 1.0 / (t - self.last_time)
        self.last_time = t
        dx = np.zeros_like(x) if self.x.raw is None else (x - self.x.raw) * value_scale * self.frequency
        edx = self.dx(dx, self._alpha(self.derivate_cutoff))
        cutoff = self.min_cutoff + self.beta * np.abs(edx)
        return self.x(x, self._alpha(cutoff))


def object_scale(rect, image_size: tuple[int, int]) -> float:
    """A rect's mean side in px (GetObjectScale of the OBJECT_SCALE_ROI)."""
    return (rect.width * image_size[0] + rect.height * image_size[1]) / 2.0


class LandmarkSmoother:
    """Visibility low-pass (alpha 0.1), then One Euro on the landmarks in px
    (``scaled``: speeds per object size, as for the image landmarks) or as given (world)."""

    def __init__(self, min_cutoff: float, beta: float, scaled: bool, visibility_alpha: float = 0.1):
        self.params = (min_cutoff, beta)
        self.scaled = scaled
        self.visibility_alpha = visibility_alpha
        self.reset()

    def reset(self) -> None:
        self.filter = OneEuro(*self.params)
        self.visibility = LowPass()

    def __call__(self, t: float, points: np.ndarray, visibility: np.ndarray, scale: float = 1.0):
        """points (L, 3), visibility (L,) at time t s -> filtered copies; ``scale``: the object's
        size in the points' units (px) for the scaled filter."""
        vis = self.visibility(np.asarray(visibility, np.float64), self.visibility_alpha)
        if self.scaled and scale < 1e-6:
            return np.asarray(points, np.float64), vis
        return self.filter(t, points, 1.0 / scale if self.scaled else 1.0), vis


def smooth_mask(current: np.ndarray, previous: np.ndarray | None, ratio: float = 0.7) -> np.ndarray:
    """SegmentationSmoothingCalculator: blend each pixel towards the previous mask by how
    uncertain the new value is (a polynomial of its binary entropy), ``ratio`` at most."""
    if previous is None or previous.shape != current.shape:
        return current
    t = current - np.float32(0.5)
    x = t * t
    poly = x * (5.68842 + x * (-0.748699 + x * (-57.8051 + x * (291.309 + x * -624.717))))
    uncertainty = np.float32(1.0) - np.minimum(np.float32(1.0), poly.astype(np.float32))
    return (current + (previous - current) * (uncertainty * np.float32(ratio))).astype(np.float32)
