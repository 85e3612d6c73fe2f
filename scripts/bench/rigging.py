#!/usr/bin/env python
"""Time and peak memory to rig synthetic scans of ~20k and ~100k vertices (2-core CPU).

    .venv/bin/python -m scripts.bench.rigging [--sizes 20000 100000] [--subdivide 2 3 4]

Each size runs in its own process (a clean peak RSS): a clothed, noisy anny scan voxel-remeshed
by Blender to about that many vertices, then ``rig_scan`` (load excluded; fit, transfer and
inpainting included). Also reports the joint error against the true skeleton. ``--subdivide``
adds photogrammetry-sized scans: anny's default body split N times (each triangle into four:
0.22M, 0.88M, 3.5M vertices for 2, 3, 4), its own joints the truth. ``--command N`` runs the
whole ``rig`` command (read a binary PLY, rig, write RIG.npz) on that body refined to exactly N
vertices (5,000,000: a photogrammetry scan), peak RSS of that process."""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

from scripts.bench.harness import recorded

VOXEL_FOR = {20000: 0.0116, 100000: 0.0052}  # m, measured to give ~20k / ~100k vertices


def one(size: int) -> dict:
    import numpy as np

    from challencap_blender.rigging.rig import rig_scan
    from challencap_blender.rigging.scan import normalize_scan
    from tests.support.synthetic_scans import make_scan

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


def _split_in_four(v, f, most_vertices: int | None = None):
    """Every triangle of (v (V, 3), f (F, 3)) split in four at its edges' midpoints; None where
    that would make more than ``most_vertices`` vertices."""
    import numpy as np

    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    unique, inverse = np.unique(edges, axis=0, return_inverse=True)
    if most_vertices is not None and len(v) + len(unique) > most_vertices:
        return None
    ab, bc, ca = (len(v) + inverse.reshape(3, -1)).astype(np.int64)
    v = np.concatenate([v, v[unique].mean(1)])
    a, b, c = f.T
    f = np.concatenate([np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return v, f


def subdivided_body(levels: int):
    """Anny's default body (body frame, y up) with every triangle split in four ``levels`` times:
    vertices (V, 3), faces (F, 3), the body's joints (15, 3)."""
    from challencap_blender.core.model.body import anny_template

    body = anny_template()
    v, f = body.vertices, body.faces
    for _ in range(levels):
        v, f = _split_in_four(v, f)
    return v, f, body.joints


def body_of_size(vertices: int):
    """Anny's default body refined to exactly ``vertices`` vertices: split in four while that
    stays under the count, then triangles spread over the body split at their centroid (one
    vertex each). Vertices (V, 3), faces (F, 3), joints (15, 3)."""
    import numpy as np

    v, f, joints = subdivided_body(0)
    while (finer := _split_in_four(v, f, vertices)) is not None:
        v, f = finer
    extra = vertices - len(v)
    if extra > len(f):
        raise ValueError(f"{vertices} vertices: more than one centroid split per triangle")
    split = np.zeros(len(f), bool)
    split[np.linspace(0, len(f) - 1, extra).astype(np.int64)] = True
    x = len(v) + np.arange(extra)
    a, b, c = f[split].T
    v = np.concatenate([v, v[f[split]].mean(1)])
    f = np.concatenate([f[~split], np.stack([a, b, x], 1), np.stack([b, c, x], 1), np.stack([c, a, x], 1)])
    return v, f, joints


def subdivided(levels: int) -> dict:
    """rig_scan on anny's default body split ``levels`` times (midpoints of every edge)."""
    import numpy as np

    from challencap_blender.rigging.rig import rig_scan
    from challencap_blender.rigging.scan import normalize_scan

    v, f, joints = subdivided_body(levels)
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
        "joint_err_mm": 1000 * float(np.linalg.norm(rig.joints - joints, axis=1).mean()),
    }


HAIR_OFFSET = 0.06  # m: beyond TransferOptions.max_distance


def rig_command(vertices: int) -> dict:
    """The whole ``rig`` command on a binary PLY of anny's body refined to ``vertices``
    vertices, the head pushed out as hair would be (inpainted), in its own process: reading the
    file, rigging, writing RIG.npz. Its peak RSS and wall time."""
    import tempfile

    import numpy as np
    import trimesh

    from challencap_blender.rigging.rig import RiggedScan
    from challencap_blender.rigging.scan import vertex_normals

    v, f, joints = body_of_size(vertices)
    # hair: the top 12 cm of the head (~13 % of the vertices) 6 cm off the body, inpainted
    head = v[:, 1] > v[:, 1].max() - 0.12
    v[head] += HAIR_OFFSET * vertex_normals(v, f)[head]
    with tempfile.TemporaryDirectory() as tmp:
        ply, rig_file = Path(tmp) / "scan.ply", Path(tmp) / "rig.npz"
        trimesh.Trimesh(v, f, process=False).export(ply)
        del v, f
        cmd = [sys.executable, "-m", "challencap_blender", "rig", str(ply), "--out", str(rig_file)]
        cmd += ["--units", "m", "--up", "y", "--quiet"]
        tick = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=Path(__file__).resolve().parents[2])
        seconds = time.perf_counter() - tick
        rig = RiggedScan.load(rig_file)
        return {
            "vertices": len(rig.vertices),
            "seconds": seconds,
            "fit_seconds": rig.report["seconds"],
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
            "joint_err_mm": 1000 * float(np.linalg.norm(rig.joints - joints, axis=1).mean()),
            "file_mb": rig_file.stat().st_size / 2**20,
            "inpainted": 1.0 - rig.report["accepted_fraction"],
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[20000, 100000])
    parser.add_argument("--subdivide", type=int, nargs="*", default=[], metavar="LEVELS")
    parser.add_argument("--command", type=int, nargs="*", default=[], metavar="VERTICES")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--one-subdivided", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--one-command", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one_command:
        print(json.dumps(rig_command(args.one_command)))
        return
    if args.one:
        print(json.dumps(one(args.one)))
        return
    if args.one_subdivided is not None:
        print(json.dumps(subdivided(args.one_subdivided)))
        return
    print("| scan vertices | rig time (s) | of which body fit (s) | peak RSS (MB) | joint error (mm) ", end="")
    print("| inpainted | RIG.npz (MB) |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    runs = [["--one", str(size)] for size in args.sizes] + [["--one-subdivided", str(n)] for n in args.subdivide]
    runs += [["--one-command", str(n)] for n in args.command]
    for flags in runs:
        out = subprocess.run([sys.executable, __file__, *flags], capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        extra = f"{100 * r['inpainted']:.0f} % | {r['file_mb']:.0f}" if "file_mb" in r else " | "
        print(
            f"| {r['vertices']} | {r['seconds']:.1f} | {r['fit_seconds']:.1f} | {r['peak_rss_mb']:.0f} "
            f"| {r['joint_err_mm']:.1f} | {extra} |"
        )


if __name__ == "__main__":
    with recorded("rigging"):
        main()
