#!/usr/bin/env python
"""Choose the initial fit's settings (core/fit/monocular.py FitOptions) on TRAINING takes, or report them on
the held-out ones.

    .venv/bin/python -m scripts.bench.tune_initial_fit [--split train|test] [--every 2]
        [--grid world_choice=0,0.01 world_limbs=0,0.01,0.1]

Each take (rendered, seen by the real detector, label flips undone, the calibrated confidence;
training/dataset.py load_or_build_video_takes: every 16th training take, then every
``--every``-th of those) is fitted as capture does: the monocular fit on the DEFAULT body (no
scan), with the detector's keypoint definitions (core.model.landmarks.keypoint_offsets) and
mediapipe's world joints. Each grid point is scored against the true joints (the take's own
body): root-aligned MPJPE, PA-MPJPE and absolute MPJPE (mm), all frames of all takes."""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.fit.monocular import fit_monocular
from challencap_blender.core.fit.options import FitOptions
from challencap_blender.core.model.body import anny_template
from challencap_blender.core.model.landmarks import keypoint_offsets
from challencap_blender.core.model.metrics import mpjpe, pa_mpjpe
from challencap_blender.training.dataset import PHENOTYPE_ORDER, load_or_build_video_takes
from challencap_blender.training.train import DEFAULT_CONFIG, load_config
from scripts.bench.harness import add_every, recorded


def grid_points(grid: list[str]) -> tuple[list[str], list[tuple]]:
    """``name=v1,v2`` strings -> (names, every combination of values), typed like FitOptions."""
    defaults = FitOptions()
    names = [g.split("=")[0] for g in grid]
    for n in names:
        if not hasattr(defaults, n):
            raise SystemExit(f"--grid: FitOptions has no setting {n!r}")
    values = [
        [type(getattr(defaults, n))(v) for v in g.split("=")[1].split(",")] for n, g in zip(names, grid, strict=False)
    ]
    return names, list(itertools.product(*values))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=("train", "test"), default="train")
    add_every(parser, 2, "every k-th of the split's video takes")
    parser.add_argument("--grid", nargs="*", default=["world_choice=0,0.01", "world_limbs=0,0.01,0.1"])
    parser.add_argument("--config", default=DEFAULT_CONFIG)
    args = parser.parse_args()
    names, combos = grid_points(args.grid)
    config = load_config(args.config).data
    takes = load_or_build_video_takes(args.split, config, every=16 if args.split == "train" else 1)[:: args.every]
    default = anny_template()
    offsets = keypoint_offsets(default)
    truth = np.concatenate(
        [
            anny_template(
                **dict(zip(PHENOTYPE_ORDER, t["phenotype"].tolist(), strict=False))
            ).skeleton.joints_from_quats(t["quats_gt"], t["root_t_gt"])
            for t in takes
        ]
    )
    print(f"{len(takes)} {args.split} takes ({len(truth)} frames)\n")
    print("| " + " | ".join(names) + " | root-aligned MPJPE (mm) | PA-MPJPE (mm) | absolute MPJPE (mm) | s/take |")
    print("|" + "---:|" * (len(names) + 4))
    for combo in combos:
        opts = FitOptions(**dict(zip(names, combo, strict=False)))
        tick = time.perf_counter()
        fitted = []
        for t in takes:
            r = fit_monocular(
                default.skeleton,
                t["K"],
                Observations(t["keypoints"], t["conf"], world=t["world"]),
                opts,
                keypoint_offsets=offsets,
            )
            fitted.append(default.skeleton.joints_from_angles(r.theta, r.root_rotvec, r.root_t))
        took = (time.perf_counter() - tick) / len(takes)
        pred = np.concatenate(fitted)
        cells = [1000 * mpjpe(pred, truth), 1000 * pa_mpjpe(pred, truth), 1000 * mpjpe(pred, truth, None)]
        row = " | ".join([f"{v:g}" for v in combo] + [f"{c:.1f}" for c in cells] + [f"{took:.1f}"])
        print(f"| {row} |", flush=True)


if __name__ == "__main__":
    with recorded("tune_initial_fit"):
        main()
