"""Person silhouettes: masks from the detector (BlazePose's segmentation) or from background
subtraction (OpenCV MOG2, the fallback), at reduced resolution, with what the silhouette term of
the refinement needs (distance transforms, contour samples), and a rasterizer for the posed
template's own mask (silhouette IoU, synthetic masks, tests).

Masks are stored at ``MASK_MAX_SIDE`` pixels on the longer side (the boundary term is a few-pixel
alignment in any case), each frame as its bounding box, bit-packed and zlib-compressed: a
1000-frame capture keeps its silhouettes in well under 1 MB. ``scale`` is
mask pixels per image pixel.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np

from ..util.progress import check_cancel

MASK_MAX_SIDE = 256


def mask_shape(image_size: tuple[int, int], max_side: int = MASK_MAX_SIDE) -> tuple[tuple[int, int], float]:
    """((h, w), scale) of the stored masks for an image of ``image_size`` = (width, height) px."""
    width, height = int(image_size[0]), int(image_size[1])
    scale = min(1.0, max_side / max(width, height))
    return (max(1, round(height * scale)), max(1, round(width * scale))), scale


def downsample_mask(
    mask: np.ndarray, max_side: int = MASK_MAX_SIDE, threshold: float = 0.5, image_size: tuple[int, int] | None = None
) -> np.ndarray:
    """A mask (H, W) (bool or a [0, 1] probability) -> bool (h, w) at the stored size of an image
    of ``image_size`` = (width, height) px (default: the mask's own size; give it where the mask
    came from a shrunk frame). A mask over twice that size is first sampled (bilinear) down to
    twice it: mediapipe's masks are smooth, warped up from its 256 px crop, and averaging every
    pixel of a 1080p one cost 3-5 ms a frame (IoU 0.997 with those masks)."""
    import cv2

    (h, w), _ = mask_shape(image_size or (mask.shape[1], mask.shape[0]), max_side)
    mask = np.asarray(mask, np.float32)
    if mask.shape[0] > 2 * h and mask.shape[1] > 2 * w:
        mask = cv2.resize(mask, (2 * w, 2 * h), interpolation=cv2.INTER_LINEAR)
    return cv2.resize(mask, (w, h), interpolation=cv2.INTER_AREA) >= threshold


class SilhouetteWriter:
    """Silhouettes built one frame at a time (detection, background subtraction, undistortion):
    each frame's mask is kept as its bounding box's bit-packed bytes, zlib-compressed, so a
    long take's masks never sit unpacked, or even packed at full size, in memory."""

    def __init__(self, height: int, width: int):
        self.height, self.width = int(height), int(width)
        self._boxes: list[tuple[int, int, int, int]] = []
        self._chunks: list[bytes] = []

    def add(self, mask: np.ndarray | None) -> None:
        """The next frame: its mask (h, w) bool, or None where it has no silhouette."""
        if mask is None:
            self.add_packed(None)
        else:
            self.add_packed(np.packbits(np.asarray(mask, bool), axis=-1))

    def add_packed(self, packed: np.ndarray | None) -> None:
        """The next frame as its packed rows (h, ceil(w / 8)) uint8 (padding bits zero), or None."""
        if packed is None or not packed.any():
            self._boxes.append((0, 0, 0, 0))
            self._chunks.append(b"")
            return
        rows, cols = np.flatnonzero(packed.any(axis=1)), np.flatnonzero(packed.any(axis=0))
        box = (int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
        self._boxes.append(box)
        self._chunks.append(zlib.compress(np.ascontiguousarray(packed[box[0] : box[1], box[2] : box[3]]), 1))

    def __len__(self) -> int:
        return len(self._boxes)

    def build(self, scale: float, image_size, valid=None) -> Silhouettes:
        """The Silhouettes of the frames added so far."""
        offsets = np.zeros(len(self._chunks) + 1, np.int64)
        np.cumsum([len(c) for c in self._chunks], out=offsets[1:])
        data = np.frombuffer(b"".join(self._chunks), np.uint8)
        boxes = np.array(self._boxes, np.int32).reshape(-1, 4)
        return Silhouettes._of(boxes, data, offsets, self.height, self.width, scale, image_size, valid)


class Silhouettes:
    """Masks (T, h, w) bool at ``scale`` mask px per image px of an image ``image_size`` =
    (width, height); ``valid`` (T,) False where the frame has no silhouette (nobody detected).
    Held compactly: per frame the bounding box of its mask (``boxes`` (T, 4) int32: first and
    past-last row, first and past-last byte of the bit-packed rows), whose packed bytes are
    zlib-compressed into ``data`` at ``offsets`` (T + 1,) (the demo's masks: ~0.35 KB a frame,
    so an hour-long take's in ~40 MB). ``frame(t)`` and ``masks`` unpack; ``packed`` gives the
    full packed array."""

    def __init__(self, masks, scale: float, image_size, valid=None, *, packed=None, width: int | None = None):
        if packed is None:
            masks = np.asarray(masks, bool)
            if masks.ndim != 3:
                raise ValueError(f"masks must be (T, h, w), got {masks.shape}")
            packed, width = None, masks.shape[-1]
            frames = (np.packbits(m, axis=-1) for m in masks)
            height = masks.shape[1]
        else:
            packed = np.asarray(packed, np.uint8)
            if packed.ndim != 3 or width is None or not 8 * (packed.shape[-1] - 1) < width <= 8 * packed.shape[-1]:
                raise ValueError(
                    f"packed masks must be (T, h, ceil(w / 8)) for their width w, got {packed.shape}, {width}"
                )
            frames, height = iter(packed), packed.shape[1]
        writer = SilhouetteWriter(height, width)
        for f in frames:
            writer.add_packed(f)
        built = writer.build(scale, image_size)
        self._hold(built.boxes, built.data, built.offsets, height, width, scale, image_size, valid)

    @classmethod
    def _of(cls, boxes, data, offsets, height, width, scale, image_size, valid=None) -> Silhouettes:
        """Silhouettes of their stored arrays (see the class)."""
        self = cls.__new__(cls)
        self._hold(boxes, data, offsets, height, width, scale, image_size, valid)
        return self

    def _hold(self, boxes, data, offsets, height, width, scale, image_size, valid) -> None:
        boxes, offsets, data = np.asarray(boxes), np.asarray(offsets), np.asarray(data)
        height, width = int(height), int(width)
        if (
            boxes.ndim != 2 or boxes.shape[1:] != (4,) or offsets.shape != (len(boxes) + 1,) or data.ndim != 1
            or (len(offsets) and (offsets[0] != 0 or offsets[-1] != len(data) or np.any(np.diff(offsets) < 0)))
            or np.any(boxes < 0) or np.any(boxes[:, 1] < boxes[:, 0]) or np.any(boxes[:, 3] < boxes[:, 2])
            or np.any(boxes[:, 1] > height) or np.any(boxes[:, 3] > (width + 7) // 8) or height < 1 or width < 1
        ):  # fmt: skip
            raise ValueError("silhouette boxes, offsets and data do not fit together or in the mask")
        self.boxes, self.data, self.offsets = boxes.astype(np.int32), data.astype(np.uint8), offsets.astype(np.int64)
        self.height, self.width = height, width
        self.scale, self.image_size = float(scale), (int(image_size[0]), int(image_size[1]))
        seen = self.boxes[:, 1] > self.boxes[:, 0]
        self.valid = seen if valid is None else np.asarray(valid, bool) & seen

    @classmethod
    def concatenate(cls, parts: list[Silhouettes]) -> Silhouettes:
        """One take's silhouettes from consecutive parts of it (same mask size)."""
        s0 = parts[0]
        sizes = np.cumsum([0] + [p.offsets[-1] for p in parts[:-1]])
        offsets = np.concatenate([[0]] + [p.offsets[1:] + base for p, base in zip(parts, sizes, strict=False)])
        return cls._of(
            np.concatenate([p.boxes for p in parts]), np.concatenate([p.data for p in parts]), offsets,
            s0.height, s0.width, s0.scale, s0.image_size, np.concatenate([p.valid for p in parts]),
        )  # fmt: skip

    @property
    def shape(self) -> tuple[int, int, int]:
        """(T, h, w) of the unpacked masks."""
        return (len(self.boxes), self.height, self.width)

    def packed_frame(self, t: int) -> np.ndarray:
        """(h, ceil(w / 8)) uint8: frame t's mask, bit-packed along the rows."""
        out = np.zeros((self.height, (self.width + 7) // 8), np.uint8)
        r0, r1, c0, c1 = (int(v) for v in self.boxes[t])
        if r1 > r0:
            try:
                raw = zlib.decompress(self.data[self.offsets[t] : self.offsets[t + 1]].tobytes())
                out[r0:r1, c0:c1] = np.frombuffer(raw, np.uint8).reshape(r1 - r0, c1 - c0)
            except (zlib.error, ValueError) as e:
                raise ValueError(f"frame {t}'s silhouette is corrupt ({e})") from None
        return out

    @property
    def packed(self) -> np.ndarray:
        """(T, h, ceil(w / 8)) uint8: every frame bit-packed at full size (4.6 KB a frame)."""
        out = np.zeros((len(self), self.height, (self.width + 7) // 8), np.uint8)
        for t in np.flatnonzero(self.boxes[:, 1] > self.boxes[:, 0]):
            out[t] = self.packed_frame(t)
        return out

    @property
    def masks(self) -> np.ndarray:
        """(T, h, w) bool: every frame unpacked (36 KB a frame; per frame, use ``frame``)."""
        return np.unpackbits(self.packed, axis=-1, count=self.width).view(bool)

    def frame(self, t: int) -> np.ndarray:
        """(h, w) bool: frame t's mask."""
        return np.unpackbits(self.packed_frame(t), axis=-1, count=self.width).view(bool)

    def __len__(self) -> int:
        return len(self.boxes)

    def subset(self, rows) -> Silhouettes:
        """The silhouettes of frames ``rows`` (indices, a boolean mask or a slice), in that order."""
        picked = np.arange(len(self))[rows]
        starts, stops = self.offsets[picked], self.offsets[picked + 1]
        lengths = stops - starts
        offsets = np.zeros(len(picked) + 1, np.int64)
        np.cumsum(lengths, out=offsets[1:])
        index = np.repeat(starts - offsets[:-1], lengths) + np.arange(offsets[-1])
        return Silhouettes._of(
            self.boxes[picked], self.data[index], offsets, self.height, self.width, self.scale, self.image_size,
            self.valid[picked],
        )  # fmt: skip

    def arrays(self, prefix: str = "sil_") -> dict[str, np.ndarray]:
        """These silhouettes as named arrays for an .npz (``from_arrays`` reads them back)."""
        return {
            prefix + "boxes": self.boxes, prefix + "data": self.data, prefix + "offsets": self.offsets,
            prefix + "height": np.int64(self.height), prefix + "width": np.int64(self.width),
            prefix + "valid": self.valid, prefix + "scale": np.float64(self.scale),
            prefix + "image_size": np.array(self.image_size),
        }  # fmt: skip

    @classmethod
    def from_arrays(cls, a, prefix: str = "sil_") -> Silhouettes | None:
        """The silhouettes ``arrays`` wrote into ``a`` (a dict or an open .npz), or None where it
        has none; also reads the full packed masks, and the unpacked bool masks, of files
        written before."""
        if not any(prefix + k in a for k in ("boxes", "packed", "masks")):
            return None
        size, valid = tuple(int(v) for v in a[prefix + "image_size"]), a.get(prefix + "valid")
        scale = a[prefix + "scale"]
        if prefix + "boxes" in a:
            return cls._of(
                a[prefix + "boxes"], a[prefix + "data"], np.asarray(a[prefix + "offsets"], np.int64),
                int(a[prefix + "height"]), int(a[prefix + "width"]), float(scale), size, valid,
            )  # fmt: skip
        if prefix + "packed" not in a:
            return cls(a[prefix + "masks"], float(scale), size, valid)
        return cls(None, float(scale), size, valid, packed=a[prefix + "packed"], width=int(a[prefix + "width"]))

    def rows_seen(self) -> np.ndarray:
        """(T, h) bool: which mask rows have any mask pixel."""
        out = np.zeros((len(self), self.height), bool)
        for t in np.flatnonzero(self.boxes[:, 1] > self.boxes[:, 0]):
            out[t] = self.packed_frame(t).any(axis=1)
        return out

    def distance_outside(self) -> np.ndarray:
        """(T, h, w) float32: distance (mask px) from each pixel to the nearest mask pixel (0 inside)."""
        import cv2

        out = np.zeros(self.shape, np.float32)
        for t in np.flatnonzero(self.valid):
            out[t] = cv2.distanceTransform((~self.frame(t)).astype(np.uint8), cv2.DIST_L2, 5)
        return out

    def distance_at(self, points: np.ndarray) -> np.ndarray:
        """(T, n) distance (mask px) from image points (T, n, 2) px to each frame's mask (0
        inside; NaN on frames without a silhouette), one frame's distance map at a time."""
        import cv2

        h, w = self.shape[1:]
        px = np.clip(np.round((np.asarray(points, float) + 0.5) * self.scale - 0.5).astype(int), 0, [w - 1, h - 1])
        out = np.full(px.shape[:2], np.nan)
        for t in np.flatnonzero(self.valid):
            d = cv2.distanceTransform((~self.frame(t)).astype(np.uint8), cv2.DIST_L2, 5)
            out[t] = d[px[t, :, 1], px[t, :, 0]]
        return out

    def contour_points(self, count: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """Points evenly spaced along each frame's outer contours: (T, count, 2) image px and
        (T,) whether the frame has any."""
        import cv2

        pts = np.zeros((len(self), count, 2))
        ok = np.zeros(len(self), bool)
        for t in np.flatnonzero(self.valid):
            contours, _ = cv2.findContours(self.frame(t).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            if not contours:
                continue
            ring = np.concatenate([c[:, 0] for c in contours]).astype(float)
            if len(ring) < 3:
                continue
            pick = np.linspace(0, len(ring), count, endpoint=False).astype(int)
            pts[t] = (ring[pick] + 0.5) / self.scale - 0.5  # mask pixel centres -> image px
            ok[t] = True
        return pts, ok

    def undistort(self, K: np.ndarray, dist: np.ndarray) -> Silhouettes:
        """The masks moved into undistorted pixel space of camera K (3, 3) with OpenCV
        distortion coefficients ``dist`` (the space undistorted keypoints live in)."""
        import cv2

        h, w = self.shape[1:]
        Ks = np.asarray(K, float).copy()
        Ks[:2] *= self.scale
        Ks[:2, 2] += 0.5 * self.scale - 0.5  # pixel centres
        mx, my = cv2.initUndistortRectifyMap(Ks, np.asarray(dist, float), None, Ks, (w, h), cv2.CV_32FC1)
        out = SilhouetteWriter(h, w)
        for t in range(len(self)):
            moved = cv2.remap(self.frame(t).astype(np.uint8), mx, my, cv2.INTER_NEAREST) if self.valid[t] else None
            out.add(None if moved is None else moved > 0)
        return out.build(self.scale, self.image_size, self.valid)

    def save(self, path: str | Path) -> None:
        """One .npz of these silhouettes (``load`` reads it back)."""
        np.savez_compressed(path, **self.arrays())

    @classmethod
    def load(cls, path: str | Path) -> Silhouettes:
        """The silhouettes ``save`` wrote to ``path``."""
        with np.load(path) as d:
            return cls.from_arrays(d)


def masks_from_background(
    video: str | Path,
    frames: range,
    max_side: int = MASK_MAX_SIDE,
    learning_rate: float = 0.002,
    progress=None,
    cancel=None,
) -> Silhouettes:
    """Fallback silhouettes by background subtraction, for a static camera and no detector:
    OpenCV's MOG2 seeded with the per-pixel temporal median of the clip (so a performer who
    never leaves the frame is not learnt as background), then run over the frames with a slow
    learning rate; the largest foreground blob per frame is kept. progress(done, total)."""
    import cv2

    from .video import iter_frames, probe

    info = probe(video)
    (h, w), scale = mask_shape((info.width, info.height), max_side)

    def small_frames():  # one pass over the clip, frame by frame (a long take is never held whole)
        for _, frame in iter_frames(video, frames, rgb=False):
            check_cancel(cancel)
            yield cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA)

    # pass 1: the per-pixel median of up to 60 frames spread over the clip
    expected = max(1, min(len(frames), info.frame_count or len(frames)))
    samples = set(np.linspace(0, expected - 1, min(expected, 60)).astype(int).tolist())
    picked, T = [], 0
    for T, small in enumerate(small_frames(), start=1):
        if T - 1 in samples:
            picked.append(small)
        if progress:
            progress(T, 2 * expected)
    if not T:
        raise ValueError(f"{video}: no frames in {frames.start}:{frames.stop}")
    background = np.median(np.stack(picked), axis=0)
    subtractor = cv2.createBackgroundSubtractorMOG2(detectShadows=True)
    for _ in range(30):
        subtractor.apply(background.astype(np.uint8), learningRate=0.1)
    # pass 2: the subtractor over every frame, the largest foreground blob kept, bit-packed
    found = SilhouetteWriter(h, w)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    for t, small in enumerate(small_frames()):
        if t >= T:
            break
        fg = (subtractor.apply(small, learningRate=learning_rate) == 255).astype(np.uint8)  # 127 = shadow
        fg = cv2.morphologyEx(cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel), cv2.MORPH_CLOSE, kernel)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(fg)
        found.add(labels == 1 + np.argmax(stats[1:, cv2.CC_STAT_AREA]) if n > 1 else None)
        if progress:
            progress(T + t + 1, 2 * T)
    while len(found) < T:  # the second pass read fewer frames than the first
        found.add(None)
    return found.build(scale, (info.width, info.height))
