"""Calibrating a session's cameras from the performer alone (no file, no board): each view's
intrinsics assumed (the capture camera's default, a phone's 60° across the longer side, or
given), the views' poses from the 2D keypoints they share (the essential matrix between the
first view and each other, OpenCV, RANSAC), and the metric scale from the body's bone lengths
(the triangulated performer made as long as the capture skeleton; the first view is the world).
Then every pose and point is refined together (bundle adjustment, scipy.optimize.least_squares).

It is the last resort: a performer's joints are few, noisy and not the same body points from
every side, so the poses are rougher than a calibration tool's (see scripts/bench/self_calibration.py).
"""

from __future__ import annotations

import numpy as np

from ..core.model.camera import Camera

#: keypoint confidence a correspondence needs
MIN_CONFIDENCE = 0.6
#: correspondences a view pair needs for its essential matrix
MIN_CORRESPONDENCES = 60
#: frames the calibration uses at most (spread evenly over the session: poses do not need them all)
MAX_FRAMES = 120


def _normalized(cam: Camera, pixels: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) -> normalized image coordinates (N, 2) (K's inverse)."""
    return (pixels - cam.K[:2, 2]) / np.array([cam.K[0, 0], cam.K[1, 1]])


def relative_pose(first: Camera, other: Camera, pixels_a: np.ndarray, pixels_b: np.ndarray) -> tuple:
    """(R (3, 3), t (3,) unit, inlier mask (N,)) of ``other`` in ``first``'s frame from matching
    undistorted pixels (N, 2) in each; ValueError when there are too few or no pose is found."""
    import cv2

    if len(pixels_a) < MIN_CORRESPONDENCES:
        raise ValueError(f"self-calibration failed: {other.name or 'a view'} shares {len(pixels_a)} confident "
                         f"joints with the first view (need {MIN_CORRESPONDENCES})")  # fmt: skip
    a, b = _normalized(first, pixels_a), _normalized(other, pixels_b)
    threshold = 3.0 / float(np.mean([first.K[0, 0], other.K[0, 0]]))  # ~3 px
    E, mask = cv2.findEssentialMat(a, b, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=threshold)
    if E is None or E.shape != (3, 3):
        raise ValueError(f"self-calibration failed: no relative pose fits {other.name or 'a view'}'s keypoints")
    _, R, t, mask = cv2.recoverPose(E, a, b, np.eye(3), mask=mask)
    return R, t.ravel(), mask.ravel() > 0


def self_calibrate(cameras: list[Camera], keypoints: np.ndarray, confidence: np.ndarray, bone_lengths: np.ndarray,
                   refine: bool = True) -> tuple[list[Camera], float]:  # fmt: skip
    """The views' cameras posed from the performer: ``cameras`` give the intrinsics (their poses
    are ignored), keypoints (T, V, 15, 2) undistorted px and confidence (T, V, 15) on the same
    moments (at most MAX_FRAMES of them, evenly spread, are used), ``bone_lengths`` (15,) m the
    capture skeleton's (core.model.skeleton.Skeleton).
    Returns the posed cameras (world = the first view's frame, metres) and the RMS reprojection
    error (px). ValueError naming the view that cannot be posed."""
    from ..core.fit.monocular import triangulate
    from ..core.model.skeleton import PARENTS

    every = np.unique(np.linspace(0, len(keypoints) - 1, min(len(keypoints), MAX_FRAMES)).astype(int))
    kp, conf = np.asarray(keypoints, float)[every], np.asarray(confidence, float)[every]
    first = Camera(K=cameras[0].K, width=cameras[0].width, height=cameras[0].height, name=cameras[0].name)
    posed = [first]
    for v in range(1, len(cameras)):
        both = (conf[:, 0] >= MIN_CONFIDENCE) & (conf[:, v] >= MIN_CONFIDENCE)
        R, t, _ = relative_pose(first, cameras[v], kp[:, 0][both], kp[:, v][both])
        pair = [first, Camera(K=cameras[v].K, width=cameras[v].width, height=cameras[v].height, R=R, t=t)]
        points, seen = triangulate(pair, kp[:, [0, v]], conf[:, [0, v]], MIN_CONFIDENCE)
        scale = _bone_scale(points, seen >= 2, bone_lengths, PARENTS)
        posed.append(Camera(K=cameras[v].K, width=cameras[v].width, height=cameras[v].height, R=R, t=t * scale,
                            name=cameras[v].name))  # fmt: skip
    points, seen = triangulate(posed, kp, conf, MIN_CONFIDENCE)
    if refine:
        posed, points = bundle_adjust(posed, kp, conf, points, seen >= 2)
        scale = _bone_scale(points, seen >= 2, bone_lengths, PARENTS)  # (the adjustment leaves the scale free)
        posed = [posed[0]] + [Camera(K=c.K, width=c.width, height=c.height, R=c.R, t=c.t * scale, name=c.name)
                              for c in posed[1:]]  # fmt: skip
        points = points * scale
    from .calibration import reprojection_error

    weights = np.where((conf >= MIN_CONFIDENCE) & (seen >= 2)[:, None], 1.0, 0.0)
    error = reprojection_error(posed, np.nan_to_num(points), kp.transpose(1, 0, 2, 3), weights.transpose(1, 0, 2))
    return posed, error


def _bone_scale(points: np.ndarray, ok: np.ndarray, bone_lengths: np.ndarray, parents) -> float:
    """The factor making the triangulated bones (points (T, 15, 3)) as long as ``bone_lengths``:
    the median over the bones of each one's median length ratio."""
    ratios = []
    for j in range(1, len(parents)):
        p = parents[j]
        both = ok[:, j] & ok[:, p]
        if both.sum() >= 5 and bone_lengths[j] > 0.05:
            length = np.median(np.linalg.norm(points[both, j] - points[both, p], axis=-1))
            if length > 1e-9:
                ratios.append(bone_lengths[j] / length)
    if not ratios:
        raise ValueError("self-calibration failed: no bone is seen by two views often enough to give the scale")
    return float(np.median(ratios))


def bundle_adjust(cameras: list[Camera], keypoints: np.ndarray, confidence: np.ndarray, points: np.ndarray,
                  ok: np.ndarray, iterations: int = 30) -> tuple[list[Camera], np.ndarray]:  # fmt: skip
    """Every view's pose but the first (the world) and every seen joint refined together on the
    reprojection error (robust: soft-L1 at 3 px); the scale, which the error leaves free, is
    the caller's to set again."""
    import cv2
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    V = len(cameras)
    idx = np.argwhere(ok)  # (P, 2) frame, joint
    P = len(idx)
    obs = [(v, k) for k in range(P) for v in range(V) if confidence[idx[k, 0], v, idx[k, 1]] >= MIN_CONFIDENCE]
    ov, ok_ = np.array([o[0] for o in obs]), np.array([o[1] for o in obs])
    uv = keypoints[idx[ok_, 0], ov, idx[ok_, 1]]
    Ks = np.stack([c.K for c in cameras])
    pose0 = np.concatenate([np.concatenate([cv2.Rodrigues(c.R)[0].ravel(), c.t]) for c in cameras[1:]])
    x0 = np.concatenate([pose0, points[ok].ravel()])

    def unpack(x):
        rt = x[: 6 * (V - 1)].reshape(V - 1, 6)
        Rs = [np.eye(3)] + [cv2.Rodrigues(r[:3])[0] for r in rt]
        ts = [np.zeros(3)] + [r[3:] for r in rt]
        return np.stack(Rs), np.stack(ts), x[6 * (V - 1) :].reshape(P, 3)

    def residuals(x):
        Rs, ts, X = unpack(x)
        cam = np.einsum("nab,nb->na", Rs[ov], X[ok_]) + ts[ov]
        proj = cam[:, :2] / np.maximum(cam[:, 2:3], 1e-6)
        px = proj * np.stack([Ks[ov, 0, 0], Ks[ov, 1, 1]], 1) + Ks[ov, :2, 2]
        return (px - uv).ravel()

    sparsity = lil_matrix((2 * len(obs), len(x0)), dtype=int)
    rows = np.arange(len(obs))
    for c in range(6):
        has = ov > 0
        sparsity[2 * rows[has], 6 * (ov[has] - 1) + c] = 1
        sparsity[2 * rows[has] + 1, 6 * (ov[has] - 1) + c] = 1
    for c in range(3):
        sparsity[2 * rows, 6 * (V - 1) + 3 * ok_ + c] = 1
        sparsity[2 * rows + 1, 6 * (V - 1) + 3 * ok_ + c] = 1
    sol = least_squares(residuals, x0, jac_sparsity=sparsity, loss="soft_l1", f_scale=3.0, max_nfev=iterations,
                        x_scale="jac", method="trf")  # fmt: skip
    Rs, ts, X = unpack(sol.x)
    out = [cameras[0]] + [Camera(K=c.K, width=c.width, height=c.height, R=Rs[v], t=ts[v], name=c.name)
                          for v, c in enumerate(cameras) if v > 0]  # fmt: skip
    refined = np.full_like(points, np.nan)
    refined[ok] = X
    return out, refined
