"""A 2D-detector error model measured on real multi-view video, for synthetic training takes.

Measured (``measure``) from synchronized calibrated views: every view's detections are compared
with the projection of a leave-one-out triangulation from the other views (so a view never
explains its own noise). Per joint, with pixel errors divided by the person's torso length in
that view (scale-free):
  * noise: the per-coordinate std of inlier detections and the share / scale of outliers;
  * confidence: its distribution for visible and for occluded joints, and the rate of drop-outs
    (confidence below 0.3);
  * left/right swaps: how often exchanging a limb's left and right detections fits better.
Visibility comes from a depth test against the posed body (``visibility``), as the synthetic
takes compute it from their own posed mesh. ``apply`` draws detections from the model.

The noise comes from the all-view triangulation's residuals corrected for its degrees of
freedom (unbiased for Gaussian noise); outliers are judged on the leave-one-out residuals,
whose reference carries its own error: outliers in the other views, and frames where occlusion
leaves two nearly opposite views (an ill-conditioned reference), inflate the outlier rate by up
to ~10 points (tests/references/test_detector_model.py bounds it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..core.model.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS

LIMBS = {"arms": ("shoulder", "elbow", "wrist"), "legs": ("hip", "knee", "ankle")}
CONF_BINS = np.linspace(0.0, 1.0, 11)
OUTLIER_FACTOR = 4.0  # residuals beyond this many inlier stds are outliers
DROPOUT_CONFIDENCE = 0.3


@dataclass
class DetectorErrorModel:
    """Per-joint statistics (arrays of 15, in torso lengths) and per-limb swap rates."""

    noise_std: np.ndarray
    outlier_rate: np.ndarray
    outlier_scale: np.ndarray
    dropout_visible: np.ndarray
    dropout_occluded: np.ndarray
    conf_hist_visible: np.ndarray  # (10,) distribution of confidence for visible joints
    conf_hist_occluded: np.ndarray
    swap_rate: dict[str, float] = field(default_factory=dict)
    samples: int = 0

    def to_dict(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> DetectorErrorModel:
        return cls(**{k: (np.asarray(v) if isinstance(v, list) else v) for k, v in d.items()})

    def apply(
        self, keypoints: np.ndarray, visible: np.ndarray, torso_px: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Detections (T, 15, 2) px and confidences (T, 15) for true 2D joints (T, 15, 2) px,
        their visibility (T, 15) bool and the torso length (T,) px."""
        kp = np.array(keypoints, dtype=np.float64, copy=True)
        T = len(kp)
        scale = np.asarray(torso_px, dtype=np.float64)[:, None, None]
        kp += rng.normal(size=kp.shape) * self.noise_std[None, :, None] * scale
        outlier = rng.random((T, NUM_JOINTS)) < self.outlier_rate[None]
        kp += outlier[..., None] * rng.normal(size=kp.shape) * self.outlier_scale[None, :, None] * scale
        for limb, parts in LIMBS.items():
            swap = rng.random(T) < self.swap_rate.get(limb, 0.0)
            for part in parts:
                a, b = JOINT_INDEX["l_" + part], JOINT_INDEX["r_" + part]
                kp[swap, a], kp[swap, b] = kp[swap, b].copy(), kp[swap, a].copy()
        conf = np.where(
            visible,
            _draw(self.conf_hist_visible, (T, NUM_JOINTS), rng),
            _draw(self.conf_hist_occluded, (T, NUM_JOINTS), rng),
        )
        drop = rng.random((T, NUM_JOINTS)) < np.where(visible, self.dropout_visible, self.dropout_occluded)
        conf = np.where(drop, rng.uniform(0.0, DROPOUT_CONFIDENCE, conf.shape), conf)
        return kp, conf

    def table(self) -> str:
        """Markdown table of the per-joint statistics."""
        rows = [
            "| joint | noise std (torso) | outliers (%) | outlier scale (torso) | drop-out visible / occluded (%) |",
            "|---|---:|---:|---:|---:|",
        ]
        for j, name in enumerate(JOINT_NAMES):
            rows.append(
                f"| {name} | {self.noise_std[j]:.4f} | {100 * self.outlier_rate[j]:.1f} | "
                f"{self.outlier_scale[j]:.3f} | {100 * self.dropout_visible[j]:.1f} / "
                f"{100 * self.dropout_occluded[j]:.1f} |"
            )
        rows.append("")
        rows.append("left/right swaps: " + ", ".join(f"{k} {100 * v:.2f}%" for k, v in self.swap_rate.items()))
        return "\n".join(rows)


def _draw(hist: np.ndarray, shape, rng: np.random.Generator) -> np.ndarray:
    p = np.asarray(hist, dtype=np.float64)
    p = p / p.sum() if p.sum() > 0 else np.full(len(p), 1.0 / len(p))
    b = rng.choice(len(p), size=shape, p=p)
    return CONF_BINS[b] + rng.random(shape) * (CONF_BINS[1] - CONF_BINS[0])


def robust_triangulation(cams, kp: np.ndarray, conf: np.ndarray, min_confidence: float = 0.5):
    """Points (T, 15, 3) from the views (T, V, 15, 2), resistant to one bad view: the full
    triangulation, unless a subset leaving one view out has less than a quarter of its
    residual per degree of freedom. Also returns how many views the chosen subset has."""
    from itertools import combinations

    from ..core.fit.monocular import triangulate

    V = kp.shape[1]
    subsets = [tuple(range(V))] + ([c for c in combinations(range(V), V - 1)] if V > 2 else [])
    best_err = best_pts = best_n = None
    for k, sub in enumerate(subsets):
        pts, n = triangulate([cams[u] for u in sub], kp[:, list(sub)], conf[:, list(sub)], min_confidence)
        r2 = np.zeros(n.shape)
        for u in sub:
            e2 = ((cams[u].project(np.nan_to_num(pts)) - kp[:, u]) ** 2).sum(-1)
            r2 += np.where(conf[:, u] >= min_confidence, e2, 0.0)
        # mean squared residual per degree of freedom (n views: 2n numbers, 3 unknowns), so
        # subsets of different sizes compare fairly
        err = np.where(n >= 2, r2 / np.maximum(2 * n - 3, 1), np.inf)
        if k == 0:
            best_err, best_pts, best_n = err.copy(), pts.copy(), n.copy()
            continue
        better = err * 4.0 < best_err
        best_err = np.where(better, err, best_err)
        best_pts = np.where(better[..., None], pts, best_pts)
        best_n = np.where(better, n, best_n)
    return best_pts, best_n


def leave_one_out_residuals(cams, kp: np.ndarray, conf: np.ndarray, min_confidence: float = 0.5) -> np.ndarray:
    """(T, V, 15, 2) detection minus the projection of the robust triangulation from the OTHER
    views (NaN where fewer than two of them saw the joint)."""
    T, V = kp.shape[:2]
    out = np.full(kp.shape, np.nan)
    for v in range(V):
        others = [u for u in range(V) if u != v]
        pts, n = robust_triangulation([cams[u] for u in others], kp[:, others], conf[:, others], min_confidence)
        proj = cams[v].project(np.nan_to_num(pts))
        out[:, v] = np.where((n >= 2)[..., None], kp[:, v] - proj, np.nan)
    return out


def measure(cams, kp: np.ndarray, conf: np.ndarray, visible: np.ndarray, torso_px: np.ndarray) -> DetectorErrorModel:
    """Fit the model to real detections. kp (T, V, 15, 2) px and conf (T, V, 15) of V calibrated
    views, visible (T, V, 15) from a depth test, torso_px (T, V) the person's torso length."""
    from ..core.fit.monocular import triangulate

    res = leave_one_out_residuals(cams, kp, conf)
    rel = np.linalg.norm(res, axis=-1) / np.maximum(torso_px[..., None], 1.0)  # (T, V, 15)
    ok = np.isfinite(rel) & (conf >= DROPOUT_CONFIDENCE)
    # noise: residuals of the all-view triangulation, corrected for its degrees of freedom
    # (k views fit 3 unknowns from 2k numbers: E[sum r^2] = (2k - 3) sigma^2), unbiased where the
    # leave-one-out residuals are biased high by the reference's own error
    used = conf >= 0.5
    pts, k = triangulate(cams, kp, conf, 0.5)
    proj = np.stack([c.project(np.nan_to_num(pts)) for c in cams], axis=1)
    r2 = (((kp - proj) ** 2).sum(-1) / np.maximum(torso_px[..., None], 1.0) ** 2) * used
    s2 = r2.sum(axis=1) / np.maximum(2 * k - 3, 1)  # (T, 15)
    noise, out_rate, out_scale = np.zeros(NUM_JOINTS), np.zeros(NUM_JOINTS), np.zeros(NUM_JOINTS)
    for j in range(NUM_JOINTS):
        r = rel[..., j][ok[..., j]]
        if r.size < 10:
            continue
        # outliers from the leave-one-out residuals: far beyond their robust spread
        sigma_loo = np.median(r) / 1.1774
        outliers = r > OUTLIER_FACTOR * sigma_loo
        out_rate[j] = outliers.mean()
        out_scale[j] = np.sqrt(np.mean(r[outliers] ** 2) / 2.0) if outliers.any() else 0.0
        clean = (k[:, j] >= 3) & ~(ok[..., j] & (rel[..., j] > OUTLIER_FACTOR * sigma_loo)).any(axis=1)
        noise[j] = np.sqrt(np.mean(s2[clean, j])) if clean.any() else sigma_loo
    has = np.isfinite(rel)
    vis = visible & has
    occ = ~visible & has
    drop_v = ((conf < DROPOUT_CONFIDENCE) & vis).sum((0, 1)) / np.maximum(vis.sum((0, 1)), 1)
    drop_o = ((conf < DROPOUT_CONFIDENCE) & occ).sum((0, 1)) / np.maximum(occ.sum((0, 1)), 1)
    hist_v = np.histogram(conf[vis & (conf >= DROPOUT_CONFIDENCE)], CONF_BINS)[0].astype(float)
    hist_o = np.histogram(conf[occ & (conf >= DROPOUT_CONFIDENCE)], CONF_BINS)[0].astype(float)
    if hist_o.sum() == 0:
        hist_o = hist_v.copy()
    swaps = {}
    for limb, parts in LIMBS.items():
        idx_l = [JOINT_INDEX["l_" + p] for p in parts]
        idx_r = [JOINT_INDEX["r_" + p] for p in parts]
        e = np.linalg.norm(res, axis=-1)
        straight = np.nansum(e[..., idx_l] + e[..., idx_r], axis=-1)
        # residual if the detector had swapped: detection of left vs projection of right
        proj = kp - res
        swapped = (
            np.linalg.norm(kp[..., idx_l, :] - proj[..., idx_r, :], axis=-1)
            + np.linalg.norm(kp[..., idx_r, :] - proj[..., idx_l, :], axis=-1)
        ).sum(-1)
        valid = np.isfinite(swapped) & np.isfinite(e[..., idx_l + idx_r]).all(-1)
        width = np.linalg.norm(proj[..., idx_l, :] - proj[..., idx_r, :], axis=-1).mean(-1)
        clear = valid & (width > 0.2 * torso_px)  # where left and right are far enough apart to tell
        swaps[limb] = float((swapped[clear] < 0.5 * straight[clear]).mean()) if clear.any() else 0.0
    return DetectorErrorModel(
        noise,
        out_rate,
        out_scale,
        drop_v,
        drop_o,
        hist_v / max(hist_v.sum(), 1),
        hist_o / max(hist_o.sum(), 1),
        swaps,
        int(has.sum()),
    )


def visibility(
    vertices_cam: np.ndarray,
    joints_cam: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int],
    margin: float = 0.08,
    cell: int = 8,
) -> np.ndarray:
    """(T, 15) whether each joint is visible: its depth against a coarse z-buffer of the posed
    body's vertices (T, V, 3) in the camera frame; a joint lies under the skin, so it counts as
    hidden only behind more than ``margin`` metres of body."""
    from ..core.model.camera import project_points

    w, h = image_size
    gw, gh = w // cell + 1, h // cell + 1
    T = len(joints_cam)
    vis = np.ones((T, NUM_JOINTS), bool)
    for t in range(T):
        uv = project_points(vertices_cam[t], K) / cell
        ix = np.clip(uv[:, 0].astype(int), 0, gw - 1)
        iy = np.clip(uv[:, 1].astype(int), 0, gh - 1)
        zbuf = np.full(gw * gh, np.inf)
        np.minimum.at(zbuf, iy * gw + ix, vertices_cam[t, :, 2])
        juv = project_points(joints_cam[t], K) / cell
        jx = np.clip(juv[:, 0].astype(int), 0, gw - 1)
        jy = np.clip(juv[:, 1].astype(int), 0, gh - 1)
        vis[t] = joints_cam[t, :, 2] <= zbuf[jy * gw + jx] + margin
    return vis
