#!/usr/bin/env python
"""Left/right label swaps on the real demo clip, as a user captures it: how many frames of each
view's 2D keypoints are swapped against the 4-view reference reprojected into that view.

    .venv/bin/python -m scripts.bench.label_flips [--views cam01,...]

Each view is captured alone from its video file with ``capture --intrinsics --stages init``
(the person scan, the crop it follows when it finds several people, the label-flip fix: all
of capture's detection path; the solve stages do not touch the 2D keypoints), with the fix
and with ``--no-fix-label-flips``; and detected on the whole frame (the path of a clip with one
person), with and without the fix. A frame's half (upper body, legs) is swapped where its
swapped labels lie nearer the reference than 0.6 x its own; the whole body where the sided
joints are. The reference is scripts.bench.reference's: a robust triangulation of every
view's whole-frame Full detections, label-fixed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

from challencap_blender.core.model.skeleton import LEFT_RIGHT_SWAP, LEG_JOINTS
from scripts.bench.harness import Results

ROOT = Path(__file__).resolve().parents[2]
SIDED = np.arange(len(LEFT_RIGHT_SWAP)) != LEFT_RIGHT_SWAP
PARTS = {"whole body": SIDED, "upper body": SIDED & ~LEG_JOINTS, "legs": SIDED & LEG_JOINTS}


def swapped(kp: np.ndarray, conf: np.ndarray, truth: np.ndarray, joints: np.ndarray, margin: float = 0.6):
    """(T,) bool: the frames whose ``joints`` (15,) bool of kp (T, 15, 2) px lie nearer the
    reference truth (T, 15, 2) px with left and right swapped (median over confident ones)."""
    out = np.zeros(len(kp), bool)
    for t in range(len(kp)):
        ok = joints & (conf[t] > 0.3) & (conf[t][LEFT_RIGHT_SWAP] > 0.3) & np.isfinite(truth[t]).all(-1)
        if ok.sum() < 2:
            continue
        same = np.median(np.linalg.norm(kp[t, ok] - truth[t, ok], axis=-1))
        mirror = np.median(np.linalg.norm(kp[t][LEFT_RIGHT_SWAP][ok] - truth[t, ok], axis=-1))
        out[t] = mirror < margin * same
    return out


def reference(cams, frames) -> np.ndarray:
    """The 4-view reference (T, 15, 3), world frame (scripts.bench.reference's)."""
    from challencap_blender.references.detector_model import robust_triangulation
    from scripts.bench.reference import detections

    det = detections(cams, frames, "full")
    kp = np.stack([det[n]["reference"].keypoints for n in cams], 1)
    conf = np.stack([det[n]["reference"].visibility for n in cams], 1)
    return robust_triangulation(list(cams.values()), kp, conf, 0.5)[0]


def captured(video: Path, K: np.ndarray, out: Path, fix: bool) -> tuple[np.ndarray, np.ndarray, int]:
    """capture's 2D keypoints (T, 15, 2) video px, confidences and how many people it found."""
    if not (out / "motion.npz").is_file():
        command = [sys.executable, "-m", "challencap_blender", "capture", str(video), "--intrinsics",
                   f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", "--stages", "init", "--out", str(out),
                   "--no-blender", "--quiet"] + ([] if fix else ["--no-fix-label-flips"])  # fmt: skip
        subprocess.run(command, check=True, capture_output=True, cwd=ROOT)
    with np.load(out / "motion.npz") as m:
        return m["keypoints2d"], m["keypoints_conf"], len(m["people_boxes"])


#: held-out acrobatic clips (training.dataset's split), filmed by synth as the world benchmark
#: films them: (clip, camera 'distance,height,fov,pitch,roll', seed)
SYNTH_TAKES = (
    ("backflip", "auto,,60,28,-7", 11),
    ("cartwheel", "auto,,60,12,9", 12),
    ("spinkick", "auto,,60,18,-4", 13),
    ("roll", "auto,,60,30,2", 14),
)


def synth_rows(table, out: Path) -> None:
    """The held-out takes: synth's video captured with and without the fix, against its truth."""
    from challencap_blender.core.io.truth import load_truth
    from challencap_blender.core.model.camera import project_points

    for clip, camera, seed in SYNTH_TAKES:
        take = out / "takes" / f"{clip}-{seed}"
        if not (take / "truth.npz").is_file():
            command = [sys.executable, "-m", "challencap_blender", "synth", "--clip", clip, "--camera", camera,
                       "--seed", str(seed), "--out", str(take), "--quiet"]  # fmt: skip
            subprocess.run(command, check=True, capture_output=True, cwd=ROOT)
        truth = load_truth(take / "truth.npz")
        K = np.array([float(v) for v in (take / "intrinsics.txt").read_text().split(",")])
        pixels = project_points(truth["joints3d_cam"], truth["K"])
        for fix in (False, True):
            kp, conf, people = captured(take / "video.mp4", np.array([[K[0], 0, K[2]], [0, K[1], K[3]], [0, 0, 1]]),
                                        out / f"{clip}-{seed}-{'fix' if fix else 'raw'}", fix)  # fmt: skip
            rates = [100.0 * swapped(kp, conf, pixels[: len(kp)], joints).mean() for joints in PARTS.values()]
            table.add(f"{clip} (synth, held-out)", "capture (the user's path)", people, "on" if fix else "off", *rates)


def main() -> None:
    from challencap_blender.core.detect.detection import DetectOptions, detect_keypoints
    from challencap_blender.core.detect.keypoints import fix_label_flips
    from challencap_blender.core.detect.video import probe
    from challencap_blender.core.model.camera import load_qualisys_calibration
    from challencap_blender.core.pipeline.demo import demo_clip

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", default=None, help="comma-separated views (default: all 4)")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "label_flips", help="the captures")
    args = parser.parse_args()
    results = Results("label_flips", args)
    video, _ = demo_clip()
    cams = load_qualisys_calibration(video.parent.parent / "calibration" / "Calib.qca.txt")
    frames = range(probe(video).frame_count)
    ref = reference(cams, frames)
    table = results.table(
        "frames with left and right swapped (%): the demo clip against its 4-view reference, synth takes against "
        "their truth",
        ["view", "path", "people found", "fix", *PARTS],
    )
    for name in args.views.split(",") if args.views else list(cams):
        cam, clip = cams[name], video.parent / f"{name}.mp4"
        truth = cam.project(ref, distort=True)
        whole = detect_keypoints(clip, frames, settings=DetectOptions(segmentation=False))
        rows = []
        for fix in (False, True):
            kp, conf, people = captured(clip, cam.K, args.out / f"{name}-{'fix' if fix else 'raw'}", fix)
            rows.append(("capture (the user's path)", people, fix, kp, conf))
        kp, conf = whole.keypoints, whole.confidence
        rows.append(("whole frame", "-", False, kp, conf))
        rows.append(("whole frame", "-", True, *fix_label_flips(kp, conf)[:2]))
        for path, people, fix, kp, conf in rows:
            rates = [100.0 * swapped(kp, conf, truth[: len(kp)], joints).mean() for joints in PARTS.values()]
            table.add(name, path, people, "on" if fix else "off", *rates)
    synth_rows(table, args.out)
    table.print()
    results.write()


if __name__ == "__main__":
    main()
