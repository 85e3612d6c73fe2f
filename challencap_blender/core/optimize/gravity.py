"""Which way is up: the world's vertical in the camera frame, from independent cues combined by a
robust vote, before and independently of any ground plane.

The cues (each a unit up direction in the camera frame with its own angular uncertainty):

* ``balance``: the body's own vertical: a body standing still on its feet holds its centre of
  mass over the centre of its foot contacts;
* ``contacts``: the normal of the surfaces the feet stand on: the direction along which the
  contact points fall onto the fewest parallel levels (support.py's levels share it);
* ``image lines``: the vertical vanishing direction of the scene's near-vertical straight lines
  (OpenCV's line segment detector on the clip's background, the person masked out);
* ``flight``: the centre of mass's acceleration while the body is in the air (it is -g);
* ``level camera``: the hint that the camera is level (its -y is up), where the user says so.

The vote takes the cue that the most others agree with (within three of their sigmas or
AGREE_DEG), ties broken by precision, and averages the agreeing cues weighted by 1/sigma².
A cue more than MAX_TILT_DEG from the camera's vertical is implausible for footage of a person
and is left out. With no cue at all, up falls back to the camera's vertical, with a warning.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

#: m/s², standard gravity
G = 9.80665
#: the camera's vertical, OpenCV axes (y down): the fallback and the level-camera hint
CAMERA_UP = np.array([0.0, -1.0, 0.0])
#: cues further than this from the camera's vertical are not believed (a camera pitched or
#: rolled further than this at a person is rare; the cue is more likely wrong)
MAX_TILT_DEG = 60.0
#: cues within this angle of each other agree whatever their sigmas
AGREE_DEG = 6.0
#: the sigma of the level-camera hint (a tripod levelled by eye)
LEVEL_HINT_SIGMA_DEG = 4.0


@dataclass
class Cue:
    """One cue: its ``name``, ``up`` (3,) unit vector in the camera frame, ``sigma`` (radians)
    and ``support`` (the frames, points or lines behind it)."""

    name: str
    up: np.ndarray
    sigma: float
    support: int


@dataclass
class Gravity:
    """The vote's result: ``up`` (3,) unit, camera frame (gravity is -up · G); each cue with its
    angle to ``up`` (``residuals``, radians) and whether it agreed; ``source``: 'vote', 'given'
    (the user's direction) or 'fallback' (the camera's vertical); ``warnings`` for the user."""

    up: np.ndarray
    cues: list[Cue] = field(default_factory=list)
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(0))
    agreed: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    source: str = "vote"
    warnings: list[str] = field(default_factory=list)

    @property
    def vector(self) -> np.ndarray:
        """(3,) gravity's unit direction in the camera frame (down)."""
        return -self.up

    def to_json(self, warnings: list[str] | None = None) -> str:
        """The cues as JSON: motion.npz's ``gravity_cues`` (with ``warnings``, default the vote's)."""
        return json.dumps(
            {
                "source": self.source,
                "cues": [
                    {"name": c.name, "up": [round(float(v), 6) for v in c.up],
                     "sigma_deg": round(float(np.degrees(c.sigma)), 3), "support": int(c.support),
                     "residual_deg": round(float(np.degrees(r)), 3), "agreed": bool(a)}
                    for c, r, a in zip(self.cues, self.residuals, self.agreed, strict=True)
                ],
                "warnings": self.warnings if warnings is None else warnings,
            }
        )  # fmt: skip

    def summary(self) -> str:
        """One line for the log: which cues agreed."""
        if self.source != "vote":
            return f"up: {self.source}"
        parts = [
            f"{c.name} {np.degrees(r):.1f}°{'' if a else ' (outvoted)'}"
            for c, r, a in zip(self.cues, self.residuals, self.agreed, strict=True)
        ]
        return "up from " + ", ".join(parts)


def unit(v: np.ndarray) -> np.ndarray:
    """v (..., 3) scaled to unit length (zero vectors stay zero)."""
    v = np.asarray(v, float)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (radians) between unit vectors a and b (..., 3)."""
    return np.arccos(np.clip((unit(a) * unit(b)).sum(-1), -1.0, 1.0))


def spherical_mean(directions: np.ndarray, weights: np.ndarray | None = None, iterations: int = 10):
    """A robust mean (3,) of unit vectors (N, 3) (iteratively re-weighted against those far
    from it, Cauchy at 10°), with the median angle (radians) of the vectors to it."""
    d = unit(directions)
    w = np.ones(len(d)) if weights is None else np.asarray(weights, float)
    mean = unit((w[:, None] * d).sum(0))
    for _ in range(iterations):
        e = angle(d, mean)
        mean = unit(((w / (1 + (e / np.radians(10.0)) ** 2))[:, None] * d).sum(0))
    return mean, float(np.median(angle(d, mean)))


def balance_cue(
    com: np.ndarray, points: np.ndarray, contacts: np.ndarray, fps: float, min_frames: int = 5
) -> Cue | None:
    """Up from balance: a body standing on its feet and not accelerating holds its centre of
    mass com (T, 3) over the centre of its foot contacts (the contact-weighted mean of the foot
    points (T, 4, 3) whose probabilities (T, 4) exceed 0.5), so the line from one to the other
    is vertical; over the frames with a foot down and the CoM accelerating less than 8 m/s²
    (smoothed over 0.3 s: the motion before the optimization jitters in depth; window and
    threshold chosen on the training takes). None with fewer than ``min_frames`` such frames. Its sigma: the
    lines' spread over the square root of their number, times 3, and at least 5° (a single
    view leaves the lean towards the camera loose)."""
    from scipy.ndimage import uniform_filter1d

    w = np.clip((np.nan_to_num(np.asarray(contacts, float)) - 0.5) / 0.5, 0.0, 1.0)
    P = np.asarray(points, float)
    com = np.asarray(com, float)
    down = (w.sum(1) > 0.5) & np.isfinite(P).all((1, 2)) & np.isfinite(com).all(1)
    if down.sum() < min_frames:
        return None
    centre = (w[..., None] * np.nan_to_num(P)).sum(1) / np.maximum(w.sum(1), 1e-9)[:, None]
    window = max(3, int(round(0.3 * fps)) | 1)
    smooth = uniform_filter1d(np.nan_to_num(com), window, axis=0, mode="nearest")
    accel = np.linalg.norm(np.gradient(np.gradient(smooth, axis=0), axis=0), axis=1) * fps**2
    ok = down & (accel < 8.0)
    if ok.sum() < min_frames:
        return None
    mean, spread = spherical_mean((com - centre)[ok])
    return Cue("balance", mean, max(spread / np.sqrt(ok.sum()) * 3.0, np.radians(5.0)), int(ok.sum()))


def flight_cue(com: np.ndarray, phases: list[tuple[int, int]], fps: float, min_frames: int = 6) -> Cue | None:
    """Up from the centre of mass's acceleration in flight (com (T, 3) m; ``phases`` [first,
    last) frame ranges): a parabola fitted to each phase of at least ``min_frames`` frames;
    their accelerations averaged by their precision, up = -a/|a|. Its sigma from the fit's
    covariance. None without such a phase or where |a| is not within G/2-2G (not a free fall)."""
    accels, covs = [], []
    for a, b in phases:
        if b - a < min_frames:
            continue
        acc, cov = fit_acceleration(com[a:b], fps)
        if acc is not None:
            accels.append(acc)
            covs.append(cov)
    if not accels:
        return None
    info = sum(np.linalg.inv(c + 1e-9 * np.eye(3)) for c in covs)
    cov = np.linalg.inv(info)
    acc = cov @ sum(np.linalg.inv(c + 1e-9 * np.eye(3)) @ x for c, x in zip(covs, accels, strict=True))
    size = np.linalg.norm(acc)
    if not G / 2 < size < 2 * G:  # not a free fall: contacts missed, or the depth too noisy to say
        return None
    transverse = np.trace(cov) - unit(acc) @ cov @ unit(acc)
    sigma = float(np.arctan(np.sqrt(max(transverse, 0.0) / 2) / size))
    # at least 8°: a single view's depth bends the path it fits (the fit's own spread misses that)
    return Cue("flight", -acc / size, max(sigma, np.radians(8.0)), sum(b - a for a, b in phases))


def fit_acceleration(points: np.ndarray, fps: float) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The constant acceleration (3,) m/s² of a parabola fitted by least squares to points
    (n, 3) m sampled at ``fps``, and its covariance (3, 3) from the residuals; (None, None)
    with fewer than 4 finite points."""
    p = np.asarray(points, float)
    ok = np.isfinite(p).all(1)
    if ok.sum() < 4:
        return None, None
    t = np.arange(len(p))[ok] / fps
    t = t - t.mean()
    A = np.stack([np.ones_like(t), t, 0.5 * t**2], axis=1)
    coef, *_ = np.linalg.lstsq(A, p[ok], rcond=None)
    resid = p[ok] - A @ coef
    dof = max(ok.sum() - 3, 1)
    var = (resid**2).sum(0) / dof  # per axis
    inv = np.linalg.inv(A.T @ A)
    return coef[2], np.diag(var * inv[2, 2])


def image_lines_cue(
    image: np.ndarray, K: np.ndarray, ignore: np.ndarray | None = None, seed: int = 0, max_candidates: int = 3
) -> list[Cue]:
    """Candidate vertical vanishing directions of the near-vertical straight lines of ``image``
    (H, W) grey or (H, W, 3) BGR uint8, seen by ``K`` (3, 3) (undistorted pixels): OpenCV's
    line segment detector, segments within 30° of the image's vertical and at least 4 % of its
    diagonal long, then RANSAC on their common point (homogeneous, so parallel lines of a level
    camera meet at infinity), then again on the segments left, up to ``max_candidates`` times:
    a floor's receding edges look as vertical in the image as a wall's, so the strongest
    point need not be the vertical one, and the vote (``pick_image_cue``) chooses. ``ignore``
    (H, W) bool: pixels whose segments do not count (the person). A candidate needs 5
    segments, a quarter of the image's diagonal of them in total, spread over 15 % of its
    width. Strongest first; empty where none."""
    import cv2

    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    h, w = grey.shape
    diag = float(np.hypot(h, w))
    lines = cv2.createLineSegmentDetector().detect(grey)[0]
    if lines is None:
        return []
    seg = lines.reshape(-1, 4).astype(float)
    d = seg[:, 2:] - seg[:, :2]
    length = np.linalg.norm(d, axis=1)
    tilt = np.degrees(np.arctan2(np.abs(d[:, 0]), np.abs(d[:, 1])))
    keep = (length > 0.04 * diag) & (tilt < 30.0)
    if ignore is not None:
        mid = np.clip(((seg[:, :2] + seg[:, 2:]) / 2).round().astype(int), 0, [w - 1, h - 1])
        keep &= ~np.asarray(ignore, bool)[mid[:, 1], mid[:, 0]]
    seg, length = seg[keep], length[keep]
    if len(seg) < 5:
        return []
    ones = np.ones((len(seg), 1))
    homog = np.cross(np.hstack([seg[:, :2], ones]), np.hstack([seg[:, 2:], ones]))
    homog /= np.linalg.norm(homog[:, :2], axis=1, keepdims=True)  # (a, b, c): a x + b y + c = 0, |(a, b)| = 1
    mids = (seg[:, :2] + seg[:, 2:]) / 2
    direction = (seg[:, 2:] - seg[:, :2]) / length[:, None]

    def residuals(vp: np.ndarray) -> np.ndarray:  # each segment's angle to the line from its middle to vp
        to_vp = vp[:2] - mids * vp[2]
        to_vp = to_vp / np.maximum(np.linalg.norm(to_vp, axis=1, keepdims=True), 1e-12)
        return np.arcsin(np.clip(np.abs(direction[:, 0] * to_vp[:, 1] - direction[:, 1] * to_vp[:, 0]), 0, 1))

    rng = np.random.default_rng(seed)
    tol = np.radians(1.0)
    candidates: list[Cue] = []
    free = np.ones(len(seg), bool)
    for _ in range(max_candidates):  # the strongest vanishing point, then the next among the lines left
        best = _vanishing_point(homog, length, residuals, free, tol, rng)
        if best is None:
            break
        vp, inliers = best
        spread = mids[inliers, 0].max() - mids[inliers, 0].min()
        free &= ~(residuals(vp) < 3 * tol)
        if inliers.sum() < 5 or length[inliers].sum() < diag / 4 or spread < 0.15 * w:
            continue
        up = unit(np.linalg.inv(K) @ vp)
        up = up if up[1] < 0 else -up  # the vanishing direction that points up the image
        sigma = np.median(residuals(vp)[inliers]) / np.sqrt(inliers.sum()) * 4.0
        candidates.append(Cue("image lines", up, max(float(sigma), np.radians(2.0)), int(inliers.sum())))
    return candidates


def _vanishing_point(homog, length, residuals, free, tol, rng, tries: int = 300):
    """RANSAC over pairs of the ``free`` lines (homog (n, 3)) for their common point, refined by
    least squares: (vp (3,), inlier mask) or None."""
    idx = np.flatnonzero(free)
    if len(idx) < 2:
        return None
    best, best_score = None, -1.0
    for _ in range(tries):
        i, k = rng.choice(idx, 2, replace=False)
        vp = np.cross(homog[i], homog[k])
        if np.linalg.norm(vp) < 1e-12:
            continue
        score = length[(residuals(vp) < tol) & free].sum()
        if score > best_score:
            best, best_score = vp, score
    if best is None:
        return None
    inliers = (residuals(best) < tol) & free
    for _ in range(3):  # least squares on the inliers: vp is the lines' common null vector
        if inliers.sum() < 2:
            break
        best = np.linalg.svd(homog[inliers] * length[inliers, None])[2][-1]
        inliers = (residuals(best) < tol) & free
    return best, inliers


def parse_up(text: str) -> np.ndarray | None:
    """The ``up`` option: 'auto' or 'level' -> None (the vote decides; 'level' adds the
    level-camera hint), 'X,Y,Z' -> that unit vector (camera frame, OpenCV axes: y down)."""
    text = text.strip().lower()
    if text in ("auto", "level"):
        return None
    try:
        v = np.array([float(p) for p in text.split(",")])
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,) or np.linalg.norm(v) < 1e-9:
        raise ValueError(f"up: give auto, level, or a direction X,Y,Z in the camera frame (y down); got {text!r}")
    return unit(v)


def vote(cues: list[Cue | None], given: np.ndarray | None = None) -> Gravity:
    """Combine ``cues`` (Nones dropped) into one up direction (module docstring). ``given``: the
    user's up direction, taken as it is (the cues are still reported against it)."""
    cues = [c for c in cues if c is not None]
    warnings = []
    plausible = []
    for c in cues:
        if angle(c.up, CAMERA_UP) > np.radians(MAX_TILT_DEG):
            warnings.append(
                f"the {c.name} cue puts up {np.degrees(angle(c.up, CAMERA_UP)):.0f}° from the camera's vertical: "
                "not believed"
            )
        else:
            plausible.append(c)
    if given is not None:
        up = unit(given)
        res = np.array([angle(c.up, up) for c in cues])
        return Gravity(up, cues, res, res < np.radians(AGREE_DEG), "given", warnings)
    if not plausible:
        warnings.append(
            "no cue to gravity (no frame standing on the feet, no foot contacts, no straight vertical lines, "
            "no flight): up is taken as the camera's vertical; if the camera was tilted, give --up X,Y,Z"
        )
        return Gravity(CAMERA_UP.copy(), cues, np.array([angle(c.up, CAMERA_UP) for c in cues]),
                       np.zeros(len(cues), bool), "fallback", warnings)  # fmt: skip
    U = np.stack([c.up for c in plausible])
    S = np.array([c.sigma for c in plausible])
    pair = angle(U[:, None], U[None])  # (n, n)
    agrees = pair <= np.maximum(3.0 * np.maximum(S[None], S[:, None]), np.radians(AGREE_DEG))
    count = agrees.sum(1)
    precision = (agrees / S[None] ** 2).sum(1)
    best = np.lexsort((precision, count))[-1]
    members = agrees[best]
    up = unit(((members / S**2)[:, None] * U).sum(0))
    res = np.array([angle(c.up, up) for c in cues])
    agreed = np.array([any(c is p for p, m in zip(plausible, members, strict=True) if m) for c in cues])
    outvoted = [c.name for c, a in zip(cues, agreed, strict=True) if not a and c in plausible]
    if outvoted:
        warnings.append(f"gravity: the {', '.join(outvoted)} cue(s) disagreed with the others and were outvoted")
    return Gravity(up, cues, res, agreed, "vote", warnings)


def background_vertical(
    video, frames: range, camera, keypoints: np.ndarray, confidence: np.ndarray, samples: int = 9
) -> np.ndarray | None:
    """The scene's candidate verticals for Observations.image_up (k, 4) [up (3,), sigma] or None: image_lines_cue
    on the per-pixel median of ``samples`` frames spread over the clip (a still camera's
    background: the moving performer mostly drops out), undistorted by ``camera``, with the
    performer's limbs (the bones between confident keypoints (T, 15, 2) px of ``frames``, drawn
    an eighth of their height thick) masked."""
    import cv2

    from ..detect.video import iter_frames
    from ..model.kinematics import BONE_CHILD, BONE_PARENT

    T = len(frames)
    picks = np.unique(np.linspace(0, T - 1, min(samples, T)).round().astype(int))
    wanted = {frames[i]: i for i in picks}
    step = max(1, int(picks[1] - picks[0]) if len(picks) > 1 else 1) * frames.step
    images, ignore = [], None
    for number, image in iter_frames(video, range(frames[picks[0]], frames[picks[-1]] + 1, step), rgb=False):
        if number not in wanted:
            continue
        images.append(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
        if ignore is None:
            ignore = np.zeros(images[0].shape, np.uint8)
        kp, seen = keypoints[wanted[number]], confidence[wanted[number]] > 0.3
        if seen.sum() >= 3:  # the performer's limbs, drawn thick: their straight edges are not the scene's
            height = float(np.ptp(kp[seen, 1]))
            width = max(12, int(0.12 * height))
            for parent, child in zip(BONE_PARENT, BONE_CHILD, strict=True):
                if seen[parent] and seen[child]:
                    a, b = (tuple(int(v) for v in kp[j]) for j in (parent, child))
                    cv2.line(ignore, a, b, 1, width)
            for j in np.flatnonzero(seen):
                cv2.circle(ignore, tuple(int(v) for v in kp[j]), width, 1, -1)
    if not images:
        return None
    background = np.median(np.stack(images), axis=0).astype(np.uint8)
    if camera.has_distortion:
        background = cv2.undistort(background, camera.K, camera.dist)
        ignore = cv2.undistort(ignore, camera.K, camera.dist)
    ignore = ignore > 0
    cues = image_lines_cue(background, camera.K, ignore)
    return np.array([np.concatenate([c.up, [c.sigma]]) for c in cues]) if cues else None


def pick_image_cue(candidates: list[Cue], body: Cue | None) -> Cue | None:
    """The image-lines candidate the vote hears: with a body cue, the one nearest it where one
    agrees with it (within three of its sigmas, or AGREE_DEG), else none (the scene's straight
    lines are not its verticals: a slanted roof, trees, a backdrop); without, the strongest
    (first). None without candidates."""
    if not candidates:
        return None
    if body is not None:
        near = min(candidates, key=lambda c: angle(c.up, body.up))
        return near if angle(near.up, body.up) <= max(3.0 * body.sigma, np.radians(AGREE_DEG)) else None
    return candidates[0]
