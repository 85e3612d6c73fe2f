"""The performer's proportions: anny's phenotype sliders fitted to the whole clip.

With the default body (no scan) the template is anny's average adult, and a performer with
longer legs or a wider chest than it makes every later stage bend joints to make up for the
wrong bones. ``fit_phenotype`` estimates the six sliders (gender, age, muscle, weight, height,
proportions) from the motion so far, before the robust optimization:

- the pose (quats) stays as the earlier stages found it; on up to ``max_frames`` confident
  frames the posed keypoints (the detector's definitions, core/model/landmarks.py) are a linear
  function of the sliders around the current body (anny's own shape, differenced per slider)
  plus one root translation per frame;
- the energy is the robust reprojection error of the confident keypoints (soft-L1, in tenths of
  the torso length, averaged over the frames); each bone's share of the total bone length as
  BlazePose's world landmarks measure it (median) and as the images show it (the clip's 90th
  percentile of its projected length at the body's depth: a bone seen side-on shows its whole
  length), as relative errors; a Gaussian prior towards the starting sliders (the body
  options); and the starting body's height held;
- solved by scipy's bounded least squares (sliders in [0, 1]), linearized again around the
  result and solved again (ITERATIONS rounds).

One camera cannot tell a body s times larger and s times farther from the original: the
keypoints fix the proportions, not the size. BlazePose's world landmarks do not know the size
either (their bone lengths hardly follow the performer's: scripts/models/world_landmarks_error.py),
so only their proportions are used and the height stays the starting body's (the body's
``height`` slider, which a user who knows the performer sets). The root translation is
rescaled by the fitted depth so the motion stays where it projects. The weights (SIGMA_PRIOR,
LAMBDA_BONES) were chosen on the training takes by scripts/bench/shape.py.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from ..model.body import PHENOTYPES, Template, anny_template
from ..model.landmarks import posed_keypoints
from ..model.skeleton import JOINT_INDEX, NUM_JOINTS
from ..util.schema import OptionGroup, option

#: bones whose lengths the world landmarks measure: upper and lower limbs, shoulder and hip
#: widths, the trunk (neck to pelvis)
SHAPE_BONES = tuple(
    (JOINT_INDEX[a], JOINT_INDEX[b])
    for a, b in (
        ("l_shoulder", "l_elbow"),
        ("l_elbow", "l_wrist"),
        ("r_shoulder", "r_elbow"),
        ("r_elbow", "r_wrist"),
        ("l_hip", "l_knee"),
        ("l_knee", "l_ankle"),
        ("r_hip", "r_knee"),
        ("r_knee", "r_ankle"),
        ("l_shoulder", "r_shoulder"),
        ("l_hip", "r_hip"),
        ("neck", "pelvis"),
    )
)
_BONE_ENDS = tuple(np.array(ends) for ends in zip(*SHAPE_BONES, strict=False))
#: keypoints at least this confident enter the fit
MIN_CONFIDENCE = 0.5
#: the reprojection residual's unit (torso lengths): about the detector's noise on a good frame
NOISE_2D = 0.1
#: the bone-length residual's unit (relative error of a bone's length)
NOISE_BONE = 0.1
#: the prior's standard deviation per slider (slider units); chosen on 17 training takes
#: (scripts/bench/shape.py --every 2): proportions error 8.6 mm with anny's average body,
#: 8.0 at 0.15, 9.9 at 0.3, 13.9 at 1 - the detections say little about proportions
SIGMA_PRIOR = 0.15
#: the world landmarks' bone-length shares' weight against the reprojection: off, as chosen on
#: the training takes (at 1: proportions 8.0 -> 9.9 mm). Their shares follow mediapipe's own
#: idea of a body: on the 31 training takes the true shares vary by 0.001-0.004 between bodies,
#: the measured ones by 0.005-0.010, correlated with the truth at -0.16 to +0.27
LAMBDA_BONES = 0.0
#: the images' bone-length shares' weight (image_bone_lengths): off, as chosen on the training
#: takes (at 1: proportions 8.0 -> 9.0 mm, though the absolute bone lengths 30.9 -> 28.2).
#: They do follow the body on the held-out takes' more unusual bodies (thigh: correlation 0.78)
LAMBDA_IMAGE = 0.0
#: linearize-and-solve rounds
ITERATIONS = 3
#: the height residual's unit (m) where the fit holds the starting height
NOISE_HEIGHT = 0.005


@dataclass
class ShapeFit:
    """A fitted body: ``phenotype`` the sliders, ``template`` anny's body for them, ``root_t``
    (T, 3) m the motion's root translation rescaled to it, and the median reprojection error of
    the confident keypoints (torso lengths) on the ``frames`` fitted frames before and after."""

    phenotype: dict[str, float]
    template: Template
    root_t: np.ndarray
    reprojection_before: float
    reprojection_after: float
    frames: int

    @property
    def height(self) -> float:
        """The fitted body's standing height (m)."""
        return self.template.height

    def to_json(self) -> str:
        """What motion.npz keeps as ``template_phenotype``: the sliders, the height (m), and the
        fit's reprojection errors."""
        return json.dumps(
            {
                "phenotype": dict(self.phenotype),  # full precision: anny_template(**it) is this body
                "height_m": round(self.height, 4),
                "fitted": True,
                "frames": self.frames,
                "reprojection_before": round(self.reprojection_before, 4),
                "reprojection_after": round(self.reprojection_after, 4),
            }
        )

    def summary(self) -> str:
        """One line for the terminal: height and sliders."""
        return body_summary(self.to_json())


def body_summary(record: str) -> str:
    """One line from a ``template_phenotype`` record: the height and the sliders, and whether
    they were fitted to the clip."""
    data = json.loads(record)
    sliders = ", ".join(f"{k} {v:.2f}" for k, v in data.get("phenotype", {}).items())
    how = "fitted to the clip" if data.get("fitted") else "kept as given"
    return f"body {how}: {data['height_m']:.2f} m tall" + (f" ({sliders})" if sliders else "")


def unfitted_phenotype_json(template: Template) -> str:
    """``template_phenotype`` for a body kept as given (``--keep-shape``, rigs and scans)."""
    return json.dumps({"phenotype": dict(template.phenotype), "height_m": round(template.height, 4), "fitted": False})


def _pick_frames(confidence: np.ndarray, keypoints: np.ndarray, count: int) -> np.ndarray:
    good = ((confidence >= MIN_CONFIDENCE) & np.isfinite(keypoints).all(-1)).sum(1) >= 8
    idx = np.flatnonzero(good)
    if len(idx) == 0:
        return idx
    return np.unique(idx[np.linspace(0, len(idx) - 1, min(count, len(idx))).round().astype(int)])


def shape_bone_lengths(points: np.ndarray) -> np.ndarray:
    """(..., len(SHAPE_BONES)) the shape bones' lengths in points (..., 15, D), in their unit."""
    return np.linalg.norm(points[..., _BONE_ENDS[0], :] - points[..., _BONE_ENDS[1], :], axis=-1)


def _over_clip(lengths: np.ndarray, confidence: np.ndarray, statistic) -> np.ndarray:
    """(B,) ``statistic`` of each bone's per-frame lengths (T, B) over the frames where they are
    finite and both ends confident (confidence (T, 15)); NaN where that is under 5 frames."""
    ok = (np.minimum(confidence[:, _BONE_ENDS[0]], confidence[:, _BONE_ENDS[1]]) >= MIN_CONFIDENCE) & np.isfinite(
        lengths
    )
    return np.array(
        [float(statistic(lengths[ok[:, b], b])) if ok[:, b].sum() >= 5 else np.nan for b in range(ok.shape[1])]
    )


def world_bone_lengths(world: np.ndarray | None, confidence: np.ndarray) -> np.ndarray:
    """(len(SHAPE_BONES),) the median length (m) of each shape bone in BlazePose's world joints
    (T, 15, 3) over the frames where both ends are confident; NaN where never (or no world)."""
    if world is None:
        return np.full(len(SHAPE_BONES), np.nan)
    return _over_clip(shape_bone_lengths(np.asarray(world, float)), confidence, np.median)


def image_bone_lengths(
    keypoints: np.ndarray, confidence: np.ndarray, depth: np.ndarray, K: np.ndarray, percentile: float = 90.0
) -> np.ndarray:
    """(len(SHAPE_BONES),) each shape bone's length (m) as the clip's images show it: the
    ``percentile`` of its projected length over the frames where both ends are confident,
    each frame's pixels turned into metres at the body's depth (``depth`` (T,) m, the root's
    z); a bone seen side-on at some time shows its whole length. NaN where seen in < 5 frames."""
    focal = 0.5 * (K[0, 0] + K[1, 1])
    metres = shape_bone_lengths(np.asarray(keypoints, float)) * np.where(depth > 0, depth, np.nan)[:, None] / focal
    return _over_clip(metres, confidence, lambda v: np.percentile(v, percentile))


def _soft_l1(r: np.ndarray) -> np.ndarray:
    """Residuals whose squares are scipy's soft-L1 loss of the originals' squares (robust where
    only some residuals should be: the keypoints, not the prior or the height)."""
    return np.sign(r) * np.sqrt(2.0 * (np.sqrt(1.0 + r * r) - 1.0))


def _linearized(phenotype: dict[str, float], quats: np.ndarray, keypoint_model: str, step: float):
    """For ``phenotype``: the posed keypoints (F, 15, 3) at root 0, the rest keypoints (15, 3)
    and the height (m), and their derivatives per slider (6, F, 15, 3), (6, 15, 3) and (6,)."""
    identity = np.zeros((1, NUM_JOINTS, 4))
    identity[..., 0] = 1.0
    zeros = np.zeros((len(quats), 3))

    def evaluate(ph):
        tpl = anny_template(**ph)
        rest = posed_keypoints(tpl, identity, zeros[:1], keypoint_model)[0]
        return posed_keypoints(tpl, quats, zeros, keypoint_model), rest, tpl.height

    P0, R0, h0 = evaluate(phenotype)
    dP, dR, dh = [], [], []
    for name in PHENOTYPES:
        h = step if phenotype[name] + step <= 1.0 else -step
        P, R, height = evaluate({**phenotype, name: phenotype[name] + h})
        dP.append((P - P0) / h)
        dR.append((R - R0) / h)
        dh.append((height - h0) / h)
    return P0, R0, h0, np.stack(dP), np.stack(dR), np.array(dh)


@dataclass
class ShapeFitOptions(OptionGroup):
    """The body fit's settings (defaults chosen on the training takes, see the constants above)."""

    max_frames: int = option(60, help="frames the fit uses at most (spread over the clip)", min=1)
    iterations: int = option(ITERATIONS, help="linearize-and-solve rounds", min=1)
    sigma_prior: float = option(SIGMA_PRIOR, help="the sliders' prior's width (slider units)", min=1e-6)
    lambda_bones: float = option(LAMBDA_BONES, help="weight of the world joints' bone shares", min=0.0)
    lambda_image: float = option(LAMBDA_IMAGE, help="weight of the image bone lengths' shares", min=0.0)
    hold_height: bool = option(True, help="keep the starting body's height (one camera cannot see size)")
    step: float = option(0.05, help="the finite-difference step of the linearization (slider units)", min=1e-6)


def _share_targets(seen, root_t: np.ndarray, K: np.ndarray, o: ShapeFitOptions) -> list:
    """The bones' shares of their total (proportions, not size) as measured, with their weights:
    [(which SHAPE_BONES were measured, their shares, lambda)] from the world joints and from the
    image bone lengths, where weighted and measured on two bones or more."""
    keypoints, confidence = np.asarray(seen.keypoints, float), np.asarray(seen.confidence, float)
    targets = []
    for measure, lam in (
        (lambda: world_bone_lengths(seen.world, confidence), o.lambda_bones),
        (lambda: image_bone_lengths(keypoints, confidence, root_t[:, 2], K), o.lambda_image),
    ):
        lengths = measure() if lam > 0 else np.full(len(SHAPE_BONES), np.nan)
        measured = np.isfinite(lengths)
        if measured.sum() >= 2:
            targets.append((measured, lengths[measured] / lengths[measured].sum(), lam))
    return targets


def _jacobian_sparsity(rows: int, n_ph: int, F: int) -> lil_matrix:
    """Which residuals move with which unknowns (the sliders: all; each frame's translation: its
    own 2D residuals)."""
    sparsity = lil_matrix((rows, n_ph + 3 * F), dtype=int)
    sparsity[:, :n_ph] = 1
    for f in range(F):
        sparsity[f * NUM_JOINTS * 2 : (f + 1) * NUM_JOINTS * 2, n_ph + 3 * f : n_ph + 3 * f + 3] = 1
    return sparsity


def _pinhole(P: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3) m projected by K (3, 3) into px (..., 2) (depth floored at 1 mm)."""
    z = np.maximum(P[..., 2], 1e-3)
    return np.stack([K[0, 0] * P[..., 0] / z + K[0, 2], K[1, 1] * P[..., 1] / z + K[1, 2]], -1)


def fit_phenotype(
    quats: np.ndarray,
    root_t: np.ndarray,
    observations,
    K: np.ndarray,
    start: dict[str, float] | None = None,
    keypoint_model: str = "landmarks",
    options: ShapeFitOptions | None = None,
) -> ShapeFit:
    """anny's phenotype for a clip (module docstring): the motion so far (quats (T, 15, 4) wxyz,
    root_t (T, 3) m, camera frame), the observations (detect/observations.py: the undistorted
    keypoints (T, 15, 2) px with confidence (T, 15), and BlazePose's world joints (T, 15, 3) m
    where observed), intrinsics K (3, 3), the starting sliders (also the prior's mean; default
    anny's average 0.5). ``options.hold_height`` keeps the starting body's height (the size one
    camera cannot see) and fits the proportions only. ValueError where no frame has enough
    confident keypoints."""
    o = options or ShapeFitOptions()
    from ..detect.contacts import torso_lengths_px

    prior = {k: 0.5 for k in PHENOTYPES} | dict(start or {})
    quats, root_t = np.asarray(quats, float), np.asarray(root_t, float)
    keypoints, confidence = np.asarray(observations.keypoints, float), np.asarray(observations.confidence, float)
    idx = _pick_frames(confidence, keypoints, o.max_frames)
    if len(idx) == 0:
        raise ValueError("no frame has enough confident keypoints to fit the body's proportions")
    F = len(idx)
    kp = keypoints[idx]
    torso = torso_lengths_px(keypoints)[idx]
    weight = np.where(confidence[idx] >= MIN_CONFIDENCE, np.sqrt(confidence[idx]), 0.0)
    kp = np.where(np.isfinite(kp), kp, 0.0)
    scale_2d = weight[..., None] / (NOISE_2D * torso[:, None, None] * np.sqrt(F))  # (F, 15, 1)
    share_targets = _share_targets(observations, root_t, K, o)
    mu = np.array([prior[k] for k in PHENOTYPES])
    n_ph = len(PHENOTYPES)

    def project(P):
        return _pinhole(P, K)

    def reprojection(P) -> float:
        err = np.linalg.norm(project(P) - kp, axis=-1) / torso[:, None]
        return float(np.median(err[weight > 0]))

    phenotype = dict(prior)
    t = root_t[idx].copy()
    before, target_height = None, None
    rows = F * NUM_JOINTS * 2 + sum(int(seen.sum()) for seen, _, _ in share_targets) + n_ph + int(o.hold_height)
    sparsity = _jacobian_sparsity(rows, n_ph, F)
    for _ in range(o.iterations):
        P0, R0, h0, dP, dR, dh = _linearized(phenotype, quats[idx], keypoint_model, o.step)
        if before is None:
            before, target_height = reprojection(P0 + t[:, None]), h0
        phi0 = np.array([phenotype[k] for k in PHENOTYPES])

        def residuals(x, lin=(P0, R0, h0, dP, dR, dh, phi0, target_height)):
            P0, R0, h0, dP, dR, dh, phi0, target_height = lin
            d, tt = x[:n_ph], x[n_ph:].reshape(F, 3)
            P = P0 + np.einsum("k,kfjc->fjc", d, dP) + tt[:, None]
            out = [_soft_l1(((project(P) - kp) * scale_2d).ravel())]
            if share_targets:
                lengths = shape_bone_lengths(R0 + np.einsum("k,kjc->jc", d, dR))
                for seen, shares, lam in share_targets:
                    mine = lengths[seen] / lengths[seen].sum()
                    out.append(np.sqrt(lam) * (mine / shares - 1.0) / NOISE_BONE)
            out.append((phi0 + d - mu) / o.sigma_prior)
            if o.hold_height:
                out.append(np.atleast_1d((h0 + dh @ d - target_height) / NOISE_HEIGHT))
            return np.concatenate(out)

        x0 = np.concatenate([np.zeros(n_ph), t.ravel()])
        lower = np.concatenate([-phi0, np.full(3 * F, -np.inf)])
        upper = np.concatenate([1.0 - phi0, np.full(3 * F, np.inf)])
        sol = least_squares(residuals, x0, jac_sparsity=sparsity, bounds=(lower, upper), x_scale="jac", max_nfev=50)
        phenotype = {k: float(np.clip(v, 0.0, 1.0)) for k, v in zip(PHENOTYPES, phi0 + sol.x[:n_ph], strict=False)}
        t = sol.x[n_ph:].reshape(F, 3)
    template = anny_template(**phenotype)
    P = posed_keypoints(template, quats[idx], np.zeros((F, 3)), keypoint_model)
    after = reprojection(P + t[:, None])
    ratio = t[:, 2] / np.where(np.abs(root_t[idx, 2]) > 1e-6, root_t[idx, 2], 1e-6)
    depth_scale = float(np.median(ratio[np.isfinite(ratio) & (ratio > 0)])) if (ratio > 0).any() else 1.0
    return ShapeFit(phenotype, template, root_t * depth_scale, before, after, F)
