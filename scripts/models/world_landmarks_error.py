#!/usr/bin/env python
"""How wrong mediapipe's world landmarks are, measured where the truth is known: synthetic takes
whose main view was rendered and seen by capture's detection pass (issue 14, lever 1).

    .venv/bin/python -m scripts.models.world_landmarks_error [--split train] [--every 16]

The takes are the default config's video takes (training/dataset.py load_or_build_video_takes:
rendered main view, mediapipe, label-flip fix applied to the world joints too, the calibrated
confidence). mediapipe's world joints are hip-centred and camera-aligned, so they are compared
with the true joints in the camera frame minus the true pelvis, with no rotation: per joint the
mean error (mm) in-plane (x, y) and in depth (z); then against the calibrated confidence
(quartile bins); in frames the flip fix mirrored; and how often the depth-mirrored landmarks
(z -> -z) would be closer to the truth than the landmarks themselves. Training takes by default:
weights chosen from this must not look at the held-out ones.

Last, the bones' direction errors (the chord between unit directions, what E_W measures) per
bone and confidence quartile: the error model of core/optimize/world_error.py, which ``--write PATH``
saves (the shipped one: ``--write challencap_blender/weights/world_error.json``, training takes).
"""

from __future__ import annotations

import argparse

import numpy as np

from challencap_blender.core.model.kinematics import bone_directions
from challencap_blender.core.model.metrics import pa_mpjpe
from challencap_blender.core.model.skeleton import JOINT_INDEX, JOINT_NAMES, PARENTS, Skeleton
from challencap_blender.core.optimize.world_error import fit_world_error_model
from challencap_blender.training.dataset import load_or_build_video_takes
from challencap_blender.training.train import DEFAULT_CONFIG, load_config
from scripts.bench.harness import add_every, recorded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="train", choices=("train", "test"))
    add_every(parser, 16, "every k-th take of the split")
    parser.add_argument("--write", default=None, help="save the bones' error model (core/optimize/world_error.py) here")
    args = parser.parse_args()
    takes = load_or_build_video_takes(args.split, load_config(DEFAULT_CONFIG).data, every=args.every)
    P = JOINT_INDEX["pelvis"]
    errs, conf, mirrored, depth_flip_better, frames, pa = [], [], [], [], 0, []
    chords, bone_conf = [], []
    for t in takes:
        world = t["world"]
        found = np.isfinite(world).all(axis=(1, 2))
        truth = Skeleton(t["rest_joints"]).joints_from_quats(t["quats_gt"], t["root_t_gt"])
        rel = (truth - truth[:, P : P + 1])[found]
        w = world[found] - world[found, P : P + 1]
        errs.append(w - rel)
        pa.append((pa_mpjpe(w[:, 1:], rel[:, 1:]), len(w)))
        conf.append(t["conf"][found])
        mirrored.append(np.repeat(t["label_flips"][found][:, None], len(JOINT_NAMES), 1))
        flipped = w * np.array([1.0, 1.0, -1.0])
        depth_flip_better.append(
            np.linalg.norm(flipped - rel, axis=-1).mean(1) + 0.01 < np.linalg.norm(w - rel, axis=-1).mean(1)
        )
        frames += int(found.sum())
        u_true, _ = bone_directions(rel)
        u_world, _ = bone_directions(w)
        chords.append(np.linalg.norm(u_world - u_true, axis=-1))
        c_found = t["conf"][found]
        bone_conf.append(np.minimum(c_found[:, 1:], c_found[:, list(PARENTS[1:])]))
    e, c, m = np.concatenate(errs), np.concatenate(conf), np.concatenate(mirrored)
    norm = np.linalg.norm(e, axis=-1)
    print(f"{len(takes)} {args.split} takes (every {args.every}), {frames} frames with world landmarks; "
          f"root-aligned error {1000 * norm[:, 1:].mean():.1f} mm over the 14 non-root joints "
          f"(PA-MPJPE {1000 * sum(v * n for v, n in pa) / frames:.1f}); "
          f"depth-mirrored landmarks closer to the truth in {100 * np.concatenate(depth_flip_better).mean():.1f} % "
          "of frames")  # fmt: skip
    print()
    print("| joint | error (mm) | in-plane (mm) | depth (mm) | median (mm) |")
    print("|---|---:|---:|---:|---:|")
    for j, name in enumerate(JOINT_NAMES):
        if j == P:
            continue
        plane = np.linalg.norm(e[:, j, :2], axis=-1)
        print(f"| {name} | {1000 * norm[:, j].mean():.1f} | {1000 * plane.mean():.1f} | "
              f"{1000 * np.abs(e[:, j, 2]).mean():.1f} | {1000 * np.median(norm[:, j]):.1f} |")  # fmt: skip
    print()
    joints = np.arange(len(JOINT_NAMES)) != P
    cj, nj, mj = c[:, joints].ravel(), norm[:, joints].ravel(), m[:, joints].ravel()
    edges = np.quantile(cj, [0, 0.25, 0.5, 0.75, 1.0])
    print("| calibrated confidence of the 2D keypoint | joints | world landmark error (mm) |")
    print("|---|---:|---:|")
    for lo, hi in zip(edges[:-1], edges[1:], strict=False):
        inside = (cj >= lo) & (cj <= hi)
        print(f"| {lo:.2f}–{hi:.2f} | {int(inside.sum())} | {1000 * nj[inside].mean():.1f} |")
    print(
        f"| frames the flip fix mirrored | {int(mj.sum())} | {1000 * nj[mj].mean() if mj.any() else float('nan'):.1f} |"
    )
    model = fit_world_error_model(
        np.concatenate(chords), np.concatenate(bone_conf),
        meta={"split": args.split, "every": args.every, "takes": len(takes), "frames": frames,
              "script": "scripts/models/world_landmarks_error.py"},
    )  # fmt: skip
    print()
    bins = [f"{lo:.2f}–{hi:.2f}" for lo, hi in zip(model.edges[:-1], model.edges[1:], strict=False)]
    print("| bone (child joint) | " + " | ".join(f"RMS chord, conf {b}" for b in bins) + " | weight, top bin |")
    print("|---|" + "---:|" * (len(bins) + 1))
    for b in range(len(JOINT_NAMES) - 1):
        cells = " | ".join(f"{np.sqrt(v):.2f}" for v in model.chord2[b])
        print(f"| {JOINT_NAMES[b + 1]} | {cells} | {model.overall / model.chord2[b, -1]:.2f} |")
    print(f"\nRMS chord over every bone: {np.sqrt(model.overall):.3f}")
    if args.write:
        model.save(args.write)
        print(f"wrote {args.write}")


if __name__ == "__main__":
    with recorded("models-world_landmarks_error"):
        main()
