"""The template's surface for E_2D (regressed landmarks) and E_S (boundary vertices): sampled
vertices posed by linear blend skinning, with their analytic Jacobians."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.kinematics import DESCENDANT, POSE_PARAMS
from ..model.skeleton import DOF_JOINT, NUM_JOINTS, OBSERVABLE_DOF


@dataclass
class SurfaceModel:
    """The template's surface as E_S sees it: ``rest`` (N, 3) vertices of the body frame,
    ``normals`` (N, 3) rest normals, ``bones`` (N, 4) and ``weights`` (N, 4) their four largest
    skin weights (renormalized)."""

    rest: np.ndarray
    normals: np.ndarray
    bones: np.ndarray
    weights: np.ndarray
    rest_joints: np.ndarray

    @classmethod
    def from_template(cls, template, count: int = 1500, pick: np.ndarray | None = None) -> SurfaceModel:
        """Every k-th vertex of ``template`` (about ``count`` of them), or the vertices ``pick``,
        with area-weighted normals."""
        v, f = template.vertices, template.faces
        face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        normals = np.zeros_like(v)
        for k in range(3):
            np.add.at(normals, f[:, k], face_n)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        if pick is None:
            pick = np.arange(0, len(v), max(1, len(v) // count))
        w = template.weights[pick]
        bones = np.argsort(-w, axis=1)[:, :4]
        top = np.take_along_axis(w, bones, axis=1)
        return cls(v[pick], normals[pick], bones, top / top.sum(1, keepdims=True), template.joints)

    def pose_all(self, glob: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posed vertices (T, N, 3) and normals (T, N, 3) for global joint rotations
        (T, 15, 3, 3) and positions (T, 15, 3): LBS as one matrix product over the bones."""
        T = len(glob)
        dense = np.zeros((len(self.rest), NUM_JOINTS))
        np.put_along_axis(dense, self.bones, self.weights, axis=1)
        trans = pos - np.einsum("tjab,jb->tja", glob, self.rest_joints)
        affine = np.concatenate([glob, trans[..., None]], axis=-1).reshape(T, NUM_JOINTS, 12)
        A = np.matmul(dense[None], affine).reshape(T, -1, 3, 4)
        verts = (A[..., :3] * self.rest[None, :, None]).sum(-1) + A[..., 3]
        normals = (A[..., :3] * self.normals[None, :, None]).sum(-1)
        normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
        return verts, normals

    def pose_rows(self, glob: np.ndarray, pos: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posed copies per bone (T, n, 4, 3) and blended vertices (T, n, 3) of the vertices
        ``rows`` (T, n) of each frame."""
        bones, w = self.bones[rows], self.weights[rows]  # (T, n, 4)
        local = (self.rest[rows][:, :, None] - self.rest_joints[bones]).reshape(-1, 3)
        # one flat gather of the (frame, bone) rotations: several times faster than glob[t, bones]
        flat = (np.arange(len(glob))[:, None, None] * NUM_JOINTS + bones).ravel()
        rotations = glob.reshape(-1, 9).take(flat, axis=0).reshape(-1, 3, 3)
        copies = np.einsum("kij,kj->ki", rotations, local) + pos.reshape(-1, 3).take(flat, axis=0)
        copies = copies.reshape(bones.shape + (3,))
        return copies, (w[..., None] * copies).sum(2)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (broadcasting), faster than np.cross on big batches."""
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


# a vertex skinned to bone j moves with DoF d if j is d's joint or below it
MOVES_VERTEX = (
    DESCENDANT[:, DOF_JOINT[OBSERVABLE_DOF]] | (np.arange(NUM_JOINTS)[:, None] == DOF_JOINT[OBSERVABLE_DOF][None])
).astype(float)


def vertex_jacobian(copies, weights, bones, verts, t, pos, axes, regressor=None) -> np.ndarray:
    """d vertex / d parameters (T, n, 3, 28) for posed copies (T, n, 4, 3), their weights and
    bones (T, n, 4), blended vertices (T, n, 3), root translation (T, 3), joint positions
    (T, 15, 3) and DoF axes (T, 30, 3). With a ``regressor`` (k, n): the Jacobian (T, k, 3, 28)
    of the points ``regressor @ verts`` instead, exactly; every term is linear in the vertex,
    so it is blended before the cross products and the (T, n, 3, 28) array is never made."""
    wm = weights[..., None] * MOVES_VERTEX[bones]  # (T, n, 4, 22)
    moved = np.matmul(wm.swapaxes(-1, -2), copies) - wm.sum(2)[..., None] * pos[:, DOF_JOINT[OBSERVABLE_DOF]][:, None]
    share = np.ones((verts.shape[1], 1))  # each point's sum of vertex weights
    if regressor is not None:
        T, n = moved.shape[:2]
        moved = np.matmul(regressor, moved.reshape(T, n, -1)).reshape(T, len(regressor), *moved.shape[2:])
        verts = np.matmul(regressor, verts)
        share = regressor.sum(1)[:, None]
    T, n = verts.shape[:2]
    J = np.empty((T, n, 3, POSE_PARAMS))
    rel_root = verts - share[None] * t[:, None]
    J[..., 0:3] = np.cross(np.eye(3)[None, None], rel_root[:, :, None]).swapaxes(2, 3)
    J[..., 3:6] = share[None, :, :, None] * np.eye(3)
    J[..., 6:] = cross(axes[:, OBSERVABLE_DOF][:, None], moved).swapaxes(2, 3)
    return J


def projection_jacobian(X: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (..., 2) of camera-frame points X (..., 3) and d pixel / d X (..., 2, 3)."""
    z = np.maximum(X[..., 2], 1e-3)
    f, c = K[[0, 1], [0, 1]], K[:2, 2]
    uv = X[..., :2] / z[..., None] * f + c
    D = np.zeros(X.shape[:-1] + (2, 3))
    D[..., 0, 0] = f[0] / z
    D[..., 1, 1] = f[1] / z
    D[..., :, 2] = -(uv - c) / z[..., None]
    return uv, D


def bilinear(img: np.ndarray, grid_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples of images (T, h, w) at (T, n, 2) pixel positions and their exact
    gradient (T, n, 2) (clamped at the border)."""
    T, h, w = img.shape
    x = np.clip(grid_xy[..., 0], 0, w - 1.000001)
    y = np.clip(grid_xy[..., 1], 0, h - 1.000001)
    inside_x = (grid_xy[..., 0] >= 0) & (grid_xy[..., 0] <= w - 1.000001)
    inside_y = (grid_xy[..., 1] >= 0) & (grid_xy[..., 1] <= h - 1.000001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    tt = np.arange(T)[:, None]
    a, b = img[tt, y0, x0], img[tt, y0, x0 + 1]
    c, d = img[tt, y0 + 1, x0], img[tt, y0 + 1, x0 + 1]
    val = a * (1 - fx) * (1 - fy) + b * fx * (1 - fy) + c * (1 - fx) * fy + d * fx * fy
    gx = ((b - a) * (1 - fy) + (d - c) * fy) * inside_x
    gy = ((c - a) * (1 - fx) + (d - b) * fx) * inside_y
    return val, np.stack([gx, gy], -1)
