"""A vectorized z-buffer triangle rasterizer (numpy only): which triangle covers each pixel,
where inside it (barycentrics) and at what depth. Used for synthetic renders of the posed
template (references/render.py) and for its silhouettes (silhouette.render_masks).

Pixel (x, y) is covered by a triangle when its centre - the integer coordinate, OpenCV's
convention - lies inside the projected triangle. Triangles are grouped by the size of their
pixel bounding box, and each group is tested against all of its candidate pixels at once;
the nearest candidate per pixel wins (``np.minimum.at``). No back-face culling, so meshes of
either winding (or mixed, as scans often are) render the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Raster:
    """face (H, W) int32: the covering triangle (-1: none); bary (H, W, 3) float32 barycentric
    weights of its three vertices; depth (H, W) float32 metres (inf where empty)."""

    face: np.ndarray
    bary: np.ndarray
    depth: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: covered pixels."""
        return self.face >= 0


def project(vertices: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame vertices (V, 3) (OpenCV axes, metres) -> pixels (V, 2) and depth (V,)."""
    v = np.asarray(vertices, dtype=np.float64)
    z = v[:, 2]
    uv = v[:, :2] / np.maximum(z, 1e-9)[:, None] * K[[0, 1], [0, 1]] + K[:2, 2]
    return uv, z


def rasterize(uv: np.ndarray, z: np.ndarray, faces: np.ndarray, size: tuple[int, int], near: float = 1e-3) -> Raster:
    """Rasterize triangles ``faces`` (F, 3) over projected vertices ``uv`` (V, 2) px with depths
    ``z`` (V,) m into an image of ``size`` = (width, height). Triangles with a vertex nearer than
    ``near`` are skipped."""
    w, h = int(size[0]), int(size[1])
    tri = np.asarray(uv, dtype=np.float32)[faces]
    tz = np.asarray(z, dtype=np.float32)[faces]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    finite = np.isfinite(tri).all(axis=(1, 2))
    lo = np.ceil(np.where(finite[:, None], tri.min(1), 0)).astype(np.int64)
    hi = np.floor(np.where(finite[:, None], tri.max(1), -1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [w - 1, h - 1])
    ok = finite & (tz > near).all(1) & (hi[:, 0] >= lo[:, 0]) & (hi[:, 1] >= lo[:, 1]) & (np.abs(area) > 1e-9)
    extent = hi - lo + 1
    keys = extent[:, 0] * (h + 1) + extent[:, 1]
    chosen = np.flatnonzero(ok)
    order = chosen[np.argsort(keys[chosen], kind="stable")]
    cuts = np.flatnonzero(np.diff(keys[order])) + 1
    inv_area = 1.0 / np.where(ok, area, 1.0)
    pix_parts, z_parts, f_parts, b1_parts, b2_parts = [], [], [], [], []
    for sel in np.split(order, cuts) if len(order) else []:
        bw, bh = (int(v) for v in extent[sel[0]])
        oy, ox = np.divmod(np.arange(bw * bh), bw)
        px, py = lo[sel, 0:1] + ox, lo[sel, 1:2] + oy  # (n, bw*bh) candidate pixels
        A, B, C = a[sel], b[sel], c[sel]
        dx, dy = px.astype(np.float32) - A[:, 0:1], py.astype(np.float32) - A[:, 1:2]
        w1 = (dx * (C[:, 1:2] - A[:, 1:2]) - dy * (C[:, 0:1] - A[:, 0:1])) * inv_area[sel, None]
        w2 = ((B[:, 0:1] - A[:, 0:1]) * dy - (B[:, 1:2] - A[:, 1:2]) * dx) * inv_area[sel, None]
        r, k = np.nonzero((w1 >= -1e-5) & (w2 >= -1e-5) & (w1 + w2 <= 1 + 1e-5))
        b1, b2 = w1[r, k], w2[r, k]
        zz = tz[sel][r]
        z_parts.append(zz[:, 0] + b1 * (zz[:, 1] - zz[:, 0]) + b2 * (zz[:, 2] - zz[:, 0]))
        pix_parts.append(py[r, k] * w + px[r, k])
        f_parts.append(sel[r])
        b1_parts.append(b1)
        b2_parts.append(b2)
    face = np.full(w * h, -1, np.int32)
    bary = np.zeros((w * h, 3), np.float32)
    depth = np.full(w * h, np.inf, np.float32)
    if pix_parts:
        pix = np.concatenate(pix_parts)
        zc = np.concatenate(z_parts).astype(np.float32)
        np.minimum.at(depth, pix, zc)
        win = zc <= depth[pix]  # the nearest candidate of each pixel (ties: any of them)
        p = pix[win]
        face[p] = np.concatenate(f_parts)[win]
        b1, b2 = np.concatenate(b1_parts)[win], np.concatenate(b2_parts)[win]
        bary[p, 0], bary[p, 1], bary[p, 2] = 1.0 - b1 - b2, b1, b2
    return Raster(face.reshape(h, w), bary.reshape(h, w, 3), depth.reshape(h, w))
