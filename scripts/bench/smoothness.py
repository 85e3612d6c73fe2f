#!/usr/bin/env python
"""What ``--smoothness`` does: MPJPE and acceleration error of the robust optimization against S,
on held-out rendered takes.

    .venv/bin/python -m scripts.bench.smoothness [--every 2] [--values 0,0.25,0.5,0.75,1] [--out out/benchmark]

The held-out takes of the default training config (rendered, seen by the real detector, the
calibrated confidence; cached), HybridNet (shipped) on their initial fits, then the robust
optimization as capture runs it (silhouettes, world landmarks, contacts) with λ_T scaled by
``smoothness_factor(S)`` (core/pipeline/options.py). Prints a markdown table (root-aligned MPJPE, mm;
acceleration error, mm/frame²; foot sliding, mm/frame) and writes ``smoothness.png``.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from challencap_blender.core.hybridnet.network import (
    SHIPPED_WEIGHTS,
)
from challencap_blender.core.model.metrics import acceleration_error, foot_sliding, mpjpe, still_ankles
from challencap_blender.core.optimize.options import RefineOptions
from challencap_blender.core.pipeline.options import smoothness_factor
from challencap_blender.training.dataset import load_or_build_video_takes
from challencap_blender.training.train import DEFAULT_CONFIG, load_config
from scripts.bench.harness import add_every, add_out, prepared_takes, recorded, refine_take

ROOT = Path(__file__).resolve().parents[2]


def prepare(every: int) -> list[tuple]:
    """(take, template, silhouettes, HybridNet's quats, true joints) per held-out take."""
    return prepared_takes(load_or_build_video_takes("test", load_config(DEFAULT_CONFIG).data)[::every], SHIPPED_WEIGHTS)


def score(prepared: list[tuple], smoothness: float) -> dict[str, float]:
    """The robust optimization of every take at ``smoothness``: MPJPE (mm), acceleration error
    (mm/frame²) and foot sliding (mm/frame), over all frames."""
    options = RefineOptions()
    options = replace(options, lambda_t=options.lambda_t * smoothness_factor(smoothness))
    preds, accel, slides, planted = [], [], [], []
    for t, tpl, sil, q, gt in prepared:
        r = refine_take(t, tpl, (q, t["root_t_init"]), options=options, silhouettes=sil)
        pred = tpl.skeleton.joints_from_quats(r.quats, r.root_t)
        preds.append(pred)
        accel.append((acceleration_error(pred, gt), len(gt)))
        still = still_ankles(gt)
        slides.append(foot_sliding(pred, still))
        planted.append((still[1:] & still[:-1]).sum())
    gts = np.concatenate([p[4] for p in prepared])
    return {
        "MPJPE": 1000 * mpjpe(np.concatenate(preds), gts),
        "accel": 1000 * np.average([a for a, _ in accel], weights=[n for _, n in accel]),
        "sliding": 1000 * np.average(slides, weights=np.maximum(planted, 1e-9)),
    }


def plot(rows: dict[float, dict[str, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = sorted(rows)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(s, [rows[v]["MPJPE"] for v in s], "o-", color="tab:blue", label="MPJPE (mm)")
    ax.set_xlabel("--smoothness S (λ_T × 100^(2S−1))")
    ax.set_ylabel("MPJPE (mm, root-aligned)", color="tab:blue")
    twin = ax.twinx()
    twin.plot(s, [rows[v]["accel"] for v in s], "s--", color="tab:red", label="acceleration error")
    twin.set_ylabel("acceleration error (mm/frame²)", color="tab:red")
    ax.axvline(0.5, color="grey", lw=0.8, ls=":")
    ax.set_title("held-out rendered takes")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_every(parser, 2, "every k-th held-out take")
    parser.add_argument("--values", default="0,0.25,0.5,0.75,1")
    add_out(parser, ROOT / "out" / "benchmark")
    args = parser.parse_args()
    prepared = prepare(args.every)
    values = [float(v) for v in args.values.split(",")]
    frames = sum(len(p[4]) for p in prepared)
    print(f"{len(prepared)} held-out takes, {frames} frames\n")
    print("| smoothness S | λ_T | MPJPE (mm) | acceleration error (mm/frame²) | foot sliding (mm/frame) |")
    print("|---:|---:|---:|---:|---:|")
    rows = {}
    for s in values:
        rows[s] = score(prepared, s)
        r = rows[s]
        lam = RefineOptions().lambda_t * smoothness_factor(s)
        print(f"| {s:g} | {lam:g} | {r['MPJPE']:.1f} | {r['accel']:.2f} | {r['sliding']:.2f} |", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    plot(rows, args.out / "smoothness.png")
    print(f"\n(plot: {args.out / 'smoothness.png'})")


if __name__ == "__main__":
    with recorded("smoothness"):
        main()
