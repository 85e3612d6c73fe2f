"""Video input: metadata and frame streaming with bounded memory (one frame at a time)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class VideoError(ValueError):
    """A video that cannot be used: unreadable, not a video, or without frames."""


@dataclass(frozen=True)
class VideoInfo:
    """A video's size as displayed (px, after its rotation metadata), frame rate, frame count
    (as the container reports it: may be an estimate), and ``rotation``: the clockwise
    degrees (0, 90, 180, 270) its frames are turned by to display them (a phone's portrait)."""

    path: Path
    width: int
    height: int
    fps: float
    frame_count: int
    rotation: int = 0


def _rotation(cap) -> int:
    """The clockwise display rotation (0/90/180/270) a capture's metadata asks for; OpenCV's
    own automatic rotation is switched off, so every backend is turned here the same way."""
    import cv2

    if hasattr(cv2, "CAP_PROP_ORIENTATION_AUTO"):
        cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 0)
    meta = cap.get(cv2.CAP_PROP_ORIENTATION_META) if hasattr(cv2, "CAP_PROP_ORIENTATION_META") else 0.0
    return int(round((meta if np.isfinite(meta) else 0.0) / 90.0)) % 4 * 90


def _upright(frame: np.ndarray, rotation: int) -> np.ndarray:
    """A decoded frame turned as it is displayed."""
    import cv2

    if rotation == 0:
        return frame
    code = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}[rotation]
    return cv2.rotate(frame, code)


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
        rotation = _rotation(cap)
        ok, frame = cap.read()
        if not ok or frame is None:
            raise VideoError(f"{path}: the video has no decodable frames")
        height, width = _upright(frame, rotation).shape[:2]
        fps = cap.get(cv2.CAP_PROP_FPS)
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    if not np.isfinite(fps) or fps <= 0 or fps > 1000:
        fps = 30.0  # containers without a frame rate: the common default, stated in the log
    return VideoInfo(path, width, height, float(fps), max(count, 1), rotation)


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


def iter_frames(
    path: str | Path, frames: range | None = None, rgb: bool = True, times: list | None = None
) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (frame index, image (H, W, 3) uint8) for the frames in ``frames`` (default all),
    decoding one at a time, turned upright by the video's rotation metadata. RGB by default
    (BlazePose's order), BGR with ``rgb=False``. ``times``: a list that gets each yielded
    frame's timestamp (seconds, from the container; NaN where it gives none)."""
    import cv2

    path = Path(path)
    cap = _open(path)
    try:
        rotation = _rotation(cap)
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
                if times is not None:
                    msec = cap.get(cv2.CAP_PROP_POS_MSEC)
                    times.append(msec / 1000.0 if np.isfinite(msec) and msec >= 0 else float("nan"))
                frame = _upright(frame, rotation)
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
