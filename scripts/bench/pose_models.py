#!/usr/bin/env python
"""The three BlazePose landmark models (``--pose-model lite|full|heavy``) through ``capture`` as
a user runs it, on ``synth`` takes: 2D error of the capture's keypoints against the projected
true joints (median and p90, px), the wrong-keypoint rate (> 0.2 torso lengths off), mirrored
frames left after the label-flip fix, and the whole capture's MPJPE and PA-MPJPE (mm). What each
model costs is scripts/bench/detection_runtime.py's (timed alone, side by side).

    .venv/bin/python -m scripts.bench.pose_models [--clips walk,run,...] [--models lite,full,heavy]
        [--out out/pose_models]

Default takes: the training clips (training/dataset.py TRAIN_CLIPS), where the default model is
chosen; ``--clips held-out`` scores the four held-out acrobatic clips as a check.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from challencap_blender.cli import main as cli
from challencap_blender.core.io.motion import Motion
from challencap_blender.core.io.truth import load_truth
from challencap_blender.core.model.skeleton import JOINT_INDEX, LEFT_RIGHT_SWAP
from challencap_blender.training.dataset import HELD_OUT_CLIPS, TRAIN_CLIPS
from scripts.bench.harness import Results, add_out, film
from scripts.bench.score_capture import score, stage_motions

WRONG = 0.2  # torso lengths: a keypoint this far from the true joint is wrong


def keypoint_errors(motion: Motion, truth: np.ndarray) -> dict[str, float]:
    """2D error (px), wrong-keypoint rate (%) and mirrored frames (%) of the capture's keypoints
    (T, 15, 2) against the true joints (T, 15, 3) projected with the capture's K."""
    uvw = truth @ np.asarray(motion.K).T
    true_px = uvw[..., :2] / uvw[..., 2:]
    kp = np.asarray(motion.keypoints2d)
    seen = np.asarray(motion.keypoints_conf) > 0.3
    err = np.linalg.norm(kp - true_px, axis=-1)
    torso = np.linalg.norm(true_px[:, JOINT_INDEX["neck"]] - true_px[:, JOINT_INDEX["pelvis"]], axis=-1)
    wrong = err > WRONG * torso[:, None]
    mirrored_err = np.linalg.norm(kp[:, LEFT_RIGHT_SWAP] - true_px, axis=-1)
    frames = seen.sum(1) >= 6
    given = np.array([np.median(e[s]) if s.sum() else np.nan for e, s in zip(err, seen, strict=True)])
    swapped = np.array([np.median(e[s]) if s.sum() else np.nan for e, s in zip(mirrored_err, seen, strict=True)])
    mirrored = frames & (given > 0.15 * torso) & (swapped < 0.5 * given)
    return {
        "2D median": float(np.median(err[seen])),
        "2D p90": float(np.percentile(err[seen], 90)),
        "wrong": 100.0 * float(wrong[seen].mean()),
        "mirrored": 100.0 * float(mirrored[frames].mean()) if frames.any() else float("nan"),
    }


def capture_take(take: Path, model: str, out: Path) -> Motion:
    """``capture`` on a synth take as its README says, with ``--pose-model``."""
    intrinsics = (take / "intrinsics.txt").read_text().split()
    argv = ["capture", str(take / "video.mp4"), "--intrinsics", *intrinsics, "--pose-model", model]
    code = cli(argv + ["--out", str(out), "--no-blender", "--quiet"])
    if code != 0:
        raise SystemExit(f"capture of {take} with {model} failed ({code})")
    return Motion.load(out / "motion.npz")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", default="train", help="'train', 'held-out' or a comma list of DeepMimic clips")
    parser.add_argument("--models", default="lite,full,heavy")
    add_out(parser, Path("out/pose_models"))
    args = parser.parse_args()
    clips = {"train": list(TRAIN_CLIPS), "held-out": list(HELD_OUT_CLIPS)}.get(args.clips) or args.clips.split(",")
    models = args.models.split(",")
    takes = film(args.out / "takes", clips)
    suffix = "" if args.clips == "train" else "_" + args.clips.replace(",", "_")
    results = Results(f"pose_models{suffix}", args, module="pose_models")
    per_take = results.table(
        f"Each take ({args.clips} clips), each model",
        ["take", "model", "2D median (px)", "2D p90 (px)", "wrong (%)", "mirrored (%)", "MPJPE (mm)", "PA (mm)"],
    )
    sums: dict[str, list[dict]] = {m: [] for m in models}
    for take in takes:
        truth = load_truth(take / "truth.npz")["joints3d_cam"]
        for model in models:
            motion = capture_take(take, model, args.out / "captures" / model / take.name)
            frames = np.asarray(motion.frame_indices)
            final = list(stage_motions(motion).values())[-1]
            row = keypoint_errors(motion, truth[frames]) | score(final, truth[frames])
            sums[model].append(row)
            per_take.add(take.name, model, row["2D median"], row["2D p90"], row["wrong"], row["mirrored"],
                         row["MPJPE"], row["PA-MPJPE"])  # fmt: skip
    per_take.print()
    overall = results.table(
        f"BlazePose models on {len(takes)} synth takes ({args.clips} clips): mean over takes",
        ["model", "2D median (px)", "2D p90 (px)", "wrong (%)", "mirrored (%)", "MPJPE (mm)", "PA (mm)"],
    )
    for model, rows in sums.items():
        mean = {k: float(np.nanmean([r[k] for r in rows])) for k in rows[0]}
        overall.add(model, mean["2D median"], mean["2D p90"], mean["wrong"], mean["mirrored"], mean["MPJPE"],
                    mean["PA-MPJPE"])  # fmt: skip
    overall.print()
    results.write()


if __name__ == "__main__":
    main()
