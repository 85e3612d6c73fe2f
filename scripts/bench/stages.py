#!/usr/bin/env python
"""Time of every capture stage on the demo clip, the whole capture in frames/s, and its ratio to
detection alone; plus the robust optimization on 1,000 frames.

    .venv/bin/python -m scripts.bench.stages [--frames A:B] [--repeats N]

decode and detect are timed inside one streaming pass (mediapipe, model_complexity=1, with
segmentation masks as capture runs it), and once more without segmentation (keypoints only:
what a keypoint-only tool such as BlendArMocap pays). fit, hybrid (HybridNet's 16-pass symmetry
ensemble, shipped weights) and refine (robust optimization with silhouettes) are timed on the
detections, best of N repeats (all deterministic). The 1,000-frame row refines the demo's
detections and masks repeated to 1,000 frames. The hand landmarker of --hands is timed in a
second detection pass, against the whole capture without it. Last, the cancel latency of every long stage:
seconds from the cancel flag, raised halfway through the stage, to the stage stopping."""

from __future__ import annotations

import argparse
import tempfile
import threading
import time

import numpy as np

from challencap_blender.core.detect.contacts import contact_probabilities, torso_lengths_px
from challencap_blender.core.detect.detection import DetectOptions, detect_keypoints
from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.fit.monocular import fit_monocular
from challencap_blender.core.model.landmarks import keypoint_offsets, posed_landmarks, regressor_for
from challencap_blender.core.optimize.ground import flatten_feet
from challencap_blender.core.optimize.refine import refine_motion
from challencap_blender.core.pipeline.capture import capture
from challencap_blender.core.pipeline.demo import demo_clip
from challencap_blender.core.pipeline.options import CaptureOptions
from challencap_blender.core.pipeline.outputs import write_outputs
from challencap_blender.core.pipeline.refine_again import refine_again
from challencap_blender.core.pipeline.stages import ground_plane, run_hybridnet
from challencap_blender.core.util.progress import CancelledError, stage_progress
from challencap_blender.rigging.rig import rig_scan
from challencap_blender.rigging.scan import normalize_scan
from scripts.bench.harness import Results, add_frames


def best_of(repeats: int, fn) -> float:
    best = float("inf")
    for _ in range(repeats):
        tick = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - tick)
    return best


def cancel_latency(run, stage: str) -> float:
    """Seconds from the cancel flag (raised halfway through ``stage``, as a user pressing Esc)
    to the stage raising CancelledError; ``run(progress, cancel)`` runs the work."""
    flag = threading.Event()
    raised_at = {}

    def progress(name: str, done: int, total: int) -> None:
        if name == stage and not flag.is_set() and done >= total / 2:
            raised_at["t"] = time.perf_counter()
            flag.set()

    try:
        run(progress, flag.is_set)
    except CancelledError:
        return time.perf_counter() - raised_at["t"]
    raise RuntimeError(f"{stage} finished without honouring the cancel")


STAGE_LABELS = {
    "people": "the people of the first second (--person's scan; once per clip)",
    "decode": "decode",
    "detect": "detect (keypoints + masks, as capture runs it)",
    "detect (keypoints only)": "detect (keypoints only)",
    "confidence": "calibrated confidence (core/detect/confidence.py)",
    "fit": "fit",
    "hands_feet": "wrists and ankles from the hand and foot landmarks (twice)",
    "hybrid": "HybridNet (16-pass ensemble)",
    "refine": "robust optimization (with silhouettes, world joints and contacts)",
    "feet": "contacts, ground plane, flat feet, landmarks3d_cam",
    "overlay": "overlay",
    "hands": "--hands: the hand landmarker on both hands (off by default)",
}
#: the stages of a whole capture (the others are alternatives or outputs)
WHOLE = ("people", "decode", "detect", "confidence", "fit", "hands_feet", "hybrid", "refine", "feet")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_frames(parser, None, "frame range of the demo clip (default: all 100)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    video, camera = demo_clip()
    result = capture(video, CaptureOptions.from_dict({"frames": args.frames}), calibrated_camera=camera)
    t = dict(result.timings)
    plain = detect_keypoints(video, result.frames, settings=DetectOptions(segmentation=False))
    t["detect (keypoints only)"] = plain.timings["detect"]
    t["hands"] = detect_keypoints(video, result.frames, settings=DetectOptions(hands=True)).timings["hands"]
    t |= _solving_stages(result, camera, args.repeats)
    with tempfile.TemporaryDirectory() as tmp:
        tick = time.perf_counter()
        write_outputs(result, tmp)
        t["overlay"] = time.perf_counter() - tick
        # Refine Again: the optimization alone from the folder's saved detections, then its files
        tick = time.perf_counter()
        again = refine_again(tmp, {"smoothness": 0.7})
        refine_only = {"solve": time.perf_counter() - tick}
        write_outputs(again, tmp)
        refine_only["with outputs"] = time.perf_counter() - tick
    long = _long_take(result, camera)
    latency = _cancel_latencies(video, camera, args.frames, result.template, long)
    _report(args, result, t, refine_only, long, latency)


def _observations(result, camera):
    """The capture's observations as its optimization took them (undistorted keypoints and masks)."""
    motion = result.motion
    kp = camera.undistort_pixels(motion.keypoints2d)
    sil = result.silhouettes.undistort(camera.K, camera.dist) if camera.has_distortion else result.silhouettes
    return kp, motion.keypoints_conf, sil


def _solving_stages(result, camera, repeats: int) -> dict[str, float]:
    """fit, hybrid, refine and the feet's steps on the capture's detections: best of ``repeats``."""
    motion, template = result.motion, result.template
    kp, conf, sil = _observations(result, camera)
    quats_hybrid, root_init = motion.extras["quats_hybrid"], motion.extras["root_t_init"]
    offsets = keypoint_offsets(template)
    t = {
        "fit": best_of(
            repeats,
            lambda: fit_monocular(template.skeleton, camera.K, Observations(kp, conf), keypoint_offsets=offsets),
        ),
        "hybrid": best_of(repeats, lambda: run_hybridnet(motion.extras["quats_init"], Observations(kp, conf))),
    }
    contacts = motion.extras["contacts"]
    ground = ground_plane(template, quats_hybrid, root_init, contacts)
    seen = Observations(kp, conf, silhouettes=sil, world=result.world_landmarks, contacts=contacts)
    t["refine"] = best_of(
        repeats, lambda: refine_motion(template, camera.K, quats_hybrid, root_init, seen, ground=ground)
    )

    def feet():
        lm = np.concatenate([motion.extras["landmarks2d"], motion.extras["landmarks_visibility"][..., None]], -1)
        c = contact_probabilities(
            lm, motion.extras["landmarks_world"], torso_lengths_px(motion.keypoints2d), motion.fps
        )
        g = ground_plane(template, motion.quats, motion.root_t, c)
        flatten_feet(template.skeleton, motion.quats, motion.root_t, c, g)
        posed_landmarks(template, motion.quats, motion.root_t, regressor_for(template))

    t["feet"] = best_of(repeats, feet)
    return t


def _long_take(result, camera) -> dict:
    """The robust optimization of 1,000 frames: the demo's detections and masks, repeated
    (there and back, so it stays smooth), with and without silhouettes."""
    motion, template = result.motion, result.template
    kp, conf, sil = _observations(result, camera)
    T = len(motion)
    idx = np.resize(np.concatenate([np.arange(T), np.arange(T)[::-1]]), 1000)
    args = (camera.K, motion.extras["quats_hybrid"][idx], motion.extras["root_t_init"][idx])
    seen = Observations(kp[idx], conf[idx], silhouettes=sil.subset(idx))
    return {
        "args": args,
        "observations": seen,
        "with silhouettes": best_of(1, lambda: refine_motion(template, *args, seen)),
        "without": best_of(1, lambda: refine_motion(template.skeleton, *args, Observations(kp[idx], conf[idx]))),
    }


def _cancel_latencies(video, camera, frames, template, long: dict) -> dict[str, float]:
    """Seconds from Esc (the flag raised halfway through a stage) to the stage stopping."""
    latency = {}
    for stage in ("detect", "fit", "hybrid", "refine"):
        latency[stage] = cancel_latency(
            lambda progress, cancel: capture(
                video, CaptureOptions.from_dict({"frames": frames}), progress, cancel, camera, template
            ),
            stage,
        )
    latency["refine, 1,000 frames"] = cancel_latency(
        lambda progress, cancel: refine_motion(
            template, *long["args"], long["observations"], progress=stage_progress(progress, "refine", cancel)
        ),
        "refine",
    )
    scan = normalize_scan(template.vertices, template.faces, units="m", up="y")
    latency["rigging a scan (body fit)"] = cancel_latency(
        lambda progress, cancel: rig_scan(scan, progress=progress, cancel=cancel), "fit body"
    )
    return latency


def _report(args, result, t: dict, refine_only: dict, long: dict, latency: dict) -> None:
    """The tables, printed and kept in results/stages.json."""
    T = len(result.motion)
    results = Results("stages", args)
    stages = results.table(
        f"demo clip: {result.video.path.name}, {T} frames {result.video.width}x{result.video.height}",
        ["stage", "ms/frame", "frames/s"],
        {"ms/frame": ".1f", "frames/s": ".1f"},
    )
    for stage, label in STAGE_LABELS.items():
        stages.add(label, 1000 * t[stage] / T, T / t[stage])
    whole = sum(t[s] for s in WHOLE)
    stages.add("**whole capture** (" + " + ".join(WHOLE) + ")", 1000 * whole / T, T / whole)
    stages.print()
    alone, alone_plain = t["decode"] + t["detect"], t["decode"] + t["detect (keypoints only)"]
    results.note(
        f"--hands adds {100 * t['hands'] / whole:.0f} % to the whole capture ({1000 * t['hands'] / T:.1f} ms/frame)"
    )
    results.note(
        f"Refine Again (capture --refine-only; no detection, no HybridNet): {refine_only['solve']:.2f} s for the "
        f"optimization from the saved detections, {refine_only['with outputs']:.2f} s with motion.npz, overlay and "
        f"sheet (a whole capture of the clip: {whole:.1f} s)"
    )
    results.note(
        f"whole capture / detection alone: {whole / alone:.2f}x (detection with masks, decode included); "
        f"{whole / alone_plain:.2f}x against keypoint-only detection"
    )
    results.note(
        f"robust optimization of 1,000 frames: {long['with silhouettes']:.1f} s with silhouettes, "
        f"{long['without']:.1f} s without"
    )
    cancel = results.table(
        "Cancel latency", ["cancelled during", "seconds from Esc to stop"], {"seconds from Esc to stop": ".3f"}
    )
    for stage, seconds in latency.items():
        cancel.add(stage, seconds)
    cancel.print()
    results.note(
        f"(template load, once per run: {t['template']:.2f} s; fit, hybrid and refine: best of {args.repeats}; "
        f"hybrid includes loading the weights)"
    )
    results.write()


if __name__ == "__main__":
    main()
