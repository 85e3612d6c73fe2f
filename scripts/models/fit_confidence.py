#!/usr/bin/env python
"""Fit the calibrated keypoint confidence (core/detect/confidence.py) on rendered training takes and
report how it separates on the held-out takes, against mediapipe's visibility.

    .venv/bin/python -m scripts.models.fit_confidence [--every 6] [--workers 2] [--out weights/confidence.json]

The takes are the dataset's own (training/dataset.py take_specs; every ``--every``-th training
take, all held-out ones), their main view rendered and seen by capture's detection pass
(synthetic_takes.detect_rendered with the raw visibility), cached. 'Right': the keypoint within
RIGHT_WITHIN torso lengths of the projected true joint; 'hidden': the true mesh's depth test
(synthetic_takes.visibility). The L2 weight is chosen on the training takes (half the takes
fit, the other half score, by log loss); the held-out takes are only reported. Prints a
markdown table: ROC AUC visible-vs-hidden and right-vs-wrong, expected calibration error,
Brier score, and one row per left-out feature.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from challencap_blender.core.detect.confidence import CONFIDENCE_MODEL, FEATURES, RIGHT_WITHIN, fit_confidence_model
from challencap_blender.core.model.metrics import expected_calibration_error, roc_auc
from challencap_blender.core.model.skeleton import JOINT_INDEX
from challencap_blender.core.util.files import atomic_write
from challencap_blender.training import dataset
from challencap_blender.training.dataset import DataConfig, take_specs
from challencap_blender.training.train import DEFAULT_CONFIG, load_config
from scripts.bench.harness import add_every, add_out, recorded

_KEEP = ("features", "visibility", "keypoints", "joints2d", "visible")


def _take(args):
    take = dataset._make_take(args)
    return None if take is None else {k: take[k] for k in _KEEP}


def collect(split: str, every: int, workers: int) -> dict[str, np.ndarray]:
    """Rendered takes of ``split`` (every ``every``-th): features (N, 15, F), visibility, right,
    hidden and take (N, 15) / (N,) over the frames where the detector found the person; cached."""
    config = DataConfig(
        **{**load_config(DEFAULT_CONFIG).data.__dict__, "detector": "render", "confidence": "visibility"}
    )
    path = dataset.cache_dir() / f"confidence-{split}-every{every}-{config.key()}.npz"
    if path.exists():
        with np.load(path) as d:
            return {k: d[k] for k in d.files}
    specs = take_specs(split, config)[::every]
    start = time.perf_counter()
    rows = []
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=dataset._init_worker) as pool:
        jobs = [(s, b, "render", "visibility") for s, b in specs]
        for i, take in enumerate(pool.map(_take, jobs)):
            if take is not None:
                rows.append((i, take))
            print(
                f"\r{split}: {i + 1}/{len(specs)} takes, {time.perf_counter() - start:.0f} s", end="", file=sys.stderr
            )
    print(file=sys.stderr)
    out: dict[str, list] = {k: [] for k in ("features", "visibility", "right", "hidden", "take")}
    P, N = JOINT_INDEX["pelvis"], JOINT_INDEX["neck"]
    for i, t in rows:
        found = t["visibility"].max(1) > 0
        truth = t["joints2d"]
        torso = np.maximum(np.linalg.norm(truth[:, N] - truth[:, P], axis=-1), 1.0)[:, None]
        err = np.linalg.norm(t["keypoints"] - truth, axis=-1) / torso
        out["features"].append(t["features"][found])
        out["visibility"].append(t["visibility"][found])
        out["right"].append(err[found] < RIGHT_WITHIN)
        out["hidden"].append(~t["visible"][found])
        out["take"].append(np.full(int(found.sum()), i))
    data = {k: np.concatenate(v) for k, v in out.items()}
    with atomic_write(path) as tmp:
        np.savez_compressed(tmp, **data)
    return data


def _log_loss(p: np.ndarray, y: np.ndarray) -> float:
    p = np.clip(p, 1e-6, 1 - 1e-6)
    return float(-(y * np.log(p) + (1 - y) * np.log(1 - p)).mean())


def choose_l2(train: dict, grid=(1e-4, 1e-3, 1e-2, 1e-1)) -> float:
    """The L2 weight with the lowest log loss on the training takes' odd half, fitted on the even half."""
    even = train["take"] % 2 == 0
    losses = []
    for l2 in grid:
        model = fit_confidence_model(train["features"][even], train["right"][even], l2)
        losses.append(_log_loss(model.predict(train["features"][~even]), train["right"][~even]))
    print("L2 on the training takes (log loss):", dict(zip(grid, np.round(losses, 4), strict=False)), file=sys.stderr)
    return grid[int(np.argmin(losses))]


def scores_row(name: str, p: np.ndarray, data: dict) -> tuple[str, dict]:
    right, hidden = data["right"].ravel(), data["hidden"].ravel()
    p = p.ravel()
    stats = {
        "auc_visible_vs_hidden": roc_auc(p, ~hidden),
        "auc_right_vs_wrong": roc_auc(p, right),
        "ece": expected_calibration_error(p, right),
        "brier": float(((p - right) ** 2).mean()),
    }
    cells = " | ".join(f"{stats[k]:.3f}" for k in stats)
    return f"| {name} | {cells} |", stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_every(parser, 6, "every k-th training take (default 6: 93 takes)")
    parser.add_argument("--workers", type=int, default=2)
    add_out(parser, CONFIDENCE_MODEL, "where the model goes ('' to not write)")
    parser.add_argument("--ablations", action="store_true", help="also a row per left-out feature")
    args = parser.parse_args()
    train = collect("train", args.every, args.workers)
    test = collect("test", 1, args.workers)
    l2 = choose_l2(train)
    model = fit_confidence_model(train["features"], train["right"], l2)
    print(f"{len(np.unique(train['take']))} training takes, {len(train['right'])} frames; "
          f"{len(np.unique(test['take']))} held-out takes, {len(test['right'])} frames; "
          f"'right' = within {RIGHT_WITHIN} torso lengths ({100 * test['right'].mean():.1f} % of held-out keypoints), "
          f"hidden {100 * test['hidden'].mean():.1f} %; L2 {l2:g}")  # fmt: skip
    print()
    print("| held-out keypoints scored by | AUC visible vs hidden | AUC right vs wrong | calibration error | Brier |")
    print("|---|---:|---:|---:|---:|")
    row, _ = scores_row("mediapipe visibility", test["visibility"], test)
    print(row)
    row, stats = scores_row("calibrated confidence", model.predict(test["features"]), test)
    print(row)
    if args.ablations:
        for f, name in enumerate(FEATURES):
            keep = np.ones(len(FEATURES), bool)
            keep[f] = False
            cut = train["features"].copy()
            cut[..., f] = 0.0
            m = fit_confidence_model(cut, train["right"], l2)
            tcut = test["features"].copy()
            tcut[..., f] = 0.0
            print(scores_row(f"… without {name}", m.predict(tcut), test)[0])
    if str(args.out):
        model.meta.update(
            right_within_torso=RIGHT_WITHIN, l2=l2, training_takes=int(len(np.unique(train["take"]))),
            every=args.every, held_out={k: round(v, 4) for k, v in stats.items()},
        )  # fmt: skip
        model.save(args.out)
        print(f"\nwrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    with recorded("models-fit_confidence"):
        main()
