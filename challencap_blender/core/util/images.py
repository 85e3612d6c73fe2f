"""Image helpers shared by detection and drawing."""

from __future__ import annotations

import numpy as np


def fit_within(image: np.ndarray, max_side: int, fast: bool = False) -> np.ndarray:
    """Downscale (never upscale) so the longer side is at most ``max_side`` px: pixel-area
    averaging, or with ``fast`` bilinear where it shrinks to more than half (a check video's
    frames: ~1.5 ms a 1080p frame against ~7 ms, with no aliasing a viewer sees at that scale)."""
    import cv2

    h, w = image.shape[:2]
    s = max_side / max(h, w)
    if s >= 1.0:
        return image
    interpolation = cv2.INTER_LINEAR if fast and s > 0.5 else cv2.INTER_AREA
    return cv2.resize(image, (int(round(w * s)), int(round(h * s))), interpolation=interpolation)
