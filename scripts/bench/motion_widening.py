#!/usr/bin/env python
"""HybridNet's training motion widened without a download: each lever's gain over the initial
fit on the held-out takes.

    .venv/bin/python -m scripts.bench.motion_widening [--splice 120] [--blend 60] [--out out/motion_widening]

On error-model takes (training/configs/hybridnet_error_model.toml: the main view's keypoints
from the detector error model, fast to build), so a lever costs one set and one training run
(~30 min on 2 cores), not the shipped model's hour of rendered takes. Rows: the initial fit;
HybridNet as that config trains it (weights/hybridnet_error_model.pt: the 11 training clips
mirrored, retimed and time-warped, half of them tumbled, plus 120 generated spline motions
within the joint limits); then the same config with ``--splice`` takes of one training clip
running into another (references/augment.splice) and ``--blend`` takes of two at once
(augment.blend), trained here (cached under ``--out``); then with each alone. Scored on the 24
held-out takes (the 4 held-out clips on the 3 held-out bodies, training/dataset.py): MPJPE and
PA-MPJPE pooled over every frame (root-aligned, mm), and the gain over the initial fit (%),
with the symmetry ensemble as capture runs it. Writes results/motion_widening.json.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from scripts.bench.harness import ROOT, Results

CONFIG = ROOT / "challencap_blender" / "training" / "configs" / "hybridnet_error_model.toml"
SHIPPED = ROOT / "challencap_blender" / "weights" / "hybridnet_error_model.pt"


def _variant_config(folder: Path, splice: int, blend: int) -> Path:
    """The error-model config with the two-clip takes added (a toml beside the weights)."""
    text = CONFIG.read_text()
    extra = f"splice_takes = {splice}\nblend_takes = {blend}\n"
    path = folder / f"splice{splice}-blend{blend}.toml"
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(text.replace("[data]", "[data]\n" + extra, 1))
    return path


def _trained(config: Path) -> Path:
    """Weights trained from ``config`` (cached beside it)."""
    out = config.with_suffix(".pt")
    if not out.is_file():
        command = [sys.executable, "-m", "challencap_blender", "train", "--config", str(config), "--out", str(out)]
        subprocess.run(command + ["--quiet"], check=True, cwd=ROOT)
    return out


def main() -> None:
    from challencap_blender.core.hybridnet.network import correct_motion, load_generator
    from challencap_blender.core.model.metrics import mpjpe, pa_mpjpe
    from challencap_blender.core.model.skeleton import Skeleton
    from challencap_blender.training.dataset import load_or_build, take_specs
    from challencap_blender.training.train import load_config

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--splice", type=int, default=120, help="splice takes added")
    parser.add_argument("--blend", type=int, default=60, help="blend takes added")
    parser.add_argument("--alone", action="store_true", help="also train each lever alone")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "motion_widening")
    args = parser.parse_args()
    results = Results("motion_widening", args)
    config = load_config(CONFIG).data
    test = load_or_build("test", replace(config, splice_takes=0, blend_takes=0))
    takes = [test.take(i) for i in range(len(test))]

    def joints(take, quats):
        return Skeleton(take["rest_joints"]).joints_from_quats(quats, np.zeros((len(quats), 3)))

    truth = np.concatenate([joints(t, t["quats_gt"]) for t in takes])
    init = np.concatenate([joints(t, t["quats_init"]) for t in takes])
    base = (1000 * mpjpe(init, truth), 1000 * pa_mpjpe(init, truth))
    table = results.table(
        f"HybridNet's training motion, {len(takes)} held-out error-model takes (backflip, cartwheel, roll, spinkick "
        "on 3 held-out bodies)",
        ["training motion", "training takes", "MPJPE (mm)", "PA-MPJPE (mm)", "MPJPE gain over the fit (%)",
         "PA gain over the fit (%)"],
    )  # fmt: skip
    table.add("(the initial fit)", "-", *base, 0.0, 0.0)
    variants = {"11 clips mirrored, retimed, tumbled + 120 generated (shipped config)": (SHIPPED, 0, 0)}
    variants[f"+ {args.splice} splices + {args.blend} blends"] = (None, args.splice, args.blend)
    if args.alone:
        variants[f"+ {args.splice} splices"] = (None, args.splice, 0)
        variants[f"+ {args.blend} blends"] = (None, 0, args.blend)
    for name, (weights, splice, blend) in variants.items():
        weights = weights or _trained(_variant_config(args.out, splice, blend))
        G, _ = load_generator(weights)
        pred = np.concatenate([joints(t, correct_motion(t["quats_init"], t["conf"], G)) for t in takes])
        row = (1000 * mpjpe(pred, truth), 1000 * pa_mpjpe(pred, truth))
        n = len(take_specs("train", replace(config, splice_takes=splice, blend_takes=blend)))
        table.add(name, n, *row, 100 * (1 - row[0] / base[0]), 100 * (1 - row[1] / base[1]))
        print(f"{name}: done", file=sys.stderr, flush=True)
    table.print()
    results.write()


if __name__ == "__main__":
    main()
