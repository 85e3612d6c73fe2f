#!/usr/bin/env python
"""Speed as a user meets it: the CLI capture of a long clip against mediapipe's legacy pose (what
BlendArMocap runs: Full, video mode) on the same frames, in the same run, on this machine's cores.

    .venv/bin/python -m scripts.bench.speed [--frames 600,3600] [--variants-frames 600] [--no-variants]

Each clip is the demo clip looped forth and back (real 1080x1920 footage, a continuous motion).
The peer decodes every frame and runs mediapipe's stream on it, in a fresh process; its loop
is its detection time. Ours is ``python -m challencap_blender capture CLIP --out DIR --no-blender
--intrinsics (the demo's)`` with every other option at its default, in a fresh process: its
detection (the capture's own 'decode' + 'detect': the chunk processes' start included) and the
whole command's wall time (start-up, the person scan, detection, fit, HybridNet, the
optimization, silhouettes and every output but the Blender scene), and the peak resident
memory of its largest process. Ratios are ours / the peer's detection.

The variants table times the detection pass alone (core.detect.detection.detect_video, as
capture runs it: masks on) in one stream, in 2 and 4 chunk processes, each at its share of the
thread budget, and without the budget (each process on every core: what ran before); plus our
BlazePose stream alone on decoded frames, one stream against two batched in one process
(BlazePose.process_streams).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from scripts.bench.harness import ROOT, Results


def peer_seconds(video: Path) -> float:
    """mediapipe 0.10.21's legacy pose (Full, video mode, no masks) over every frame of
    ``video``, decode included: the loop's seconds (its import and model load left out)."""
    import cv2
    import mediapipe as mp  # the oracle, in the dev venv only

    pose = mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1, enable_segmentation=False)
    capture = cv2.VideoCapture(str(video))
    tick = time.perf_counter()
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        pose.process(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    return time.perf_counter() - tick


def capture_child(video: Path, out: Path, report: Path, extra: list[str]) -> None:
    """The CLI capture of ``video`` in this (fresh) process, as a user runs it; its stage
    timings, the outputs' seconds and its provenance's thread counts go to ``report`` (JSON)."""
    from challencap_blender.cli import main as cli
    from challencap_blender.core.pipeline import capture as pipeline
    from challencap_blender.core.pipeline import outputs
    from challencap_blender.core.pipeline.demo import demo_clip

    seen: dict = {}
    run, write = pipeline.capture, outputs.write_outputs

    def timed_capture(*args, **kwargs):
        result = run(*args, **kwargs)
        seen["timings"], seen["threads"] = dict(result.timings), result.provenance.get("threads")
        return result

    def timed_outputs(*args, **kwargs):
        tick = time.perf_counter()
        try:
            return write(*args, **kwargs)
        finally:
            seen["outputs"] = time.perf_counter() - tick

    pipeline.capture, outputs.write_outputs = timed_capture, timed_outputs
    K = demo_clip()[1].K
    argv = ["capture", str(video), "--out", str(out), "--quiet", "--no-blender",
            "--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", *extra]  # fmt: skip
    code = cli(argv)
    report.write_text(json.dumps(seen | {"exit": code}))


def _fresh(args: list[str]) -> tuple[float, float]:
    """``python -m scripts.bench.speed ARGS`` in a fresh process: (wall seconds, the peak RSS
    in MB of its largest process, its workers included)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    tick = time.perf_counter()
    subprocess.run([sys.executable, "-m", "scripts.bench.speed", *args], cwd=ROOT, check=True)
    wall = time.perf_counter() - tick
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # Linux: kB, the largest child so far
    return wall, (peak if peak > before else float("nan")) / 1024


def measure_clip(frames: int, folder: Path, extra: list[str]) -> dict:
    """The peer and our CLI capture of the demo looped to ``frames`` frames."""
    from challencap_blender.core.pipeline.demo import looped_demo_clip

    video = looped_demo_clip(folder / f"looped{frames}.mp4", frames)
    peer_file = folder / f"peer{frames}.json"
    _fresh(["--peer", str(video), str(peer_file)])
    peer = json.loads(peer_file.read_text())["seconds"]
    report = folder / f"ours{frames}.json"
    wall, peak = _fresh(["--capture", str(video), str(folder / f"out{frames}"), str(report), "--", *extra])
    ours = json.loads(report.read_text())
    if ours["exit"] != 0:
        raise SystemExit(f"capture of {frames} frames failed with exit code {ours['exit']}")
    t = ours["timings"]
    return {"frames": frames, "peer": peer, "detect": t.get("decode", 0.0) + t.get("detect", 0.0), "whole": wall,
            "peak_mb": peak, "timings": t, "outputs": ours["outputs"], "threads": ours["threads"]}  # fmt: skip


def detection_variants(frames: int, folder: Path) -> list[tuple[str, float, int]]:
    """(variant, seconds, processes) of the detection pass over the demo looped to ``frames``."""
    from challencap_blender.core.detect.detection import DetectOptions, detect_video
    from challencap_blender.core.pipeline.demo import looped_demo_clip
    from challencap_blender.core.util.threads import children_budget, scoped_budget, thread_budget

    video = looped_demo_clip(folder / f"variants{frames}.mp4", frames)
    cores = thread_budget()
    rows = []
    for label, workers, budget in (
        (f"one stream, {cores} threads", 1, True),
        (f"2 chunk processes, {max(1, cores // 2)} thread(s) each", 2, True),
        (f"4 chunk processes, {max(1, cores // 4)} thread(s) each", 4, True),
        (f"2 chunk processes, {cores} threads each (no budget: before)", 2, False),
    ):
        tick = time.perf_counter()
        if budget:
            detect_video(video, range(frames), DetectOptions(workers=workers))
        else:  # each worker on every core, as NETWORK_THREADS had it
            import challencap_blender.core.detect.detection as detection

            share = detection.share
            detection.share = lambda n, cores=None: thread_budget()
            try:
                with children_budget(cores), scoped_budget(cores):
                    detect_video(video, range(frames), DetectOptions(workers=workers))
            finally:
                detection.share = share
        rows.append((label, time.perf_counter() - tick, workers))
    return rows


def batched_streams(count: int = 120) -> list[tuple[str, float]]:
    """Our BlazePose stream alone (Full, masks on) on ``count`` decoded demo frames: ms a frame in
    one stream and in two streams stepped together in one process (process_streams)."""
    from challencap_blender.core.detect.video import iter_frames
    from challencap_blender.core.pipeline.demo import demo_clip
    from scripts.bench.detection_runtime import ours_ms

    frames = [f for _, (_, f) in zip(range(count), iter_frames(demo_clip()[0]), strict=False)]
    return [(f"{k} stream{'s' if k > 1 else ''} in one process", ours_ms(frames, "full", k, "cpu")) for k in (1, 2)]


def _report(args, clips: list[dict], variants, batched) -> None:
    results = Results("speed", args)
    table = results.table(
        "CLI capture of the looped demo clip (1080x1920) against mediapipe's legacy pose on the same frames",
        ["frames", "peer detection s", "our detection s", "detection / peer", "whole capture s",
         "whole / peer", "peak RSS MB"],
        {"peer detection s": ".1f", "our detection s": ".1f", "detection / peer": ".2f", "whole capture s": ".1f",
         "whole / peer": ".2f", "peak RSS MB": ".0f"},
    )  # fmt: skip
    for c in clips:
        table.add(c["frames"], c["peer"], c["detect"], c["detect"] / c["peer"], c["whole"], c["whole"] / c["peer"],
                  c["peak_mb"])  # fmt: skip
    table.print()
    for c in clips:
        t = c["timings"]
        parts = {k: t[k] for k in ("template", "people", "fit", "hybrid", "shape", "refine", "silhouettes") if k in t}
        rest = ", ".join(f"{k} {v:.1f}" for k, v in parts.items())
        results.note(f"{c['frames']} frames, seconds: {rest}, outputs (overlay, sheet, motion.npz) {c['outputs']:.1f}; "
                     f"threads {c['threads']}")  # fmt: skip
    if variants:
        v = results.table(
            f"The detection pass alone ({args.variants_frames} frames, masks on), on {os.cpu_count()} cores",
            ["variant", "seconds", "frames/s"],
            {"seconds": ".1f", "frames/s": ".1f"},
        )
        for label, seconds, _ in variants:
            v.add(label, seconds, args.variants_frames / seconds)
        v.print()
    if batched:
        b = results.table(
            "Our BlazePose stream alone on decoded frames (Full, masks on, this process's threads)",
            ["streams", "ms/frame"],
            {"ms/frame": ".1f"},
        )
        for label, ms in batched:
            b.add(label, ms)
        b.print()
    results.write()


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--peer":
        Path(sys.argv[3]).write_text(json.dumps({"seconds": peer_seconds(Path(sys.argv[2]))}))
        return
    if len(sys.argv) > 1 and sys.argv[1] == "--capture":
        capture_child(Path(sys.argv[2]), Path(sys.argv[3]), Path(sys.argv[4]), sys.argv[6:])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default="600,3600", help="clip lengths (frames), comma-separated")
    parser.add_argument("--variants-frames", type=int, default=600, help="frames of the detection variants table")
    parser.add_argument("--no-variants", action="store_true", help="the CLI table alone")
    parser.add_argument("--capture-args", default="", help="further capture flags, e.g. '--detect-workers 1'")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        clips = [measure_clip(int(n), folder, args.capture_args.split()) for n in args.frames.split(",")]
        variants = None if args.no_variants else detection_variants(args.variants_frames, folder)
        batched = None if args.no_variants else batched_streams()
    _report(args, clips, variants, batched)


if __name__ == "__main__":
    main()
