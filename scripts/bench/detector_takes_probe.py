#!/usr/bin/env python
"""The real detector on rendered synthetic takes, against the error model on the same takes:
how far mediapipe's keypoints are from the truth, how often it mirrors the whole body, what
its confidence says about hidden and wrong joints (ROC AUC), and the initial fit on each.

    .venv/bin/python -m scripts.bench.detector_takes_probe [--split test] [--takes 8] [--every 3]

Takes are the dataset's own (training/dataset.py take_specs), every ``--every``-th of the
split, first ``--takes`` of them; the main view is rendered at 720 px (references/render.py)
and seen by capture's detection pass with the label-flip fix (synthetic_takes.detect_rendered).
'Hidden' is the depth test of the true mesh (synthetic_takes.visibility); 'wrong' a keypoint
more than 0.2 torso lengths from the projected true joint. A probe for the issue's later steps
(detector takes for training, a calibrated confidence), not a benchmark of the pipeline.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from challencap_blender.core.model.body import anny_template
from challencap_blender.core.model.metrics import mpjpe, roc_auc
from challencap_blender.core.model.skeleton import JOINT_INDEX, LEFT_RIGHT_SWAP, Skeleton
from challencap_blender.references.synthetic_takes import load_detector_model, make_synthetic_take
from challencap_blender.training.dataset import DataConfig, take_specs
from challencap_blender.training.train import DEFAULT_CONFIG, load_config
from scripts.bench.harness import add_every, recorded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="test")
    parser.add_argument("--takes", type=int, default=8)
    add_every(parser, 3)
    args = parser.parse_args()
    config: DataConfig = load_config(DEFAULT_CONFIG).data
    specs = take_specs(args.split, config)[:: args.every][: args.takes]
    model = load_detector_model()
    rows = {"model": [], "render": []}
    start = time.perf_counter()
    for spec, body in specs:
        template = anny_template(**body)
        for detector in rows:
            take = make_synthetic_take(spec, template, model, detector=detector)
            rows[detector].append(take)
        print(f"{spec.clip} seed {spec.seed}: done ({time.perf_counter() - start:.0f} s)", file=sys.stderr)
    frames = sum(len(t["quats_gt"]) for t in rows["render"])
    print(f"{len(specs)} {args.split} takes, {frames} frames ({', '.join(sorted({s.clip for s, _ in specs}))})")
    print()
    print("| main-view detections | 2D error median / p90 (torso) | wrong (> 0.2 torso) % | whole-body mirrored "
          "frames % | AUC conf: visible vs hidden | AUC conf: right vs wrong | initial fit MPJPE (mm) |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|")
    for detector, takes in rows.items():
        errs, confs, hidden, mirrored, fit_err = [], [], [], [], []
        for t in takes:
            skeleton = Skeleton(t["rest_joints"])
            joints = skeleton.joints_from_quats(t["quats_gt"], t["root_t_gt"])
            K = t["K"]
            uv = joints[..., :2] / joints[..., 2:] * K[[0, 1], [0, 1]] + K[:2, 2]
            torso = np.linalg.norm(uv[:, JOINT_INDEX["neck"]] - uv[:, JOINT_INDEX["pelvis"]], axis=-1)[:, None]
            found = t["conf"] > 0
            err = np.linalg.norm(t["keypoints"] - uv, axis=-1) / np.maximum(torso, 1.0)
            swapped = np.linalg.norm(t["keypoints"][:, LEFT_RIGHT_SWAP] - uv, axis=-1) / np.maximum(torso, 1.0)
            mirrored.append(
                np.nanmean(np.where(found, swapped, np.nan), 1) + 0.05 < np.nanmean(np.where(found, err, np.nan), 1)
            )
            errs.append(err[found])
            confs.append(t["conf"][found])
            hidden.append(~t["visible"][found])
            init = skeleton.joints_from_quats(t["quats_init"], np.zeros((len(joints), 3)))
            fit_err.append(
                (mpjpe(init, skeleton.joints_from_quats(t["quats_gt"], np.zeros((len(joints), 3)))), len(joints))
            )
        e, c, h = np.concatenate(errs), np.concatenate(confs), np.concatenate(hidden)
        wrong = e > 0.2
        fit = sum(m * n for m, n in fit_err) / sum(n for _, n in fit_err)
        print(f"| {'error model' if detector == 'model' else 'rendered + mediapipe'} | {np.median(e):.3f} / "
              f"{np.percentile(e, 90):.3f} | {100 * wrong.mean():.1f} | {100 * np.concatenate(mirrored).mean():.1f} | "
              f"{roc_auc(c, ~h):.3f} | {roc_auc(c, ~wrong):.3f} | {1000 * fit:.1f} |")  # fmt: skip


if __name__ == "__main__":
    with recorded("detector_takes_probe"):
        main()
