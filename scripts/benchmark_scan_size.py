#!/usr/bin/env python
"""Rigging big scans: peak memory and time of ``rig_scan`` against the scan's vertex count.

    .venv/bin/python scripts/benchmark_scan_size.py [--vertices 100000,1000000,5000000]

A synthetic scan (blender/synthetic_scans.py: the average anny body in an A pose, metres) is
subdivided (every triangle into four, midpoints shared) until it has at least each count,
written as a binary PLY, then read, normalized and rigged as ``rig`` does it, each size in a
fresh process so its peak RSS (``ru_maxrss``) is its own. Prints a markdown table: vertices,
peak RSS (MB), seconds to read and to rig, and how far the joints are from the unsubdivided
scan's rig (mm; subdividing does not move the surface).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def big_scan(vertices: int):
    """The synthetic scan subdivided to at least ``vertices`` vertices: (vertices, faces)."""
    import trimesh

    from challencap_blender.blender.synthetic_scans import make_scan

    phenotype = dict.fromkeys(("gender", "age", "muscle", "weight", "height", "proportions"), 0.5)
    s = make_scan(phenotype, "A", voxel_size=0.009, noise=0.001, seed=3)
    v, f = s.vertices, s.faces
    while len(v) < vertices:
        v, f = trimesh.remesh.subdivide(v, f)
    return np.asarray(v), np.asarray(f)


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """A binary little-endian PLY of float32 vertices and uint8-counted int32 triangles."""
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    tri = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    tri["n"], tri["i"] = 3, faces
    with path.open("wb") as f:
        f.write(header.encode())
        f.write(np.asarray(vertices, "<f4").tobytes())
        f.write(tri.tobytes())


def run_one(vertices: int) -> dict:
    import resource

    from challencap_blender.rigging.rig import rig_scan
    from challencap_blender.rigging.scan import load_scan

    v, f = big_scan(vertices)
    base_v, base_f = big_scan(0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scan.ply"
        write_ply(path, v, f)
        tick = time.perf_counter()
        scan = load_scan(path)
        read = time.perf_counter() - tick
        del v, f
        tick = time.perf_counter()
        rig = rig_scan(scan)
        rigging = time.perf_counter() - tick
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        write_ply(path, base_v, base_f)
        small = rig_scan(load_scan(path))
    gap = float(np.linalg.norm(rig.joints - small.joints, axis=1).max())
    return {"vertices": len(scan.vertices), "peak_mb": peak, "read": read, "rig": rigging, "gap_mm": 1000 * gap}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vertices", default="100000,1000000,5000000")
    parser.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(run_one(args.one)))
        return
    print("| vertices | peak RSS (MB) | read s | rig s | joints vs the unsubdivided scan (mm) |")
    print("|---:|---:|---:|---:|---:|")
    for n in (int(x) for x in args.vertices.split(",")):
        out = subprocess.run([sys.executable, __file__, "--one", str(n)], capture_output=True, text=True)
        if out.returncode:
            print(f"| {n:,} | failed: {out.stderr.strip().splitlines()[-1]} | | | |", flush=True)
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"| {r['vertices']:,} | {r['peak_mb']:.0f} | {r['read']:.1f} | {r['rig']:.1f} | {r['gap_mm']:.1f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
