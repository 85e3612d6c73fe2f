"""Skin-weight transfer from a fitted body to a scan (robust transfer via inpainting).

1. Each scan vertex takes the weights at its closest point on the fitted body - accepted only
   if that point is within ``max_distance`` and the surface normals agree within
   ``max_angle_deg`` (Abdrashitov et al. 2023, "Robust skin weights transfer via weight
   inpainting").
2. The other vertices (clothes, hair, holes, extremities the body does not reach) get weights by
   inpainting: a harmonic (cotangent-Laplacian) solve on the scan's own mesh with the accepted
   vertices held fixed, so weights diffuse smoothly over the scan's surface. Parts with no
   accepted vertex at all fall back to their nearest accepted vertex (a tiny screening term).
3. Clip to [0, 1], keep at most ``max_influences`` per vertex (optional), renormalize.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree


@dataclass
class TransferOptions:
    max_distance: float = 0.05  # m (~3% of a person's height)
    max_angle_deg: float = 35.0
    max_influences: int | None = None
    candidates: int = 8  # nearest triangles tested per point


#: points handled at once by closest_points, interpolate and the influence limit: their (N, k, 3)
#: candidates or (N, 3, J) corner weights would take gigabytes for a scan of millions of vertices
CLOSEST_CHUNK = 100_000
NEAREST_POINTS = 100_000


def closest_points(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, k: int = 8, progress=None):
    """Closest points of ``points`` (N, 3) on a triangle mesh: (face index (N,), barycentric
    coordinates (N, 3), distance (N,)). Exact among the ``k`` triangles nearest by centroid;
    in chunks of CLOSEST_CHUNK points (the same result, bounded memory), ``progress(done,
    total)`` after each."""
    tri = vertices[faces]
    tree = cKDTree(tri.mean(1))
    k = min(k, len(faces))
    N = len(points)
    face, bary, dist = np.empty(N, np.int64), np.empty((N, 3)), np.empty(N)
    for lo in range(0, N, CLOSEST_CHUNK):
        p = points[lo : lo + CLOSEST_CHUNK]
        cand = tree.query(p, k=k)[1].reshape(len(p), -1)
        a, b, c = (tri[cand, i] for i in range(3))  # (n, k, 3)
        closest, bc = _closest_on_triangles(p[:, None], a, b, c)
        d = np.linalg.norm(closest - p[:, None], axis=-1)
        best = d.argmin(1)
        rows = np.arange(len(p))
        face[lo : lo + len(p)], bary[lo : lo + len(p)], dist[lo : lo + len(p)] = (
            cand[rows, best], bc[rows, best], d[rows, best]
        )  # fmt: skip
        if progress is not None:
            progress(lo + len(p), N)
    return face, bary, dist


def interpolate(values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Per-vertex ``values`` (Vb, C) at points on a mesh given by their triangle ``face`` (N,) and
    barycentric coordinates ``bary`` (N, 3): (N, C), in chunks of CLOSEST_CHUNK points."""
    out = np.empty((len(face), values.shape[1]))
    for lo in range(0, len(face), CLOSEST_CHUNK):
        rows = slice(lo, lo + CLOSEST_CHUNK)
        out[rows] = np.einsum("nk,nkc->nc", bary[rows], values[faces[face[rows]]])
    return out


def keep_largest(weights: np.ndarray, count: int) -> None:
    """Zero all but the ``count`` largest entries of each row of ``weights`` (V, J), in place."""
    for lo in range(0, len(weights), CLOSEST_CHUNK):
        block = weights[lo : lo + CLOSEST_CHUNK]
        drop = np.argpartition(block, -count, axis=1)[:, :-count]
        np.put_along_axis(block, drop, 0.0, axis=1)


def _closest_on_triangles(p, a, b, c):
    """Vectorized closest point on triangles (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    safe = np.where(np.abs(denom) > 1e-30, denom, 1.0)
    v, w = vb / safe, vc / safe
    bary = np.stack([1 - v - w, v, w], -1)

    # regions, most specific last so they override the face interior
    def setb(mask, u, vv, ww):
        bary[mask] = np.stack([u, vv, ww], -1)[mask]

    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = np.clip(d1 / (d1 - d3), 0, 1)
        t_ac = np.clip(d2 / (d2 - d6), 0, 1)
        t_bc = np.clip((d4 - d3) / ((d4 - d3) + (d5 - d6)), 0, 1)
    one, zero = np.ones_like(d1), np.zeros_like(d1)
    setb((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), zero, 1 - t_bc, t_bc)
    setb((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1 - t_ac, zero, t_ac)
    setb((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1 - t_ab, t_ab, zero)
    setb((d6 >= 0) & (d5 <= d6), zero, zero, one)
    setb((d3 >= 0) & (d4 <= d3), zero, one, zero)
    setb((d1 <= 0) & (d2 <= 0), one, zero, zero)
    bary = np.nan_to_num(bary, nan=1.0 / 3)
    closest = bary[..., 0:1] * a + bary[..., 1:2] * b + bary[..., 2:3] * c
    return closest, bary


def cotangent_laplacian(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Symmetric positive semi-definite cotangent Laplacian (V, V); cotangents clamped at 0 so
    badly shaped triangles cannot make weights overshoot."""
    V = len(vertices)
    rows, cols, vals = [], [], []
    tri = vertices[faces]
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        u, v = tri[:, j] - tri[:, i], tri[:, k] - tri[:, i]
        cot = (u * v).sum(1) / np.maximum(np.linalg.norm(np.cross(u, v), axis=1), 1e-12)
        w = 0.5 * np.clip(cot, 0.0, 1e3)
        rows += [faces[:, j], faces[:, k]]
        cols += [faces[:, k], faces[:, j]]
        vals += [w, w]
    W = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(V, V)).tocsr()
    W = W + sp.coo_matrix((np.full(V, 1e-12), (np.arange(V), np.arange(V))), shape=(V, V))
    return (sp.diags(np.asarray(W.sum(1)).ravel()) - W).tocsr()


class Surface(NamedTuple):
    """A triangle mesh with its vertex normals: vertices (V, 3), faces (F, 3), normals (V, 3)."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray


def transfer_weights(
    scan: Surface,
    body: Surface,
    body_weights: np.ndarray,
    options: TransferOptions | None = None,
    progress=None,
):
    """Weights (V, J) for the ``scan`` and the mask (V,) of vertices taken directly from the fitted
    ``body``'s (its ``body_weights`` (B, J), interpolated at the scan's closest body points).
    Memory beyond the (V, J) result stays bounded for scans of millions of vertices: the
    per-point work runs in chunks, and the Laplacian is built only around the inpainted vertices.
    ``progress(done, total)``: the closest points' chunks, then the inpainting's two steps (a
    caller's cancel check goes there)."""
    opts = options or TransferOptions()
    scan_vertices, scan_faces, scan_normals = scan
    body_vertices, body_faces, body_normals = body
    chunks = -(-len(scan_vertices) // CLOSEST_CHUNK)
    report = (lambda done: progress(done, chunks + 2)) if progress is not None else (lambda done: None)
    face, bary, dist = closest_points(
        scan_vertices, body_vertices, body_faces, opts.candidates,
        lambda done, total: report(-(-done // CLOSEST_CHUNK)),
    )  # fmt: skip
    n_close = interpolate(body_normals, body_faces, face, bary)
    n_close /= np.maximum(np.linalg.norm(n_close, axis=1, keepdims=True), 1e-12)
    agree = (n_close * scan_normals).sum(1) >= np.cos(np.radians(opts.max_angle_deg))
    del n_close
    known = (dist <= opts.max_distance) & agree
    if not known.any():
        raise ValueError("no scan vertex lies on the fitted body: the body fit failed")
    weights = interpolate(body_weights, body_faces, face, bary)  # the body's, kept where known
    unknown = np.flatnonzero(~known)
    w_close_unknown = weights[unknown]  # the fallback of an inpainted vertex that ends up weightless
    if len(unknown):
        # an unknown vertex's Laplacian row needs only the triangles around it
        around = (~known)[scan_faces].any(1)
        L = cotangent_laplacian(scan_vertices, scan_faces[around])[unknown]
        report(chunks + 1)
        kn = np.flatnonzero(known)
        L_uu = L[:, unknown]
        L_uk = L[:, kn]
        # screening towards the nearest accepted vertex: negligible where the harmonic solve is
        # well posed, decisive for parts with no accepted vertex
        # (among at most NEAREST_POINTS of them: a search from far off the surface visits every
        # point in the gap, and this target only needs a nearby accepted weight)
        pool = kn if len(kn) <= NEAREST_POINTS else kn[:: -(-len(kn) // NEAREST_POINTS)]
        nearest = pool[cKDTree(scan_vertices[pool]).query(scan_vertices[unknown])[1]]
        eps = 1e-6 * max(float(np.abs(L_uu.diagonal()).mean()), 1e-12)
        A = (L_uu + eps * sp.identity(len(unknown))).tocsc()
        rhs = -(L_uk @ weights[kn]) + eps * weights[nearest]
        weights[unknown] = splu(A).solve(np.asarray(rhs))
    report(chunks + 2)
    np.clip(weights, 0.0, None, out=weights)
    if opts.max_influences:
        keep_largest(weights, opts.max_influences)
    total = weights.sum(1, keepdims=True)
    weights /= np.maximum(total, 1e-12)
    weightless = np.flatnonzero(total[unknown, 0] <= 1e-12)
    weights[unknown[weightless]] = w_close_unknown[weightless]
    return weights, known
