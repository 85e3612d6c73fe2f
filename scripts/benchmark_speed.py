#!/usr/bin/env python
"""ms/frame of each capture stage (decode, detect, fit, HybridNet refine, overlay) on the demo clip.

    .venv/bin/python scripts/benchmark_speed.py [--frames A:B] [--repeats N]

Decode and detect are timed inside one streaming pass (mediapipe, model_complexity=1); the fit
and HybridNet's refinement (the 16-pass symmetry ensemble, shipped weights) are timed on the
detected keypoints, best of N repeats (both are deterministic)."""
from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from challencap_blender.core.fit import fit_monocular  # noqa: E402
from challencap_blender.core.pipeline import (  # noqa: E402
    CaptureOptions, capture, demo_clip, refine_with_hybridnet, write_outputs,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default=None, help="frame range of the demo clip (default: all 100)")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    video, camera = demo_clip()
    result = capture(video, CaptureOptions(frames=args.frames), calibrated_camera=camera)
    T = len(result.motion)
    t = dict(result.timings)
    kp = camera.undistort_pixels(result.motion.keypoints2d)
    best = float("inf")
    for _ in range(args.repeats):
        tick = time.perf_counter()
        fit_monocular(result.template.skeleton, camera.K, kp, result.motion.keypoints_conf)
        best = min(best, time.perf_counter() - tick)
    t["fit"] = best
    best = float("inf")
    for _ in range(args.repeats):
        tick = time.perf_counter()
        refine_with_hybridnet(result.motion.extras["quats_init"], result.motion.conf)
        best = min(best, time.perf_counter() - tick)
    t["refine"] = best
    with tempfile.TemporaryDirectory() as tmp:
        tick = time.perf_counter()
        write_outputs(result, tmp)
        t["overlay"] = time.perf_counter() - tick
    print(f"demo clip: {video.name}, {T} frames {result.video.width}x{result.video.height}; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print()
    print("| stage | ms/frame | frames/s |")
    print("|---|---:|---:|")
    for stage in ("decode", "detect", "fit", "refine", "overlay"):
        print(f"| {stage} | {1000 * t[stage] / T:.1f} | {T / t[stage]:.0f} |")
    total = sum(t[s] for s in ("decode", "detect", "fit", "refine"))
    print(f"| capture (decode+detect+fit+refine) | {1000 * total / T:.1f} | {T / total:.0f} |")
    print()
    print(f"(template load, once per run: {t['template']:.2f} s; fit and refine: best of {args.repeats}; "
          f"refine includes loading the weights)")


if __name__ == "__main__":
    main()
