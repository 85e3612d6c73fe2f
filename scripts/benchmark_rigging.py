#!/usr/bin/env python
"""Time and peak memory to rig synthetic scans of ~20k and ~100k vertices (2-core CPU).

    .venv/bin/python scripts/benchmark_rigging.py [--sizes 20000 100000] [--subdivide 2 3 4]

Each size runs in its own process (a clean peak RSS): a clothed, noisy anny scan voxel-remeshed
by Blender to about that many vertices, then ``rig_scan`` (load excluded; fit, transfer and
inpainting included). Also reports the joint error against the true skeleton. ``--subdivide``
adds photogrammetry-sized scans: anny's default body split N times (each triangle into four:
0.22M, 0.88M, 3.5M vertices for 2, 3, 4), its own joints the truth."""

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


def subdivided(levels: int) -> dict:
    """rig_scan on anny's default body split ``levels`` times (midpoints of every edge)."""
    import numpy as np

    from challencap_blender.core.body import anny_template
    from challencap_blender.rigging.rig import rig_scan
    from challencap_blender.rigging.scan import normalize_scan

    body = anny_template()
    v, f = body.vertices, body.faces
    for _ in range(levels):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        ab, bc, ca = (len(v) + inverse.reshape(3, -1)).astype(np.int64)
        v = np.concatenate([v, v[unique].mean(1)])
        a, b, c = f.T
        f = np.concatenate([np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    scan = normalize_scan(v, f, units="m", up="y")
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tick = time.perf_counter()
    rig = rig_scan(scan)
    seconds = time.perf_counter() - tick
    return {
        "vertices": len(scan.vertices),
        "seconds": seconds,
        "fit_seconds": rig.report["seconds"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "before_mb": base / 1024,
        "joint_err_mm": 1000 * float(np.linalg.norm(rig.joints - body.joints, axis=1).mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[20000, 100000])
    parser.add_argument("--subdivide", type=int, nargs="*", default=[], metavar="LEVELS")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--one-subdivided", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one(args.one)))
        return
    if args.one_subdivided is not None:
        print(json.dumps(subdivided(args.one_subdivided)))
        return
    print("| scan vertices | rig time (s) | of which body fit (s) | peak RSS (MB) | joint error (mm) |")
    print("|---:|---:|---:|---:|---:|")
    runs = [["--one", str(size)] for size in args.sizes] + [["--one-subdivided", str(n)] for n in args.subdivide]
    for flags in runs:
        out = subprocess.run([sys.executable, __file__, *flags], capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"| {r['vertices']} | {r['seconds']:.1f} | {r['fit_seconds']:.1f} | {r['peak_rss_mb']:.0f} "
            f"| {r['joint_err_mm']:.1f} |"
        )


if __name__ == "__main__":
    main()
