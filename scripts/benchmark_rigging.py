#!/usr/bin/env python
"""Time and peak memory to rig synthetic scans of ~20k and ~100k vertices (2-core CPU).

    .venv/bin/python scripts/benchmark_rigging.py [--sizes 20000 100000]

Each size runs in its own process (a clean peak RSS): a clothed, noisy anny scan voxel-remeshed
by Blender to about that many vertices, then ``rig_scan`` (load excluded; fit, transfer and
inpainting included). Also reports the joint error against the true skeleton."""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

VOXEL_FOR = {20000: 0.0116, 100000: 0.0052}  # m, measured to give ~20k / ~100k vertices


def one(size: int) -> dict:
    import numpy as np

    from challencap_blender.blender.synthetic_scans import make_scan
    from challencap_blender.rigging.rig import rig_scan
    from challencap_blender.rigging.scan import normalize_scan

    voxel = VOXEL_FOR.get(size, 0.0116 * (20000 / size) ** 0.5)
    s = make_scan(
        dict(gender=0.3, age=0.5, muscle=0.6, weight=0.6, height=0.6, proportions=0.5),
        "A",
        voxel_size=voxel,
        cloth=0.01,
        noise=0.001,
        holes=4,
    )
    scan = normalize_scan(s.vertices, s.faces, units="m", up="z")
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tick = time.perf_counter()
    rig = rig_scan(scan)
    seconds = time.perf_counter() - tick
    err = float(np.linalg.norm(rig.joints - s.true_joints, axis=1).mean())
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "vertices": len(scan.vertices),
        "seconds": seconds,
        "fit_seconds": rig.report["seconds"],
        "peak_rss_mb": peak / 1024,
        "before_mb": base / 1024,
        "joint_err_mm": 1000 * err,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20000, 100000])
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one(args.one)))
        return
    print("| scan vertices | rig time (s) | of which body fit (s) | peak RSS (MB) | joint error (mm) |")
    print("|---:|---:|---:|---:|---:|")
    for size in args.sizes:
        out = subprocess.run([sys.executable, __file__, "--one", str(size)], capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"| {r['vertices']} | {r['seconds']:.1f} | {r['fit_seconds']:.1f} | {r['peak_rss_mb']:.0f} "
            f"| {r['joint_err_mm']:.1f} |"
        )


if __name__ == "__main__":
    main()
