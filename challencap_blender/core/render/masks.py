"""Silhouettes of posed meshes, rasterized at the detector's mask size (E_S's model side and the
silhouette-IoU check)."""

from __future__ import annotations

import numpy as np

from ..detect.silhouette import MASK_MAX_SIDE, Silhouettes, mask_shape
from .raster import project, rasterize


def render_masks(
    vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, image_size: tuple[int, int], max_side: int = MASK_MAX_SIDE
) -> Silhouettes:
    """Rasterize posed meshes: vertices (T, V, 3) camera frame (OpenCV axes, metres), faces
    (F, 3), K (3, 3) -> their silhouettes at the stored size (core.render.raster's z-buffer coverage;
    a single cv2.fillPoly of all triangles would fill overlapping ones even-odd, with holes)."""
    (h, w), scale = mask_shape(image_size, max_side)
    verts = np.asarray(vertices, float)
    if verts.ndim == 2:
        verts = verts[None]
    masks = np.zeros((len(verts), h, w), bool)
    for t, v in enumerate(verts):
        uv, z = project(v, K)
        masks[t] = rasterize((uv + 0.5) * scale - 0.5, z, faces, (w, h)).mask  # pixel centres at the mask's scale
    return Silhouettes(masks, scale, (int(image_size[0]), int(image_size[1])))
