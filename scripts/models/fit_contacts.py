#!/usr/bin/env python
"""Fit the foot-contact classifier (core/detect/contacts.py) on rendered training takes and report it on
the held-out takes.

    .venv/bin/python -m scripts.models.fit_contacts [--every 8] [--workers 2]
        [--out challencap_blender/weights/contacts.json]

The takes are the default config's (training/dataset.py take_specs) performed as their clip
was - no joint-angle perturbation and no tumbling, which make planted feet skate - of the
standing clips (training) and of the held-out clips (test); the main view rendered and seen by
capture's detection pass, which keeps mediapipe's 33 landmarks; cached. The truth: the
true ankles, in contact where they are within CONTACT_HEIGHT of their rest height over the
take's floor and slower than CONTACT_SPEED (contacts.true_contacts; a foot's heel and toe share
its label, as the takes' ankle angles are not articulated). The floor is the take's world floor
moved to the ankles' lowest level (2nd percentile: the retargeted clips' feet sit a few cm off
the clip's Y = 0). Prints markdown tables: ROC AUC, precision and recall at 0.5 and the
calibration error on the held-out takes, per foot point, and the AUC with each cue left out.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from challencap_blender.core.detect.contacts import (
    CONTACT_FEATURES,
    CONTACT_MODEL,
    FOOT_JOINTS,
    FOOT_POINT_NAMES,
    HEELS,
    contact_features,
    fit_contact_model,
    smooth_over_time,
    torso_lengths_px,
    true_contacts,
)
from challencap_blender.core.model.metrics import expected_calibration_error, roc_auc
from challencap_blender.core.optimize.ground import ankle_heights
from challencap_blender.core.util.files import atomic_write
from challencap_blender.references.synthetic_takes import FPS
from challencap_blender.training import dataset
from challencap_blender.training.dataset import PHENOTYPE_ORDER, _template, take_specs
from challencap_blender.training.train import DEFAULT_CONFIG, load_config
from scripts.bench.harness import add_every, add_out, recorded


def take_floor(ankles: np.ndarray, ground: np.ndarray, ankle_height: np.ndarray) -> np.ndarray:
    """The take's floor (4,): ``ground`` moved so the ankles (T, 2, 3) are at their rest height
    (2,) over it at their 2nd-percentile height."""
    return ground - np.array([0, 0, 0, np.percentile(ankles @ ground[:3] + ground[3] - ankle_height, 2)])


#: clips whose performer stands on the floor (the others crawl, get up or are random splines)
STANDING_CLIPS = ("dance_a", "dance_b", "jump", "kick", "punch", "run", "spin", "walk")
_KEEP = ("landmarks", "landmarks_world", "keypoints", "quats_gt", "root_t_gt", "ground")


def _contact_take(args):
    spec, body = args
    take = dataset._take_or_skip(spec, body, "render", "calibrated")
    if take is None:
        return None
    return {**{k: take[k] for k in _KEEP}, "phenotype": np.array([body.get(k, 0.5) for k in PHENOTYPE_ORDER])}


def contact_specs(split: str, every: int):
    """The dataset's takes of ``split`` as contact takes: standing clips only (training) or the
    held-out clips, performed as the clip was (no joint-angle perturbation, no tumbling), every
    ``every``-th."""
    config = load_config(DEFAULT_CONFIG).data
    specs = [
        (replace(s, perturb_sigma=0.0, tumble=0.0), b)
        for s, b in take_specs(split, config)
        if split == "test" or s.clip in STANDING_CLIPS
    ]
    return specs[::every], config


def collect(split: str, every: int, workers: int) -> dict[str, np.ndarray]:
    """Features (N, 4, F), truth (N, 4), take (N,) over the frames where the detector found
    someone, of the contact takes (contact_specs), rendered and detected once and cached."""
    specs, config = contact_specs(split, every)
    path = dataset.cache_dir() / f"contacts-{split}-every{every}-{config.key()}.npz"
    if path.exists():
        with np.load(path) as d:
            takes = [
                {k[len(f"{i}/") :]: d[k] for k in d.files if k.startswith(f"{i}/")} for i in range(int(d["count"]))
            ]
    else:
        start = time.perf_counter()
        takes = []
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=dataset._init_worker) as pool:
            for i, take in enumerate(pool.map(_contact_take, specs)):
                if take is not None:
                    takes.append(take)
                print(
                    f"\r{split}: {i + 1}/{len(specs)} takes, {time.perf_counter() - start:.0f} s",
                    end="",
                    file=sys.stderr,
                )
        print(file=sys.stderr)
        with atomic_write(path) as tmp:
            np.savez_compressed(
                tmp, count=len(takes), **{f"{i}/{k}": v for i, t in enumerate(takes) for k, v in t.items()}
            )
    out: dict[str, list] = {"features": [], "truth": [], "take": []}
    for i, tk in enumerate(takes):
        template = _template(dict(zip(PHENOTYPE_ORDER, tk["phenotype"].tolist(), strict=False)))
        ankles = template.skeleton.joints_from_quats(tk["quats_gt"], tk["root_t_gt"])[:, FOOT_JOINTS[HEELS]]
        h = ankle_heights(template)
        feet = true_contacts(ankles, take_floor(ankles, tk["ground"], h), h, FPS)
        truth = feet[:, [0, 0, 1, 1]]  # heel and toe of a foot share its label
        f = contact_features(tk["landmarks"], tk["landmarks_world"], torso_lengths_px(tk["keypoints"]), FPS)
        found = tk["landmarks"][:, :, 2].max(1) > 0
        out["features"].append(f[found])
        out["truth"].append(truth[found])
        out["take"].append(np.full(found.sum(), i))
    return {k: np.concatenate(v) for k, v in out.items()}


def smoothed_probability(model, data: dict[str, np.ndarray]) -> np.ndarray:
    """The classifier's probabilities (N, 4) with contact_probabilities' smoothing, per take."""
    logit = model.logit(data["features"])
    for take in np.unique(data["take"]):
        rows = data["take"] == take
        logit[rows] = smooth_over_time(logit[rows], FPS)
    return 1.0 / (1.0 + np.exp(-logit))


def report(name: str, p: np.ndarray, truth: np.ndarray) -> str:
    pred = p >= 0.5
    tp = (pred & truth).sum()
    precision = tp / max(pred.sum(), 1)
    recall = tp / max(truth.sum(), 1)
    ece = expected_calibration_error(p.ravel(), truth.ravel())
    return f"| {name} | {roc_auc(p.ravel(), truth.ravel()):.3f} | {precision:.3f} | {recall:.3f} | {ece:.3f} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_every(ap, 8, "every k-th standing training take")
    ap.add_argument("--workers", type=int, default=2)
    add_out(ap, CONTACT_MODEL)
    args = ap.parse_args()
    train, test = collect("train", args.every, args.workers), collect("test", 1, args.workers)
    flat = lambda d: (d["features"].reshape(-1, len(CONTACT_FEATURES)), d["truth"].reshape(-1))  # noqa: E731
    model = fit_contact_model(*flat(train))
    with atomic_write(args.out) as tmp:
        Path(tmp).write_text(json.dumps(model.to_dict(), indent=1) + "\n")
    print(f"training: {len(train['truth'])} frames x 4 foot points, {train['truth'].mean():.1%} in contact")
    print(f"held out: {len(test['truth'])} frames x 4 foot points, {test['truth'].mean():.1%} in contact\n")
    p = smoothed_probability(model, test)
    print("| held-out foot points | ROC AUC | precision @0.5 | recall @0.5 | calibration error |")
    print("|---|---:|---:|---:|---:|")
    # the obvious rule: the lowest foot point in the image, if it is slow
    f = test["features"]
    rule = (f[..., CONTACT_FEATURES.index("lowest")] > 0) & (
        f[..., CONTACT_FEATURES.index("log speed 2d")] < np.log(0.5)
    )
    print(report("rule: lowest and slower than 0.5 torso/s", rule.astype(float), test["truth"]))
    print(report("classifier, all points", p, test["truth"]))
    for k, name in enumerate(FOOT_POINT_NAMES):
        print(report(f"classifier, {name}", p[:, k], test["truth"][:, k]))
    print("\n| left out | held-out AUC |\n|---|---:|")
    for j, name in enumerate(CONTACT_FEATURES):
        keep = [i for i in range(len(CONTACT_FEATURES)) if i != j]
        x, y = flat(train)
        m = fit_contact_model(x[:, keep], y)
        logit = ((test["features"][..., keep] - m.mean) / m.scale) @ m.weights + m.bias
        print(f"| {name} | {roc_auc(logit.ravel(), test['truth'].ravel()):.3f} |")
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    with recorded("models-fit_contacts"):
        main()
