#!/usr/bin/env python
"""Our BlazePose runtime against mediapipe 0.10.21's legacy ``solutions.pose`` (Full, video mode,
segmentation on), frame by frame, on the demo clip, on synth takes (training and held-out
acrobatic clips) and on the two-performer clip; then the whole demo capture against the one
the last mediapipe-based commit writes.

    .venv/bin/python -m scripts.bench.blazepose_parity [--frames 100] [--baseline-commit 46564b2]
        [--out out/blazepose_parity]

Per clip: landmarks (33, px: median and p99 of the distance), world landmarks (mm, median),
visibility (median |difference|), the subject's mask at the size capture stores it (IoU, the
lowest frame), and frames where only one of the two found a person. mediapipe is the test
oracle only (the dev venv has it). The capture comparison runs ``capture --demo`` at the
baseline commit (a git worktree, mediapipe's runtime) and at this one, and, as the floor of how
much the capture moves when its input moves by the least amount, the baseline again with one
pixel raised by one grey level in every frame its detection pass sees.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from challencap_blender.core.detect.blazepose.solution import BlazePose, PoseSettings
from challencap_blender.core.detect.silhouette import downsample_mask
from challencap_blender.core.detect.video import iter_frames
from challencap_blender.core.pipeline.demo import demo_clip
from challencap_blender.training.dataset import HELD_OUT_CLIPS, TRAIN_CLIPS
from scripts.bench.harness import ROOT, Results, add_out

PERTURBED = """import sys, numpy as np
import challencap_blender.core.detect.video as video, challencap_blender.core.detect.detection as det
plain = video.iter_frames
def nudged(*a, **k):
    for i, f in plain(*a, **k):
        f = f.copy(); f[700, 420] = np.minimum(f[700, 420].astype(int) + 1, 255).astype(f.dtype); yield i, f
video.iter_frames = det.iter_frames = nudged
from challencap_blender.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _nudge(frame: np.ndarray, at: np.ndarray | None) -> np.ndarray:
    """The frame with one pixel raised by one grey level: at ``at`` (x, y) px, the person's last
    landmarks' centre, so the landmark model sees it (else the frame's centre)."""
    out = frame.copy()
    h, w = frame.shape[:2]
    x, y = (np.clip(at, 0, [w - 1, h - 1]) if at is not None else np.array([w / 2, h / 2])).astype(int)
    out[y, x] = np.minimum(out[y, x].astype(int) + 1, 255).astype(out.dtype)
    return out


def _pose_of(result, w: int, h: int):
    """(landmarks px (33, 2), world (33, 3), visibility (33,), stored mask) of either runtime's
    result, or None."""
    if result is None or getattr(result, "pose_landmarks", 1) is None:
        return None
    if hasattr(result, "pose_landmarks"):
        lm, world = result.pose_landmarks.landmark, result.pose_world_landmarks.landmark
        px = np.array([[p.x * w, p.y * h] for p in lm])
        return (
            px,
            np.array([[p.x, p.y, p.z] for p in world]),
            np.array([p.visibility for p in lm]),
            downsample_mask(result.segmentation_mask),
        )
    return (
        result.landmarks[:, :2] * [w, h],
        result.world,
        result.visibility,
        downsample_mask(result.mask, image_size=(w, h)),
    )


def _gap(pairs: list) -> dict[str, float]:
    """Landmark, world, visibility and mask differences over (a, b) pose pairs (None: nobody)."""
    px, world, vis, iou, only_one = [], [], [], [], 0
    for a, b in pairs:
        if (a is None) != (b is None):
            only_one += 1
        if a is None or b is None:
            continue
        px.append(np.linalg.norm(a[0] - b[0], axis=1))
        world.append(np.linalg.norm(a[1] - b[1], axis=1))
        vis.append(np.abs(a[2] - b[2]))
        iou.append((a[3] & b[3]).sum() / max((a[3] | b[3]).sum(), 1))
    px, world, vis = (np.concatenate(x) if x else np.full(1, np.nan) for x in (px, world, vis))
    return {
        "px median": float(np.median(px)),
        "px p99": float(np.percentile(px, 99)),
        "world mm": 1000 * float(np.median(world)),
        "visibility": float(np.median(vis)),
        "mask IoU min": float(min(iou)) if iou else float("nan"),
        "only one": only_one,
    }


def compare_clip(video: Path, frames: int) -> tuple[int, dict, dict]:
    """(frames, ours against mediapipe, mediapipe on nudged frames against mediapipe) on the
    first ``frames`` frames of a video: the second is the floor, how far mediapipe moves from
    itself when one pixel of its input moves by one grey level."""
    import mediapipe as mp  # the oracle, in the dev venv only

    ours = BlazePose(PoseSettings(mask_max_side=512))
    theirs, nudged = (mp.solutions.pose.Pose(model_complexity=1, enable_segmentation=True) for _ in range(2))
    ours_pairs, floor_pairs, n, centre = [], [], 0, None
    for _, frame in iter_frames(video, range(frames)):
        h, w = frame.shape[:2]
        reference = _pose_of(theirs.process(frame), w, h)
        ours_pairs.append((_pose_of(ours.process(frame), w, h), reference))
        floor_pairs.append((_pose_of(nudged.process(_nudge(frame, centre)), w, h), reference))
        centre = reference[0].mean(0) if reference is not None else centre
        n += 1
    return n, _gap(ours_pairs), _gap(floor_pairs)


def takes(folder: Path, clips: list[str]) -> list[Path]:
    """synth takes of ``clips`` (seed = position), rendered once and reused."""
    out = []
    for seed, clip in enumerate(clips):
        take = folder / clip
        if not (take / "video.mp4").is_file():
            command = [sys.executable, "-m", "challencap_blender", "synth", "--clip", clip, "--out", str(take)]
            subprocess.run(command + ["--seed", str(seed), "--quiet"], check=True, capture_output=True)
        out.append(take / "video.mp4")
    return out


def two_performer_clip(folder: Path) -> Path:
    sys.path.insert(0, str(ROOT / "tests"))
    from support.two_people import two_people_clip

    from challencap_blender.core.model.body import anny_template

    path = folder / "two_people.mp4"
    if not path.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        two_people_clip(anny_template(), path, frames=60, cross=True)
    return path


def demo_capture(out: Path, commit: str | None, nudged: bool = False) -> Path:
    """``capture --demo --no-blender`` at ``commit`` (a worktree; None: this tree) -> motion.npz."""
    out = out.resolve()  # the capture runs in a scratch folder
    argv = ["capture", "--demo", "--no-blender", "--quiet", "--out", str(out)]
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        if commit is not None:
            tree = Path(tmp) / "tree"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), commit],
                           check=True, capture_output=True)  # fmt: skip
            env["PYTHONPATH"] = str(tree)
        try:
            code = ["-c", PERTURBED] if nudged else ["-m", "challencap_blender"]
            subprocess.run([sys.executable, *code, *argv], check=True, env=env, cwd=tmp)
        finally:
            if commit is not None:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False)
    return out / "motion.npz"


def motion_gap(a: Path, b: Path) -> tuple[float, float, float]:
    """Median, p90 and max distance (mm) between two captures' joints in the camera frame."""
    ja, jb = np.load(a)["joints3d_cam"], np.load(b)["joints3d_cam"]
    d = 1000 * np.linalg.norm(ja - jb, axis=-1)
    return float(np.median(d)), float(np.percentile(d, 90)), float(d.max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100, help="frames of each clip compared")
    parser.add_argument("--baseline-commit", default="46564b2", help="the last commit on mediapipe's runtime")
    parser.add_argument("--skip-capture", action="store_true")
    add_out(parser, Path("out/blazepose_parity"))
    args = parser.parse_args()
    results = Results("blazepose_parity", args)
    table = results.table(
        "Our BlazePose (Full) against mediapipe 0.10.21's, video mode, frame by frame; the floor: mediapipe "
        "against itself with one pixel a frame raised by one grey level",
        ["clip", "frames", "landmarks median (px)", "landmarks p99 (px)", "world median (mm)", "visibility median",
         "mask IoU (lowest frame)", "frames only one found someone", "floor: median (px)", "floor: p99 (px)",
         "floor: mask IoU (lowest)"],
        {"visibility median": ".4f", "mask IoU (lowest frame)": ".3f", "landmarks median (px)": ".2f",
         "floor: median (px)": ".2f", "floor: mask IoU (lowest)": ".3f"},
    )  # fmt: skip
    clips = [("demo (cam01)", demo_clip()[0])]
    clip_names = list(TRAIN_CLIPS[:6]) + list(HELD_OUT_CLIPS)
    clips += [(f"synth {c}", v) for c, v in zip(clip_names, takes(args.out / "takes", clip_names), strict=True)]
    clips += [("two performers", two_performer_clip(args.out))]
    for name, video in clips:
        n, r, f = compare_clip(video, args.frames)
        table.add(name, n, r["px median"], r["px p99"], r["world mm"], r["visibility"], r["mask IoU min"],
                  r["only one"], f["px median"], f["px p99"], f["mask IoU min"])  # fmt: skip
        print(table.markdown().splitlines()[-1], flush=True)
    table.print()
    results.write()  # the clips' table is kept even if a capture below fails
    if not args.skip_capture:
        base = demo_capture(args.out / "capture_baseline", args.baseline_commit)
        ours = demo_capture(args.out / "capture_ours", None)
        nudged = demo_capture(args.out / "capture_baseline_nudged", args.baseline_commit, nudged=True)
        gap = results.table(
            f"The whole demo capture (motion.npz joints) against {args.baseline_commit}'s (mediapipe's runtime)",
            ["capture", "median (mm)", "p90 (mm)", "max (mm)"],
        )
        gap.add("ours", *motion_gap(ours, base))
        gap.add(f"{args.baseline_commit}, one pixel +1 grey level a frame (the floor)", *motion_gap(nudged, base))
        gap.print()
    results.write()


if __name__ == "__main__":
    main()
