#!/usr/bin/env python
"""Fit the landmark regressor (core/model/landmarks.py): where on the posed anny mesh mediapipe puts each
of its 33 landmarks, from rendered training takes; report it on the held-out takes.

    .venv/bin/python -m scripts.models.fit_landmark_regressor [--every 16] [--candidates 60]
        [--out challencap_blender/weights/landmark_regressor.json]

The takes are the default config's video takes (training/dataset.py load_or_build_video_takes:
the main view rendered, seen by capture's detection pass, which keeps all 33 landmarks), every
``--every``-th training take and all held-out ones. Per landmark, the ``--candidates`` vertices
whose projection lies closest to the detected landmark over the training frames (visibility ≥
0.5) are the support; their weights (≥ 0, summing to 1) minimize the landmark's reprojection
error, linearized (X_xy − m·X_z with m the landmark's normalized image point, in torso lengths),
by scipy's NNLS with a Huber re-weighting (3 rounds), then weights under 1 % are dropped. Prints
the held-out median reprojection error per landmark (torso lengths): the regressor on the true
posed mesh, and for the 12 landmarks that are capture joints, the template's joint centre.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.optimize import nnls

from challencap_blender.core.model.landmarks import (
    LANDMARK_REGRESSOR,
    MEDIAPIPE_LANDMARK_NAMES,
    MEDIAPIPE_LANDMARKS,
    NUM_LANDMARKS,
    LandmarkRegressor,
    posed_landmarks,
)
from challencap_blender.core.model.skeleton import JOINT_INDEX
from challencap_blender.core.util.files import atomic_write
from challencap_blender.training.dataset import PHENOTYPE_ORDER, _template, load_or_build_video_takes
from challencap_blender.training.train import DEFAULT_CONFIG, load_config
from scripts.bench.harness import add_every, add_out, recorded

MIN_VISIBILITY = 0.5


def _torso_px(take) -> np.ndarray:
    truth = take["joints2d"]
    return np.maximum(np.linalg.norm(truth[:, JOINT_INDEX["neck"]] - truth[:, JOINT_INDEX["pelvis"]], axis=-1), 5.0)


def _posed(take):
    template = _template(dict(zip(PHENOTYPE_ORDER, take["phenotype"].tolist(), strict=False)))
    return template, template.skin(take["quats_gt"], take["root_t_gt"])


def _project(X: np.ndarray, K: np.ndarray) -> np.ndarray:
    return X[..., :2] / np.maximum(X[..., 2:], 1e-3) * K[[0, 1], [0, 1]] + K[:2, 2]


def candidates(takes: list[dict], count: int) -> np.ndarray:
    """(33, count) the vertices closest in the image to each landmark over the takes' frames."""
    score, frames = None, np.zeros(NUM_LANDMARKS)
    for tk in takes:
        _, verts = _posed(tk)
        uv = _project(verts, tk["K"])  # (T, V, 2)
        torso = _torso_px(tk)[:, None]
        if score is None:
            score = np.zeros((NUM_LANDMARKS, verts.shape[1]))
        for lm in range(NUM_LANDMARKS):
            seen = tk["landmarks"][:, lm, 2] >= MIN_VISIBILITY
            if not seen.any():
                continue
            d = np.linalg.norm(uv[seen] - tk["landmarks"][seen, lm, None, :2], axis=-1) / torso[seen]
            score[lm] += np.minimum(d, 1.0).sum(0)
            frames[lm] += seen.sum()
    return np.argsort(score / np.maximum(frames, 1)[:, None], axis=1)[:, :count]


def fit(takes: list[dict], support: np.ndarray, rounds: int = 3, huber: float = 0.1) -> LandmarkRegressor:
    rows = [[] for _ in range(NUM_LANDMARKS)]
    for tk in takes:
        _, verts = _posed(tk)
        K = tk["K"]
        torso = _torso_px(tk)
        for lm in range(NUM_LANDMARKS):
            seen = tk["landmarks"][:, lm, 2] >= MIN_VISIBILITY
            if not seen.any():
                continue
            X = verts[seen][:, support[lm]]  # (n, C, 3)
            m = (tk["landmarks"][seen, lm, :2] - K[:2, 2]) / K[[0, 1], [0, 1]]  # normalized image point
            z = X[..., 2].mean(1, keepdims=True)
            # X_xy - m X_z, in pixels (f / z) and torso lengths
            a = (X[..., :2] - m[:, None] * X[..., 2:]) * (K[[0, 1], [0, 1]] / z[..., None]) / torso[seen, None, None]
            rows[lm].append(a.transpose(0, 2, 1).reshape(-1, support.shape[1]))  # (2n, C)
    C = support.shape[1]
    weights = np.zeros((NUM_LANDMARKS, C))
    for lm in range(NUM_LANDMARKS):
        A = np.concatenate(rows[lm])
        w_row = np.ones(len(A))
        for _ in range(rounds):
            rho = 10.0 * np.sqrt(len(A))  # the sum-to-one row, heavy
            Aw = np.concatenate([A * w_row[:, None], np.full((1, C), rho)])
            b = np.concatenate([np.zeros(len(A)), [rho]])
            x, _ = nnls(Aw, b, maxiter=50 * C)
            r = np.abs(A @ x)
            w_row = np.sqrt(np.where(r <= huber, 1.0, huber / np.maximum(r, 1e-12)))
        x = np.where(x >= 0.01 * x.sum(), x, 0.0)
        weights[lm] = x / x.sum()
    keep = weights > 0
    K = int(keep.sum(1).max())
    order = np.argsort(-weights, axis=1)[:, :K]
    return LandmarkRegressor(
        np.take_along_axis(support, order, 1), np.take_along_axis(weights, order, 1), int(_posed(takes[0])[1].shape[1])
    )


def report(takes: list[dict], reg: LandmarkRegressor) -> None:
    err_reg = [[] for _ in range(NUM_LANDMARKS)]
    err_joint = [[] for _ in range(NUM_LANDMARKS)]
    for tk in takes:
        template = _template(dict(zip(PHENOTYPE_ORDER, tk["phenotype"].tolist(), strict=False)))
        lm3 = posed_landmarks(template, tk["quats_gt"], tk["root_t_gt"], reg)
        uv = _project(lm3, tk["K"])
        torso = _torso_px(tk)
        for lm in range(NUM_LANDMARKS):
            seen = tk["landmarks"][:, lm, 2] >= MIN_VISIBILITY
            err_reg[lm].append(np.linalg.norm(uv[seen, lm] - tk["landmarks"][seen, lm, :2], axis=-1) / torso[seen])
        for joint, lm in MEDIAPIPE_LANDMARKS.items():
            seen = tk["landmarks"][:, lm, 2] >= MIN_VISIBILITY
            d = np.linalg.norm(tk["joints2d"][seen, JOINT_INDEX[joint]] - tk["landmarks"][seen, lm, :2], axis=-1)
            err_joint[lm].append(d / torso[seen])
    print("| landmark | vertices | held-out median error, regressor (torso) | template joint centre (torso) |")
    print("|---|---:|---:|---:|")
    for lm, name in enumerate(MEDIAPIPE_LANDMARK_NAMES):
        a = np.median(np.concatenate(err_reg[lm]))
        b = f"{np.median(np.concatenate(err_joint[lm])):.3f}" if err_joint[lm] else "-"
        print(f"| {name} | {(reg.weights[lm] > 0).sum()} | {a:.3f} | {b} |")
    joint_lms = list(MEDIAPIPE_LANDMARKS.values())
    a = np.median(np.concatenate([np.concatenate(err_reg[lm]) for lm in joint_lms]))
    b = np.median(np.concatenate([np.concatenate(err_joint[lm]) for lm in joint_lms]))
    print(f"| the 12 joint landmarks | | {a:.3f} | {b:.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_every(ap, 16)
    ap.add_argument("--candidates", type=int, default=60)
    add_out(ap, LANDMARK_REGRESSOR)
    args = ap.parse_args()
    config = load_config(DEFAULT_CONFIG).data
    train = load_or_build_video_takes("train", config, every=args.every)
    test = load_or_build_video_takes("test", config)
    support = candidates(train, args.candidates)
    reg = fit(train, support)
    with atomic_write(args.out) as tmp:
        import json

        Path(tmp).write_text(json.dumps(reg.to_dict()) + "\n")
    print(f"fitted on {len(train)} training takes; held out: {len(test)} takes\n")
    report(test, reg)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    with recorded("models-fit_landmark_regressor"):
        main()
