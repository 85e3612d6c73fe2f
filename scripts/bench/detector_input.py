#!/usr/bin/env python
"""What the size of the frames mediapipe sees costs and changes (the detect_max_side option).

    .venv/bin/python -m scripts.bench.detector_input [--sides 0,1280,960,640] [--size 1920x1080]
        [--clips walk,kick,...]

DeepMimic clips filmed by ``synth`` at ``--size`` (other bodies, clothes, light and cameras
for each seed; none of them the demo), each detected as capture detects it (core.detect.detection.
detect_frames, segmentation on) with the frames shrunk to each of ``--sides`` px on their
longer side (0: as decoded). Against the truth: the median and 90th-percentile 2D error of the
confident keypoints (px in the video), the share of joints found, the median error of
mediapipe's world joints (pelvis-centred, mm), and the IoU of the stored masks with the true
silhouettes. The seconds are the detection pass's own (decoding excluded), and the process's
CPU seconds over it. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from scripts.bench.harness import film, recorded

ROOT = Path(__file__).resolve().parents[2]

#: the confidence above which a keypoint counts as found
CONFIDENT = 0.5


def detect_take(take: Path, side: int):
    """The detection pass on a take's video with frames shrunk to ``side``: (Detections, wall
    seconds of detecting, CPU seconds)."""
    from challencap_blender.core.detect.detection import DetectOptions, detect_frames
    from challencap_blender.core.detect.video import iter_frames, probe

    info = probe(take / "video.mp4")
    images = [image for _, image in iter_frames(take / "video.mp4")]
    cpu = time.process_time()
    found = detect_frames(images, len(images), (info.width, info.height), settings=DetectOptions(input_max_side=side))
    return found, found.timings["detect"], time.process_time() - cpu


def scores(found, truth) -> dict[str, float]:
    """Errors of one take's detections against its truth.npz."""
    from challencap_blender.core.model.camera import project_points
    from challencap_blender.core.model.skeleton import JOINT_INDEX

    true_px = project_points(truth["joints3d_cam"], truth["K"])
    ok = found.confidence > CONFIDENT
    px = np.linalg.norm(found.keypoints - true_px, axis=-1)[ok]
    pelvis = JOINT_INDEX["pelvis"]
    world = found.world - found.world[:, pelvis : pelvis + 1]
    true_world = truth["joints3d_cam"] - truth["joints3d_cam"][:, pelvis : pelvis + 1]
    mm = 1000 * np.linalg.norm(world - true_world, axis=-1)[ok & np.isfinite(world).all(-1)]
    ious = []
    for t in range(len(truth["masks"])):
        if found.silhouettes is None or not found.silhouettes.valid[t]:
            continue
        mask = found.silhouettes.frame(t)
        true_mask = truth["masks"][t].astype(bool)
        ious.append((mask & true_mask).sum() / max((mask | true_mask).sum(), 1))
    return {"px": px, "mm": mm, "found": ok.mean(), "iou": np.array(ious)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--sides", default="0,1280,960,640", help="longer sides to shrink the frames to (0: none)")
    parser.add_argument("--size", default="1920x1080", help="the takes' video size, WxH")
    parser.add_argument("--clips", default="walk,kick,dance_a,cartwheel,punch,run,spin,jump,roll,dance_b")
    args = parser.parse_args()
    sides = [int(s) for s in args.sides.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        takes = film(Path(tmp), args.clips.split(","), args.size)
        for side in sides:
            parts, wall, cpu, frames = [], 0.0, 0.0, 0
            for take in takes:
                found, seconds, cpu_seconds = detect_take(take, side)
                with np.load(take / "truth.npz") as truth:
                    parts.append(scores(found, truth))
                wall, cpu, frames = wall + seconds, cpu + cpu_seconds, frames + len(found.keypoints)
            px = np.concatenate([p["px"] for p in parts])
            mm = np.concatenate([p["mm"] for p in parts])
            iou = np.concatenate([p["iou"] for p in parts])
            found_share = np.mean([p["found"] for p in parts])
            rows.append((side, frames, 1000 * wall / frames, 1000 * cpu / frames, np.median(px),
                         np.percentile(px, 90), found_share, np.median(mm), np.median(iou)))  # fmt: skip
    print(f"\n{len(takes)} synth takes at {args.size}; detection with segmentation, decoding excluded\n")
    print("| frames shrunk to (px) | frames | ms/frame | CPU ms/frame | 2D error median / p90 (px) | joints found "
          "| world joints median (mm) | mask IoU median |")  # fmt: skip
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for side, frames, ms, cpu_ms, med, p90, found_share, mm, iou in rows:
        print(f"| {side or 'as decoded'} | {frames} | {ms:.1f} | {cpu_ms:.1f} | {med:.2f} / {p90:.1f} "
              f"| {100 * found_share:.1f} % | {mm:.1f} | {iou:.3f} |")  # fmt: skip


if __name__ == "__main__":
    with recorded("detector_input"):
        main()
