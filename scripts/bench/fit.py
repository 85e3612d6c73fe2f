#!/usr/bin/env python
"""Accuracy of the initial fit on synthetic ground truth (the anny template's skeleton).

    .venv/bin/python -m scripts.bench.fit [--frames N] [--noise PX] [--seed S]

Poses: 'frontal' (coronal-plane motion, synthetic.FRONTAL_RANGES) and 'general' (uniform in 40%
of every joint limit), as smooth motions (cubic splines through a key pose every 15 frames) and
as unrelated frames; a 1080x1920 f=1700 px portrait camera, the subject 2.5-3.5 m away,
Gaussian pixel noise. Multi-view: four such cameras in a ring. Reports root-aligned MPJPE,
absolute MPJPE and the fit's speed."""

from __future__ import annotations

import argparse
import time

import numpy as np

from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.fit.monocular import fit_monocular, fit_multiview
from challencap_blender.core.fit.options import FitOptions
from challencap_blender.core.model.body import anny_template
from challencap_blender.core.model.camera import project_points
from challencap_blender.references import synthetic_motion as synthetic
from scripts.bench.harness import add_frames, recorded


def scene(skeleton, rng, kind: str, smooth: bool, T: int):
    gen = synthetic.frontal_poses if kind == "frontal" else synthetic.random_poses
    if smooth:
        keys = gen(rng, T // 15 + 2)
        theta = synthetic.smooth_motion(keys, 15)[:T]
        yaw = np.interp(np.arange(T), np.arange(len(keys)) * 15, rng.uniform(-0.3, 0.3, len(keys)))
        t = np.stack([np.linspace(-0.3, 0.3, T), np.full(T, 0.1), np.linspace(2.5, 3.5, T)], 1)
    else:
        theta = gen(rng, T)
        yaw = rng.uniform(-0.3, 0.3, T)
        t = np.stack([rng.uniform(-0.3, 0.3, T), rng.uniform(-0.2, 0.2, T), rng.uniform(2.5, 3.5, T)], 1)
    return skeleton.joints_from_angles(theta, synthetic.facing_camera(yaw), t)


def errors(fitted, truth):
    ra = np.linalg.norm((fitted - fitted[:, :1]) - (truth - truth[:, :1]), axis=-1).mean()
    return 1000 * ra, 1000 * np.linalg.norm(fitted - truth, axis=-1).mean()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_frames(parser, 300)
    parser.add_argument("--noise", type=float, default=2.0, help="keypoint noise, px (std)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    skeleton = anny_template().skeleton
    cam = synthetic.portrait_camera()
    T = args.frames
    print(f"{T} frames, {args.noise:g} px noise, seed {args.seed}\n")
    print("| fit | poses | motion | root-aligned MPJPE (mm) | MPJPE (mm) | frames/s |")
    print("|---|---|---|---:|---:|---:|")
    for kind in ("frontal", "general"):
        for smooth in (True, False):
            rng = np.random.default_rng(args.seed)
            truth = scene(skeleton, rng, kind, smooth, T)
            kp = project_points(truth, cam.K) + rng.normal(0, args.noise, truth.shape[:2] + (2,))
            opts = FitOptions() if smooth else FitOptions(keyframe_step=1)
            tick = time.perf_counter()
            r = fit_monocular(skeleton, cam.K, Observations(kp, np.ones(truth.shape[:2])), opts)
            dt = time.perf_counter() - tick
            ra, ab = errors(skeleton.joints_from_angles(r.theta, r.root_rotvec, r.root_t), truth)
            print(
                f"| monocular | {kind} | {'smooth' if smooth else 'unrelated frames'} "
                f"| {ra:.1f} | {ab:.1f} | {T / dt:.0f} |"
            )
    cams = synthetic.ring_of_cameras(4)
    for kind in ("frontal", "general"):
        rng = np.random.default_rng(args.seed)
        truth = scene(skeleton, rng, kind, False, T)
        kp = np.stack([c.project(truth) for c in cams], 1) + rng.normal(0, args.noise, (T, 4, 15, 2))
        tick = time.perf_counter()
        r = fit_multiview(skeleton, cams, kp, np.ones((T, 4, 15)))
        dt = time.perf_counter() - tick
        ra, ab = errors(skeleton.joints_from_angles(r.theta, r.root_rotvec, r.root_t), truth)
        print(f"| 4 views | {kind} | unrelated frames | {ra:.1f} | {ab:.1f} | {T / dt:.0f} |")


if __name__ == "__main__":
    with recorded("fit"):
        main()
