#!/usr/bin/env python
"""The performer's proportions (core/fit/shape.py) on synthetic takes of known bodies: choose the
fit's weights on TRAINING takes, report them on the held-out ones.

    .venv/bin/python -m scripts.bench.shape [--split train|test] [--every 1]
        [--grid sigma_prior=0.15,0.3,0.6 lambda_bones=0,1 hold_height=1 iterations=3] [--refine]
        [--out out/benchmark/shape.md]

Each take (rendered, seen by the real detector; its body drawn from the split's phenotypes) is
captured as a user without a scan would: the initial fit and HybridNet on the DEFAULT body
(anny's average sliders). For each grid point the body is then fitted to the clip, and scored
against the take's true body: the rest skeleton's bone lengths (mm, mean over the 14 bones),
the same after scaling the fitted skeleton to the true one's total length (the proportions,
which one camera can see, apart from the size, which it cannot), and the height (mm).
``--refine`` also runs the robust optimization on the default body, on the fitted body (first
grid point) and on the true body, and scores the motions against the truth: MPJPE, PA-MPJPE and
absolute MPJPE (mm)."""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.fit.monocular import fit_monocular
from challencap_blender.core.fit.shape import ShapeFitOptions, fit_phenotype
from challencap_blender.core.hybridnet.network import (
    SHIPPED_WEIGHTS,
    canonical_hemisphere,
    correct_motion,
    load_generator,
    take_world_map,
)
from challencap_blender.core.model.body import PHENOTYPES, anny_template
from challencap_blender.core.model.landmarks import keypoint_offsets
from challencap_blender.core.model.metrics import mpjpe, pa_mpjpe
from challencap_blender.core.optimize.options import RefineOptions
from challencap_blender.training.dataset import PHENOTYPE_ORDER, load_or_build_video_takes
from challencap_blender.training.train import DEFAULT_CONFIG, load_config
from scripts.bench.harness import add_every, recorded, refine_take


def body_errors(fitted, true) -> tuple[float, float, float]:
    """Bone-length error (mm, mean over bones), the same with the fitted skeleton scaled to the
    true one's total bone length (the proportions), and the height error (mm, absolute)."""
    a, b = fitted.skeleton.bone_lengths[1:], true.skeleton.bone_lengths[1:]
    return (
        1000 * float(np.abs(a - b).mean()),
        1000 * float(np.abs(a * b.sum() / a.sum() - b).mean()),
        1000 * abs(fitted.height - true.height),
    )


def prepare(takes: list[dict], weights: str) -> list[dict]:
    """Each take captured on the default body up to HybridNet (module docstring)."""
    G, _ = load_generator(weights)
    default = anny_template()
    out = []
    for i, t in enumerate(takes):
        fit = fit_monocular(
            default.skeleton,
            t["K"],
            Observations(t["keypoints"], t["conf"], world=t.get("world")),
            keypoint_offsets=keypoint_offsets(default),
        )
        q_init = canonical_hemisphere(fit.quats(default.skeleton))
        q = correct_motion(q_init, t["conf"], G, world=take_world_map(t, default.skeleton))
        true = anny_template(**dict(zip(PHENOTYPE_ORDER, t["phenotype"].tolist(), strict=False)))
        out.append({"take": t, "quats": q, "root_t": fit.root_t, "true": true})
        print(f"prepared take {i + 1}/{len(takes)}", file=sys.stderr, flush=True)
    return out


def refined(p: dict, template, root_t: np.ndarray) -> np.ndarray:
    """The robust optimization's joints (T, 15, 3) on ``template`` from the prepared motion."""
    r = refine_take(p["take"], template, (p["quats"], root_t), options=RefineOptions())
    return template.skeleton.joints_from_quats(r.quats, r.root_t)


def _refined_rows(prepared, default, fits: dict, names) -> list[str]:
    """The robust optimization on the default, the first fitted and the true body: a markdown table."""
    first = fits[next(iter(fits))]
    gts = np.concatenate(
        [p["true"].skeleton.joints_from_quats(p["take"]["quats_gt"], p["take"]["root_t_gt"]) for p in prepared]
    )
    rows = {
        "default body": [refined(p, default, p["root_t"]) for p in prepared],
        f"fitted body ({', '.join(f'{n} {v:g}' for n, v in zip(names, next(iter(fits)), strict=False))})": [
            refined(p, f.template, f.root_t) for p, f in zip(prepared, first, strict=False)
        ],
        "true body (oracle)": [refined(p, p["true"], p["root_t"]) for p in prepared],
    }
    lines = [
        "",
        "| robust optimization on | MPJPE (mm) | PA-MPJPE (mm) | absolute MPJPE (mm) |",
        "|---|---:|---:|---:|",
    ]
    for name, preds in rows.items():
        pred = np.concatenate(preds)
        lines.append(
            f"| {name} | {1000 * mpjpe(pred, gts):.1f} | {1000 * pa_mpjpe(pred, gts):.1f} | "
            f"{1000 * mpjpe(pred, gts, None):.1f} |"
        )
    return lines


def _arguments() -> argparse.Namespace:
    """The command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=("train", "test"), default="train")
    add_every(parser, 1, "every k-th take of the split's video takes")
    parser.add_argument("--grid", nargs="*", default=["sigma_prior=0.15,0.3,0.6", "lambda_bones=0,1"])
    parser.add_argument("--config", default=DEFAULT_CONFIG)
    parser.add_argument("--weights", default=SHIPPED_WEIGHTS)
    parser.add_argument("--refine", action="store_true")
    parser.add_argument("--out", default=None, help="also write the tables to this markdown file")
    return parser.parse_args()


def main() -> None:
    args = _arguments()
    config = load_config(args.config).data
    takes = load_or_build_video_takes(args.split, config, every=16 if args.split == "train" else 1)[:: args.every]
    prepared = prepare(takes, args.weights)
    kinds = {"iterations": int, "max_frames": int, "hold_height": lambda v: bool(int(v))}
    names, values = zip(
        *[
            (g.split("=")[0], [kinds.get(g.split("=")[0], float)(v) for v in g.split("=")[1].split(",")])
            for g in args.grid
        ],
        strict=False,
    )
    default = anny_template()
    lines = [f"{len(prepared)} {args.split} takes ({sum(len(p['quats']) for p in prepared)} frames)", ""]
    lines += [
        "| body | " + " | ".join(names) + " | bone lengths (mm) | proportions (mm) | height (mm) | s/take |",
        "|---|" + "---:|" * (len(names) + 4),
    ]
    base = np.mean([body_errors(default, p["true"]) for p in prepared], 0)
    lines.append(
        "| default (anny's average) | "
        + " | ".join("-" for _ in names)
        + " | "
        + " | ".join(f"{v:.1f}" for v in base)
        + " | - |"
    )
    fits = {}
    for combo in itertools.product(*values):
        kw = dict(zip(names, combo, strict=False))
        tick = time.perf_counter()
        found = [
            fit_phenotype(
                p["quats"],
                p["root_t"],
                Observations(p["take"]["keypoints"], p["take"]["conf"], world=p["take"].get("world")),
                p["take"]["K"],
                options=ShapeFitOptions(**kw),
            )
            for p in prepared
        ]
        took = (time.perf_counter() - tick) / len(prepared)
        fits[combo] = found
        err = np.mean([body_errors(f.template, p["true"]) for f, p in zip(found, prepared, strict=False)], 0)
        lines.append(
            "| fitted | "
            + " | ".join(f"{v:g}" if not isinstance(v, bool) else str(v) for v in combo)
            + " | "
            + " | ".join(f"{v:.1f}" for v in err)
            + f" | {took:.1f} |"
        )
        print(lines[-1], file=sys.stderr, flush=True)
    if args.refine:
        lines += _refined_rows(prepared, default, fits, names)
    sliders = {k: np.mean([f.phenotype[k] for f in fits[next(iter(fits))]]) for k in PHENOTYPES}
    lines += ["", "mean fitted sliders (first grid point): " + ", ".join(f"{k} {v:.2f}" for k, v in sliders.items())]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    with recorded("shape"):
        main()
