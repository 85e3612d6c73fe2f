"""Video input: metadata and frame streaming with bounded memory (one frame at a time)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np


class VideoError(ValueError):
    """A video that cannot be used: unreadable, not a video, or without frames."""


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    width: int
    height: int
    fps: float
    frame_count: int  # as the container reports it (may be an estimate)


def _open(path: Path):
    import cv2

    if not path.exists():
        raise FileNotFoundError(f"video not found: {path}")
    if not path.is_file():
        raise VideoError(f"not a video file: {path} (a directory?)")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise VideoError(f"cannot open {path}: not a video, or a codec OpenCV cannot decode")
    return cap


def probe(path: str | Path) -> VideoInfo:
    """Size, fps and frame count of a video; raises FileNotFoundError / VideoError with the
    reason for a missing, unreadable or empty video."""
    import cv2

    path = Path(path)
    cap = _open(path)
    try:
        ok, frame = cap.read()
        if not ok or frame is None:
            raise VideoError(f"{path}: the video has no decodable frames")
        height, width = frame.shape[:2]
        fps = cap.get(cv2.CAP_PROP_FPS)
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    if not np.isfinite(fps) or fps <= 0 or fps > 1000:
        fps = 30.0  # containers without a frame rate: the common default, stated in the log
    return VideoInfo(path, width, height, float(fps), max(count, 1))


def parse_frame_range(text: str | None, frame_count: int) -> range:
    """'A:B' (Python slice style, B exclusive, either may be empty or negative) -> range."""
    if not text:
        return range(frame_count)
    try:
        a, b = text.split(":")
        start = int(a) if a.strip() else None
        stop = int(b) if b.strip() else None
    except ValueError:
        raise ValueError(f"--frames must be A:B (e.g. 0:100), got {text!r}") from None
    r = range(frame_count)[slice(start, stop)]
    if len(r) == 0:
        raise ValueError(f"--frames {text} selects no frames of a {frame_count}-frame video")
    return r


def iter_frames(path: str | Path, frames: range | None = None, rgb: bool = True) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (frame index, image (H, W, 3) uint8) for the frames in ``frames`` (default all),
    decoding one at a time. RGB by default (mediapipe's order), BGR with ``rgb=False``."""
    import cv2

    path = Path(path)
    cap = _open(path)
    try:
        start = frames.start if frames is not None else 0
        if start:
            cap.set(cv2.CAP_PROP_POS_FRAMES, start)
        index = start
        stop = frames.stop if frames is not None else None
        yielded = 0
        while stop is None or index < stop:
            wanted = frames is None or (index - frames.start) % frames.step == 0
            if not cap.grab():  # frames skipped by a step are decoded but never converted
                break
            if wanted:
                ok, frame = cap.retrieve()
                if not ok:
                    break
                yield index, (cv2.cvtColor(frame, cv2.COLOR_BGR2RGB) if rgb else frame)
                yielded += 1
            index += 1
        if yielded == 0:
            raise VideoError(
                f"{path}: no frames could be decoded"
                + (f" in the range {frames.start}:{frames.stop}" if frames is not None else "")
            )
    finally:
        cap.release()
