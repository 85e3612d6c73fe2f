#!/usr/bin/env python
"""Choose the robust optimization's residual units on TRAINING takes (never the held-out ones).

    .venv/bin/python -m scripts.bench.tune_refinement [--every 16] [--grid sigma_angle=0.05,0.1,0.2 sigma_2d=0.005,0.01]
        [--config challencap_blender/training/configs/hybridnet_error_model.toml] [--weights PT]

The paper's weights (λ_2D 1, λ_T 20, λ_S 0.3) stay; what a reimplementation must choose is the
unit each residual is measured in (core/optimize/refine.py). Every ``--every``-th training take is
synthesized with its keypoints and silhouettes, HybridNet (shipped) refines it, and each grid
point's robust optimization is scored: root-aligned and absolute MPJPE (mm). ``--config``
picks the takes (its [data]: e.g. rendered and seen by the real detector, with the calibrated
confidence), ``--weights`` the HybridNet (fed the confidence it was trained on)."""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from challencap_blender.core.hybridnet.network import (
    SHIPPED_WEIGHTS,
)
from challencap_blender.core.model.metrics import foot_sliding, mpjpe, still_ankles
from challencap_blender.core.optimize.options import RefineOptions
from challencap_blender.training.dataset import load_or_build_video_takes
from challencap_blender.training.train import DEFAULT_CONFIG, load_config
from scripts.bench.harness import add_every, prepared_takes, recorded, refine_take


def _value(kind: str, text: str):
    """A grid value of an option of type ``kind`` ('int', 'float', 'str')."""
    return int(text) if kind == "int" else text if kind == "str" else float(text)


def _arguments() -> argparse.Namespace:
    """The command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_every(parser, 16)
    parser.add_argument("--grid", nargs="*", default=["sigma_angle=0.05,0.1,0.2", "sigma_2d=0.005,0.01,0.02"])
    parser.add_argument("--config", default=DEFAULT_CONFIG, help="the training config whose takes to tune on")
    parser.add_argument("--weights", default=SHIPPED_WEIGHTS, help="HybridNet weights")
    parser.add_argument("--visibility", action="store_true", help="E_2D with the detector's raw visibility as C")
    parser.add_argument(
        "--refit-init",
        action="store_true",
        help="redo the takes' initial fit as capture does: the detector's keypoint definitions "
        "(core.model.landmarks.keypoint_offsets) and the world landmarks' votes",
    )
    return parser.parse_args()


def main() -> None:
    args = _arguments()
    takes = load_or_build_video_takes("train", load_config(args.config).data, every=args.every)
    prepared = prepared_takes(takes, args.weights, refit_init=args.refit_init)
    inits = np.concatenate(
        [tpl.skeleton.joints_from_quats(t["quats_init"], t["root_t_init"]) for t, tpl, *_ in prepared]
    )
    print(f"initial fit: MPJPE {1000 * mpjpe(inits, np.concatenate([p[4] for p in prepared])):.1f}")
    gts = np.concatenate([p[4] for p in prepared])
    fields = RefineOptions.__dataclass_fields__
    names, values = zip(
        *[
            (
                g.split("=")[0],
                [_value(fields[g.split("=")[0]].type, v) for v in g.split("=")[1].split(",")],
            )
            for g in args.grid
        ],
        strict=False,
    )
    print(f"{len(takes)} training takes ({len(gts)} frames)")
    hybrid = np.concatenate([tpl.skeleton.joints_from_quats(q, t["root_t_init"]) for t, tpl, _, q, _ in prepared])
    print(f"HybridNet alone: MPJPE {1000 * mpjpe(hybrid, gts):.1f}, absolute {1000 * mpjpe(hybrid, gts, None):.1f}")
    print("| " + " | ".join(names) + " | MPJPE (mm) | absolute MPJPE (mm) | foot sliding (mm/frame) |")
    print("|" + "---:|" * (len(names) + 3))
    for combo in itertools.product(*values):
        options = RefineOptions(**dict(zip(names, combo, strict=False)))
        preds = []
        for t, tpl, sil, q, _ in prepared:
            c = t["visibility"] if args.visibility else t["conf"]
            r = refine_take(t, tpl, (q, t["root_t_init"]), c, options, silhouettes=sil)
            preds.append(tpl.skeleton.joints_from_quats(r.quats, r.root_t))
        p = np.concatenate(preds)
        slides = [foot_sliding(pred, still_ankles(gt)) for pred, (*_, gt) in zip(preds, prepared, strict=False)]
        planted = [(still_ankles(gt)[1:] & still_ankles(gt)[:-1]).sum() for *_, gt in prepared]
        print(
            "| "
            + " | ".join(f"{v:g}" if not isinstance(v, str) else v for v in combo)
            + f" | {1000 * mpjpe(p, gts):.1f} | "
            f"{1000 * mpjpe(p, gts, None):.1f} | {1000 * np.average(slides, weights=planted):.1f} |",
            flush=True,
        )


if __name__ == "__main__":
    with recorded("tune_refinement"):
        main()
