#!/usr/bin/env python
"""Score a capture against the truth of a ``synth`` clip, for every stage its motion.npz holds.

    python -m challencap_blender synth --clip cartwheel --out clip
    python -m challencap_blender capture clip/video.mp4 --intrinsics $(cat clip/intrinsics.txt) --out cap
    .venv/bin/python -m scripts.bench.score_capture --truth clip/truth.npz --motion cap/motion.npz

Frames are matched by video frame index (motion.npz's frame_indices). Metrics, over matched
frames: root-aligned MPJPE and PA-MPJPE (mm), PCK@0.5 and @0.3 (% of joints within that share
of the torso length, root-aligned), absolute MPJPE in the camera frame (mm; global position),
acceleration error (mm/frame^2, root-aligned) and foot sliding (mm/frame on frames where the
true ankle moves under 5 mm). Prints a markdown table; ``--json`` writes the numbers too.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from challencap_blender.core.io.motion import Motion
from challencap_blender.core.io.truth import load_truth
from challencap_blender.core.model.metrics import acceleration_error, foot_sliding, mpjpe, pa_mpjpe, pck, still_ankles
from challencap_blender.core.model.skeleton import Skeleton
from scripts.bench.harness import recorded


def stage_motions(motion: Motion) -> dict[str, np.ndarray]:
    """(T, 15, 3) camera-frame joints of every stage the capture saved."""
    skeleton = Skeleton(motion.rest_joints)
    out = {}
    if "quats_init" in motion.extras:
        out["initial fit"] = skeleton.joints_from_quats(motion.extras["quats_init"], motion.extras["root_t_init"])
    if "quats_hybrid" in motion.extras:
        out["+ HybridNet"] = skeleton.joints_from_quats(motion.extras["quats_hybrid"], motion.extras["root_t_init"])
    stages = str(motion.extras.get("stages", ""))
    if "refine" in stages:
        out["+ robust optimization (final)"] = motion.joints3d()
    elif not out:
        out["final"] = motion.joints3d()
    return out


def score(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """The metrics of ``pred`` against ``truth`` (both (T, 15, 3) camera frame, metres)."""
    contact = still_ankles(truth)
    rel = lambda x: x - x[:, :1]  # noqa: E731
    return {
        "MPJPE": 1000 * mpjpe(pred, truth),
        "PA-MPJPE": 1000 * pa_mpjpe(pred, truth),
        "PCK@0.5": pck(pred, truth, 0.5),
        "PCK@0.3": pck(pred, truth, 0.3),
        "absolute MPJPE": 1000 * mpjpe(pred, truth, root=None),
        "accel error": 1000 * acceleration_error(rel(pred), rel(truth)) if len(pred) > 2 else float("nan"),
        "foot sliding": 1000 * foot_sliding(pred, contact) if contact[1:].any() else float("nan"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--truth", type=Path, required=True, help="truth.npz written by synth")
    parser.add_argument("--motion", type=Path, required=True, help="motion.npz written by capture")
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    args = parser.parse_args(argv)
    try:
        truth = load_truth(args.truth)
        if not args.motion.is_file():
            raise FileNotFoundError(f"{args.motion}: no such file (capture writes OUT/motion.npz)")
        motion = Motion.load(args.motion)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    frames = np.asarray(motion.frame_indices)
    keep = frames < len(truth["joints3d_cam"])
    if not keep.any():
        print(f"error: {args.motion} has no frame of the {len(truth['joints3d_cam'])}-frame truth", file=sys.stderr)
        return 2
    gt = truth["joints3d_cam"][frames[keep]]
    rows = {name: score(joints[keep], gt) for name, joints in stage_motions(motion).items()}
    cols = list(next(iter(rows.values())))
    units = {"PCK@0.5": "%", "PCK@0.3": "%", "accel error": "mm/frame²", "foot sliding": "mm/frame"}
    print(f"{args.motion} against {args.truth}: {int(keep.sum())} frames")
    print("| stage | " + " | ".join(f"{c} ({units.get(c, 'mm')})" for c in cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for name, s in rows.items():
        print(f"| {name} | " + " | ".join(f"{s[c]:.1f}" for c in cols) + " |")
    if args.json:
        args.json.write_text(json.dumps({"frames": int(keep.sum()), "stages": rows}, indent=2))
    return 0


if __name__ == "__main__":
    with recorded("score_capture"):
        code = main()
    raise SystemExit(code)
