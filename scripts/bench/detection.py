#!/usr/bin/env python
"""The detection pass in one stream against overlapping chunks in several processes.

    .venv/bin/python -m scripts.bench.detection [--frames 600] [--workers 2] [--clips walk,kick,...]

Two clips, each detected twice (``detect_video`` with workers=1, then with ``--workers``):
- **demo, looped**: the demo clip (real footage) played forth and back to ``--frames`` frames;
  the time of each pass and how far the chunked pass's keypoints are from the single stream's;
- **synthetic, with truth**: DeepMimic clips filmed by ``synth`` (other bodies, clothes, light
  and cameras; none of them the demo) one after the other; each pass's 2D error against the
  projected true joints, so a difference between the passes can be judged against the
  detector's own error.
Then the whole capture of the looped demo clip (every stage, as ``capture`` runs it with
``--workers`` detection processes; no outputs written) against the one-stream detection pass.
Prints markdown tables. Each pass is timed from the call to its return (the processes' start
and mediapipe's model loading included), with the CPU seconds of every process over it: the
whole capture's CPU seconds over the cores is the least time it could take with every core
busy throughout, its floor.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from scripts.bench.harness import add_frames, film, recorded

ROOT = Path(__file__).resolve().parents[2]

#: the confidence above which a keypoint counts in the comparisons
CONFIDENT = 0.5


def synthetic_clips(folder: Path, clips: list[str]) -> tuple[Path, np.ndarray]:
    """``synth`` films of ``clips`` (seed = their order) joined into one .mp4, and the true
    joints' pixels (T, 15, 2) of every frame."""
    import cv2

    from challencap_blender.core.detect.video import iter_frames, probe
    from challencap_blender.core.model.camera import project_points

    truth, writer, out = [], None, folder / "synthetic.mp4"
    for take in film(folder, clips):
        with np.load(take / "truth.npz") as d:
            truth.append(project_points(d["joints3d_cam"], d["K"]))
        info = probe(take / "video.mp4")
        if writer is None:
            writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), info.fps, (info.width, info.height))
        for _, image in iter_frames(take / "video.mp4", rgb=False):
            writer.write(image)
    writer.release()
    return out, np.concatenate(truth)


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished children so far."""
    import resource

    mine, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return mine.ru_utime + mine.ru_stime + kids.ru_utime + kids.ru_stime


def timed_pass(video: Path, workers: int):
    """(detections, wall seconds, CPU seconds of every process) of one detection pass."""
    from challencap_blender.core.detect.detection import DetectOptions, detect_video
    from challencap_blender.core.detect.video import probe

    frames = range(probe(video).frame_count)
    tick, cpu = time.perf_counter(), cpu_seconds()
    found = detect_video(video, frames, DetectOptions(workers=workers))
    return found, time.perf_counter() - tick, cpu_seconds() - cpu


def px_gap(a, b) -> np.ndarray:
    """Distances (px) between two passes' keypoints where both are confident."""
    ok = (a.confidence > CONFIDENT) & (b.confidence > CONFIDENT)
    return np.linalg.norm(a.keypoints - b.keypoints, axis=-1)[ok]


def truth_error(found, truth: np.ndarray) -> float:
    """Median 2D error (px) of a pass's confident keypoints against the true joints."""
    n = min(len(found.keypoints), len(truth))
    ok = found.confidence[:n] > CONFIDENT
    return float(np.median(np.linalg.norm(found.keypoints[:n] - truth[:n], axis=-1)[ok]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    add_frames(parser, 600, "frames of the looped demo clip")
    parser.add_argument("--workers", type=int, default=2, help="processes of the chunked pass")
    parser.add_argument("--clips", default="walk,kick,dance_a,cartwheel,punch,run,spin,jump,roll,dance_b")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        from challencap_blender.core.pipeline.capture import capture
        from challencap_blender.core.pipeline.demo import demo_clip, looped_demo_clip

        demo = looped_demo_clip(tmp / "demo.mp4", args.frames)
        synthetic, truth = synthetic_clips(tmp, args.clips.split(","))
        for name, video, true_px in (("demo, looped", demo, None), ("synthetic", synthetic, truth)):
            one, t_one, cpu_one = timed_pass(video, 1)
            many, t_many, cpu_many = timed_pass(video, args.workers)
            gap = px_gap(one, many)
            rows.append(
                (name, len(one.keypoints), int(many.timings.get("chunks", 1)), t_one, t_many, cpu_one, cpu_many,
                 np.median(gap), np.percentile(gap, 95),
                 *((truth_error(one, true_px), truth_error(many, true_px)) if true_px is not None else ("", ""))),
            )  # fmt: skip
        from challencap_blender.core.model.body import anny_template
        from challencap_blender.core.pipeline.options import CaptureOptions

        body = anny_template()
        tick, cpu = time.perf_counter(), cpu_seconds()
        whole = capture(demo, CaptureOptions.from_dict({"detect_workers": args.workers}),
                        calibrated_camera=demo_clip()[1], template=body)  # fmt: skip
        t_whole, cpu_whole = time.perf_counter() - tick, cpu_seconds() - cpu
    print(f"\nworkers = {args.workers}; time from the call to its return, model loading included\n")
    print("| clip | frames | chunks | one stream (s) | chunked (s) | ratio | CPU s, one stream / chunked "
          "| chunked - one stream, median / p95 (px) | 2D error vs truth, one stream / chunked (px) |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, T, chunks, t1, tn, c1, cn, med, p95, e1, en in rows:
        err = f"{e1:.1f} / {en:.1f}" if e1 != "" else "-"
        print(f"| {name} | {T} | {chunks} | {t1:.1f} | {tn:.1f} | {tn / t1:.2f} | {c1:.1f} / {cn:.1f} "
              f"| {med:.2f} / {p95:.1f} | {err} |")  # fmt: skip
    t_one = rows[0][3]
    stages = ", ".join(f"{k} {v:.1f}" for k, v in whole.timings.items() if v >= 0.05 and k not in ("chunks",))
    cores = len(os.sched_getaffinity(0))
    floor = cpu_whole / cores  # every core busy from the call to its return
    print(f"\n| whole capture, demo looped, {args.workers} detection processes (s) | one stream's detection (s) "
          f"| ratio | CPU s | CPU s / {cores} cores, as a ratio (the floor) |")  # fmt: skip
    print("|---:|---:|---:|---:|---:|")
    print(f"| {t_whole:.1f} | {t_one:.1f} | {t_whole / t_one:.2f} | {cpu_whole:.1f} | {floor / t_one:.2f} |")
    print(f"\nwhole capture's stages (s): {stages}")


if __name__ == "__main__":
    with recorded("detection"):
        main()
