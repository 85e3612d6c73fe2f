#!/usr/bin/env python
"""What detection costs, side by side in one run on the same frames: mediapipe 0.10.21's
legacy pose stream (Full, video mode, masks on: what capture ran before our runtime), our
BlazePose stream (each model), our batched streams (K chunks of the clip stepped together,
their crops through the landmark network in one batch), and capture's whole detection pass
(core.detect.detection.detect_keypoints: tracker, masks, subject choice).

    .venv/bin/python -m scripts.bench.detection_runtime [--frames 96] [--device cpu|cuda]

Frames are decoded first (decoding is not timed); ms per frame, on this machine's cores
(torch's default thread count). mediapipe's row is skipped where it is not installed.
"""

from __future__ import annotations

import argparse
import importlib.util
import time

import torch

from challencap_blender.core.detect.blazepose.solution import BlazePose, PoseSettings
from challencap_blender.core.detect.detection import DetectOptions, detect_frames
from challencap_blender.core.detect.video import iter_frames
from challencap_blender.core.pipeline.demo import demo_clip
from scripts.bench.harness import Results


def mediapipe_ms(frames) -> float:
    import mediapipe as mp  # the oracle, in the dev venv only

    pose = mp.solutions.pose.Pose(model_complexity=1, enable_segmentation=True)
    tick = time.perf_counter()
    for frame in frames:
        pose.process(frame)
    return 1000 * (time.perf_counter() - tick) / len(frames)


def ours_ms(frames, model: str, streams: int, device: str) -> float:
    """BlazePose in video mode on ``streams`` consecutive chunks of the frames, stepped together."""
    pose = BlazePose(PoseSettings(model=model, mask_max_side=512), streams=streams, device=device)
    n = len(frames) // streams
    chunks = [frames[i * n : (i + 1) * n] for i in range(streams)]
    pose.process_batch([c[0] for c in chunks])  # networks loaded, first detections made
    tick = time.perf_counter()
    for step in range(1, n):
        pose.process_batch([c[step] for c in chunks])
    return 1000 * (time.perf_counter() - tick) / ((n - 1) * streams)


def capture_pass_ms(frames, model: str) -> float:
    h, w = frames[0].shape[:2]
    tick = time.perf_counter()
    detect_frames(iter(frames), len(frames), (w, h), settings=DetectOptions(pose_model=model))
    return 1000 * (time.perf_counter() - tick) / len(frames)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=96)
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    args = parser.parse_args()
    video, _ = demo_clip()
    frames = [f for _, f in iter_frames(video, range(args.frames))]
    h, w = frames[0].shape[:2]
    results = Results("detection_runtime" + ("_cuda" if args.device == "cuda" else ""), args)
    table = results.table(
        f"Pose detection on the demo clip ({w}x{h}, {len(frames)} frames), {torch.get_num_threads()} torch threads, "
        f"{args.device}: ms per frame, masks on",
        ["runtime", "model", "streams", "ms/frame", "vs mediapipe"],
    )
    base = mediapipe_ms(frames) if importlib.util.find_spec("mediapipe") and args.device == "cpu" else None
    if base is not None:
        table.add("mediapipe 0.10.21 stream (before)", "full", 1, base, "1.00x")
    rows = [("ours, stream", m, 1) for m in ("lite", "full", "heavy")]
    rows += [("ours, batched", "full", k) for k in (2, 4)] + [("ours, batched", "heavy", 4)]
    for name, model, k in rows:
        ms = ours_ms(frames, model, k, args.device)
        table.add(name, model, k, ms, f"{ms / base:.2f}x" if base else "-")
    if args.device == "cpu":
        for model in ("full", "heavy"):
            ms = capture_pass_ms(frames, model)
            table.add("capture's detection pass", model, 1, ms, f"{ms / base:.2f}x" if base else "-")
    if base is not None:  # again at the end: the machine's drift over the run
        table.add("mediapipe 0.10.21 stream (again)", "full", 1, mediapipe_ms(frames), "-")
    table.print()
    results.write()


if __name__ == "__main__":
    main()
