#!/usr/bin/env python
"""ms/frame of each capture stage (decode, detect, fit, overlay) on the demo clip.

    .venv/bin/python scripts/benchmark_speed.py [--frames A:B] [--repeats N]

Decode and detect are timed inside one streaming pass (mediapipe, model_complexity=1); the fit
is timed on the detected keypoints, best of N repeats (it is deterministic)."""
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
from challencap_blender.core.pipeline import CaptureOptions, capture, demo_clip, write_outputs  # noqa: E402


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
    with tempfile.TemporaryDirectory() as tmp:
        tick = time.perf_counter()
        write_outputs(result, tmp)
        t["overlay"] = time.perf_counter() - tick
    print(f"demo clip: {video.name}, {T} frames {result.video.width}x{result.video.height}; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print()
    print("| stage | ms/frame | frames/s |")
    print("|---|---:|---:|")
    for stage in ("decode", "detect", "fit", "overlay"):
        print(f"| {stage} | {1000 * t[stage] / T:.1f} | {T / t[stage]:.0f} |")
    total = sum(t[s] for s in ("decode", "detect", "fit"))
    print(f"| capture (decode+detect+fit) | {1000 * total / T:.1f} | {T / total:.0f} |")
    print()
    print(f"(template load, once per run: {t['template']:.2f} s; fit: best of {args.repeats})")


if __name__ == "__main__":
    main()
