"""Pictures a person checks: the fitted skeleton drawn over video frames, and a contact sheet."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .files import part_path
from .skeleton import NUM_JOINTS, PARENTS

# BGR colours: torso white, left limbs blue-ish, right limbs orange (the usual mocap convention)
_COLOURS = {"torso": (240, 240, 240), "l": (255, 160, 40), "r": (40, 140, 255)}


def _bone_colour(joint_name: str):
    return _COLOURS.get(joint_name[:1], _COLOURS["torso"]) if joint_name[1:2] == "_" else _COLOURS["torso"]


def draw_skeleton(
    image_bgr: np.ndarray,
    joints_px: np.ndarray,
    detections_px: np.ndarray | None = None,
    detections_conf: np.ndarray | None = None,
    joint_names=None,
    label: str | None = None,
) -> np.ndarray:
    """Draw the skeleton (15, 2) px onto a copy of ``image_bgr``; detections (15, 2) as small red
    crosses where their confidence is above 0.3."""
    import cv2

    from .skeleton import JOINT_NAMES

    names = joint_names or JOINT_NAMES
    out = image_bgr.copy()
    scale = max(out.shape[:2]) / 1000.0
    thick = max(2, int(round(4 * scale)))
    if detections_px is not None:
        for j in range(NUM_JOINTS):
            if detections_conf is None or detections_conf[j] > 0.3:
                p = tuple(int(v) for v in np.round(detections_px[j]))
                cv2.drawMarker(out, p, (0, 0, 255), cv2.MARKER_CROSS, int(14 * scale), max(1, thick // 2))
    if np.all(np.isfinite(joints_px)):
        for j in range(1, NUM_JOINTS):
            a = tuple(int(v) for v in np.round(joints_px[PARENTS[j]]))
            b = tuple(int(v) for v in np.round(joints_px[j]))
            cv2.line(out, a, b, _bone_colour(names[j]), thick, cv2.LINE_AA)
        for j in range(NUM_JOINTS):
            cv2.circle(out, tuple(int(v) for v in np.round(joints_px[j])), thick + 1, (60, 220, 60), -1, cv2.LINE_AA)
    if label:
        cv2.putText(
            out,
            label,
            (int(10 * scale), int(40 * scale)),
            cv2.FONT_HERSHEY_SIMPLEX,
            1.2 * scale,
            (255, 255, 255),
            max(1, thick // 2),
            cv2.LINE_AA,
        )
    return out


def fit_within(image: np.ndarray, max_side: int) -> np.ndarray:
    """Downscale (never upscale) so the longer side is at most ``max_side`` px."""
    import cv2

    h, w = image.shape[:2]
    s = max_side / max(h, w)
    if s >= 1.0:
        return image
    return cv2.resize(image, (int(round(w * s)), int(round(h * s))), interpolation=cv2.INTER_AREA)


def contact_sheet(tiles: list[np.ndarray], columns: int = 4, tile_height: int = 360) -> np.ndarray:
    """Tile images (each H x W x 3) in a grid, every tile scaled to ``tile_height``."""
    import cv2

    if not tiles:
        raise ValueError("contact sheet needs at least one frame")
    scaled = [
        cv2.resize(t, (int(round(t.shape[1] * tile_height / t.shape[0])), tile_height), interpolation=cv2.INTER_AREA)
        for t in tiles
    ]
    width = max(t.shape[1] for t in scaled)
    rows = -(-len(scaled) // columns)
    sheet = np.zeros((rows * tile_height, columns * width, 3), dtype=np.uint8)
    for i, t in enumerate(scaled):
        r, c = divmod(i, columns)
        sheet[r * tile_height : (r + 1) * tile_height, c * width : c * width + t.shape[1]] = t
    return sheet


class VideoWriter:
    """An mp4 writer (OpenCV, mp4v) that writes to ``files.part_path(path)`` and renames on close,
    so a crash or cancel never leaves a truncated file under the final name."""

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int]):
        import cv2

        self.path = Path(path)
        self.tmp = part_path(self.path)
        self._writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        if not self._writer.isOpened():
            raise OSError(f"cannot write video {self.tmp}")
        self.size = size

    def write(self, frame_bgr: np.ndarray) -> None:
        import cv2

        if (frame_bgr.shape[1], frame_bgr.shape[0]) != self.size:
            frame_bgr = cv2.resize(frame_bgr, self.size, interpolation=cv2.INTER_AREA)
        self._writer.write(frame_bgr)

    def close(self, keep: bool = True) -> None:
        self._writer.release()
        if keep:
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)
