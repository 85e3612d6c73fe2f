"""Person silhouettes: masks from the detector (mediapipe's segmentation) or from background
subtraction (OpenCV MOG2, the fallback), at reduced resolution, with what the silhouette term of
the refinement needs (distance transforms, contour samples), and a rasterizer for the posed
template's own mask (silhouette IoU, synthetic masks, tests).

Masks are stored at ``MASK_MAX_SIDE`` pixels on the longer side, 8 pixels to a byte: a 1000-frame
capture keeps its silhouettes in ~5 MB, and the boundary term is a few-pixel alignment in any case. ``scale`` is
mask pixels per image pixel.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .progress import check_cancel

MASK_MAX_SIDE = 256


def mask_shape(image_size: tuple[int, int], max_side: int = MASK_MAX_SIDE) -> tuple[tuple[int, int], float]:
    """((h, w), scale) of the stored masks for an image of ``image_size`` = (width, height) px."""
    width, height = int(image_size[0]), int(image_size[1])
    scale = min(1.0, max_side / max(width, height))
    return (max(1, round(height * scale)), max(1, round(width * scale))), scale


def downsample_mask(mask: np.ndarray, max_side: int = MASK_MAX_SIDE, threshold: float = 0.5) -> np.ndarray:
    """A full-resolution mask (H, W) (bool or a [0, 1] probability) -> bool (h, w) at the stored size."""
    import cv2

    (h, w), _ = mask_shape((mask.shape[1], mask.shape[0]), max_side)
    small = cv2.resize(np.asarray(mask, np.float32), (w, h), interpolation=cv2.INTER_AREA)
    return small >= threshold


class Silhouettes:
    """Masks (T, h, w) bool at ``scale`` mask px per image px of an image ``image_size`` =
    (width, height); ``valid`` (T,) False where the frame has no silhouette (nobody detected).
    Held bit-packed along the rows (``packed`` (T, h, ceil(w / 8)) uint8, 4.6 KB a frame at
    the stored size), so an hour-long take's masks fit in about 0.5 GB; ``frame(t)`` and
    ``masks`` unpack."""

    def __init__(self, masks, scale: float, image_size, valid=None, *, packed=None, width: int | None = None):
        if packed is None:
            masks = np.asarray(masks, bool)
            if masks.ndim != 3:
                raise ValueError(f"masks must be (T, h, w), got {masks.shape}")
            packed, width = np.packbits(masks, axis=-1), masks.shape[-1]
        packed = np.asarray(packed, np.uint8)
        if packed.ndim != 3 or width is None or not 8 * (packed.shape[-1] - 1) < width <= 8 * packed.shape[-1]:
            raise ValueError(f"packed masks must be (T, h, ceil(w / 8)) for their width w, got {packed.shape}, {width}")
        self.packed, self.width = packed, int(width)
        self.scale, self.image_size = float(scale), (int(image_size[0]), int(image_size[1]))
        seen = packed.any(axis=(1, 2))  # the padding bits are zero
        self.valid = seen if valid is None else np.asarray(valid, bool) & seen

    @classmethod
    def concatenate(cls, parts: list["Silhouettes"]) -> "Silhouettes":
        """One take's silhouettes from consecutive parts of it (same mask size)."""
        s0 = parts[0]
        return cls(
            None, s0.scale, s0.image_size, np.concatenate([p.valid for p in parts]),
            packed=np.concatenate([p.packed for p in parts]), width=s0.width,
        )  # fmt: skip

    @property
    def shape(self) -> tuple[int, int, int]:
        """(T, h, w) of the unpacked masks."""
        return (len(self.packed), self.packed.shape[1], self.width)

    @property
    def masks(self) -> np.ndarray:
        """(T, h, w) bool: every frame unpacked (36 KB a frame; per frame, use ``frame``)."""
        return np.unpackbits(self.packed, axis=-1, count=self.width).view(bool)

    def frame(self, t: int) -> np.ndarray:
        """(h, w) bool: frame t's mask."""
        return np.unpackbits(self.packed[t], axis=-1, count=self.width).view(bool)

    def __len__(self) -> int:
        return len(self.packed)

    def subset(self, rows) -> "Silhouettes":
        rows_packed, valid = self.packed[rows], self.valid[rows]
        return Silhouettes(None, self.scale, self.image_size, valid, packed=rows_packed, width=self.width)

    def arrays(self, prefix: str = "sil_") -> dict[str, np.ndarray]:
        """These silhouettes as named arrays for an .npz (``from_arrays`` reads them back)."""
        return {
            prefix + "packed": self.packed, prefix + "width": np.int64(self.width), prefix + "valid": self.valid,
            prefix + "scale": np.float64(self.scale), prefix + "image_size": np.array(self.image_size),
        }  # fmt: skip

    @classmethod
    def from_arrays(cls, a, prefix: str = "sil_") -> "Silhouettes | None":
        """The silhouettes ``arrays`` wrote into ``a`` (a dict or an open .npz), or None where it
        has none; also reads the unpacked bool masks of files written before they were packed."""
        if prefix + "packed" not in a and prefix + "masks" not in a:
            return None
        size, valid = tuple(int(v) for v in a[prefix + "image_size"]), a.get(prefix + "valid")
        if prefix + "packed" not in a:
            return cls(a[prefix + "masks"], float(a[prefix + "scale"]), size, valid)
        return cls(
            None, float(a[prefix + "scale"]), size, valid, packed=a[prefix + "packed"], width=int(a[prefix + "width"])
        )

    def rows_seen(self) -> np.ndarray:
        """(T, h) bool: which mask rows have any mask pixel."""
        return self.packed.any(axis=2)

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

    def undistort(self, K: np.ndarray, dist: np.ndarray) -> "Silhouettes":
        """The masks moved into undistorted pixel space of camera K (3, 3) with OpenCV
        distortion coefficients ``dist`` (the space undistorted keypoints live in)."""
        import cv2

        h, w = self.shape[1:]
        Ks = np.asarray(K, float).copy()
        Ks[:2] *= self.scale
        Ks[:2, 2] += 0.5 * self.scale - 0.5  # pixel centres
        mx, my = cv2.initUndistortRectifyMap(Ks, np.asarray(dist, float), None, Ks, (w, h), cv2.CV_32FC1)
        out = np.zeros_like(self.packed)
        for t in np.flatnonzero(self.valid):
            out[t] = np.packbits(cv2.remap(self.frame(t).astype(np.uint8), mx, my, cv2.INTER_NEAREST) > 0, axis=-1)
        return Silhouettes(None, self.scale, self.image_size, self.valid, packed=out, width=self.width)

    def save(self, path: str | Path) -> None:
        np.savez_compressed(
            path,
            masks=self.packed,
            shape=np.array(self.shape),
            scale=self.scale,
            image_size=np.array(self.image_size),
            valid=self.valid,
        )

    @classmethod
    def load(cls, path: str | Path) -> "Silhouettes":
        with np.load(path) as d:
            width = int(d["shape"][-1])
            return cls(None, float(d["scale"]), tuple(d["image_size"]), d["valid"], packed=d["masks"], width=width)


def render_masks(
    vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, image_size: tuple[int, int], max_side: int = MASK_MAX_SIDE
) -> Silhouettes:
    """Rasterize posed meshes: vertices (T, V, 3) camera frame (OpenCV axes, metres), faces
    (F, 3), K (3, 3) -> their silhouettes at the stored size (core.raster's z-buffer coverage;
    a single cv2.fillPoly of all triangles would fill overlapping ones even-odd, with holes)."""
    from .raster import project, rasterize

    (h, w), scale = mask_shape(image_size, max_side)
    verts = np.asarray(vertices, float)
    if verts.ndim == 2:
        verts = verts[None]
    masks = np.zeros((len(verts), h, w), bool)
    for t, v in enumerate(verts):
        uv, z = project(v, K)
        masks[t] = rasterize((uv + 0.5) * scale - 0.5, z, faces, (w, h)).mask  # pixel centres at the mask's scale
    return Silhouettes(masks, scale, (int(image_size[0]), int(image_size[1])))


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
    packed = np.zeros((T, h, (w + 7) // 8), np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    for t, small in enumerate(small_frames()):
        if t >= T:
            break
        fg = (subtractor.apply(small, learningRate=learning_rate) == 255).astype(np.uint8)  # 127 = shadow
        fg = cv2.morphologyEx(cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel), cv2.MORPH_CLOSE, kernel)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(fg)
        if n > 1:
            packed[t] = np.packbits(labels == 1 + np.argmax(stats[1:, cv2.CC_STAT_AREA]), axis=-1)
        if progress:
            progress(T + t + 1, 2 * T)
    return Silhouettes(None, scale, (info.width, info.height), packed=packed, width=w)
