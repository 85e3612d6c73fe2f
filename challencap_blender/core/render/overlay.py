"""Pictures a person checks: the fitted skeleton drawn over video frames, and a contact sheet."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..model.skeleton import NUM_JOINTS, PARENTS
from ..util.files import part_path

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

    from ..model.skeleton import JOINT_NAMES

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
    so a crash or cancel never leaves a truncated file under the final name. Frames are encoded
    in a background thread a few frames behind ``write`` (the encoder releases the GIL: drawing
    the next frame overlaps encoding this one)."""

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int]):
        import cv2

        from ..util.pipelining import Behind

        self.path = Path(path)
        self.tmp = part_path(self.path)
        self._writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        if not self._writer.isOpened():
            raise OSError(f"cannot write video {self.tmp}")
        self.size = size
        self._behind = Behind(self._writer.write)

    def write(self, frame_bgr: np.ndarray) -> None:
        import cv2

        if (frame_bgr.shape[1], frame_bgr.shape[0]) != self.size:
            frame_bgr = cv2.resize(frame_bgr, self.size, interpolation=cv2.INTER_AREA)
        self._behind.put(frame_bgr)

    def close(self, keep: bool = True) -> None:
        try:
            if keep:
                self._behind.finish()
            else:
                self._behind.abandon()
        finally:
            self._writer.release()
        if keep:
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)


def foot_contact_plot(
    heights: np.ndarray, contacts: np.ndarray, fps: float, size: tuple[int, int] = (1400, 640),
    levels: np.ndarray | None = None, flights: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """A chart (H, W, 3) BGR uint8 of the feet over time, one panel per foot: the heel's and the
    toe's height over the ground plane (heights (T, 4) m, contacts' order: left heel, left toe,
    right heel, right toe) as lines, their contact probabilities (T, 4) as shaded bands under
    them, time in seconds at ``fps`` along x; the support ``levels`` (K,) m over the ground as
    green lines, and the flight phases ``flights`` (P, 2) [first, last) as sky-blue spans."""
    import cv2

    heights = np.nan_to_num(np.asarray(heights, float))
    contacts = np.clip(np.nan_to_num(np.asarray(contacts, float)), 0, 1)
    T = len(heights)
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, gap = 80, 20, 40, 50
    panel = (h - top - gap - 40) // 2
    levels = np.zeros(0) if levels is None else np.asarray(levels, float)
    top_cm = max(10.0, float(np.ceil(max(np.percentile(heights, 99), levels.max(initial=0) + 0.05) * 100 / 10) * 10))
    bottom_cm = min(-5.0, float(np.floor(heights.min() * 100 / 5) * 5))
    x = left + np.arange(T) * (w - left - right) / max(T - 1, 1)
    colours = {"heel": (200, 90, 20), "toe": (30, 130, 230)}  # BGR: blue heel, orange toe
    font = cv2.FONT_HERSHEY_SIMPLEX
    title = "feet: height over the ground (cm), contact probability (bands), support levels, flight"
    cv2.putText(img, title, (left, 25), font, 0.6, (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    for side, name in enumerate(("left foot", "right foot")):
        y0 = top + side * (panel + gap)
        to_y = lambda cm, y0=y0: y0 + panel * (top_cm - cm) / (top_cm - bottom_cm)  # noqa: E731
        # contact bands: heel on the upper half of the strip under the zero line, toe on the lower
        for k, part in enumerate(("heel", "toe")):
            col = 2 * side + k
            band_top, band_h = y0 + panel + 4 + k * 9, 8
            for t in range(T):
                if contacts[t, col] > 0.05:
                    shade = tuple(int(255 - contacts[t, col] * (255 - c)) for c in colours[part])
                    x1 = int(x[t + 1]) if t + 1 < T else int(x[t]) + 1
                    cv2.rectangle(img, (int(x[t]), band_top), (max(x1, int(x[t]) + 1), band_top + band_h), shade, -1)
        for a, b in [] if flights is None else np.asarray(flights, int).reshape(-1, 2):
            cv2.rectangle(img, (int(x[min(a, T - 1)]), y0), (int(x[min(b, T) - 1]), y0 + panel), (250, 225, 190), -1)
        cv2.rectangle(img, (left, y0), (w - right, y0 + panel), (180, 180, 180), 1)
        for cm in np.arange(bottom_cm, top_cm + 1e-9, 5 if top_cm - bottom_cm <= 40 else 10):
            y = int(round(to_y(cm)))
            cv2.line(img, (left, y), (w - right, y), (120, 120, 120) if cm == 0 else (225, 225, 225), 1)
            cv2.putText(img, f"{cm:.0f}", (left - 40, y + 5), font, 0.45, (80, 80, 80), 1, cv2.LINE_AA)
        cv2.putText(img, name, (left + 8, y0 + 20), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        for k, level in enumerate(levels):
            y = int(round(to_y(level * 100)))
            cv2.line(img, (left, y), (w - right, y), (60, 160, 60), 2)
            cv2.putText(img, f"level {k}: {level * 100:.0f} cm", (left + 140, y - 5), font, 0.45, (60, 140, 60), 1,
                        cv2.LINE_AA)  # fmt: skip
        for k, part in enumerate(("heel", "toe")):
            pts = np.stack([x, [to_y(v * 100) for v in heights[:, 2 * side + k]]], 1).round().astype(np.int32)
            cv2.polylines(img, [pts], False, colours[part], 2, cv2.LINE_AA)
            cv2.putText(img, part, (w - right - 90 + 45 * k, y0 + 20), font, 0.5, colours[part], 1, cv2.LINE_AA)
    seconds = T / max(fps, 1e-9)
    step = max(1, int(np.ceil(seconds / 10)))
    for s in range(0, int(seconds) + 1, step):
        xs = int(round(left + s * fps * (w - left - right) / max(T - 1, 1)))
        if xs <= w - right:
            cv2.putText(img, f"{s} s", (xs - 10, h - 12), font, 0.45, (80, 80, 80), 1, cv2.LINE_AA)
    return img
