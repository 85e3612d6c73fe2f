#!/usr/bin/env python
"""The world benchmark: gravity, support levels and flight, as a user runs capture.

    .venv/bin/python -m scripts.bench.world [--baseline COMMIT] [--tune] [--demo]

Films ``synth`` takes with props and cameras that are not level (pitched and rolled), on the
training clips (for tuning: ``--tune`` tries E_G's weights on them) and on the held-out clips
(for the targets), captures each from its video file with ``capture --intrinsics`` as a user
would, and scores it with score_capture's world scores (gravity angle, level heights, contacts
on the right level, the CoM's acceleration in flight, absolute and flight MPJPE, float and
sliding). ``--baseline COMMIT`` captures the same takes with that commit's code (a git
worktree) for "today". ``--demo`` checks gravity on the four calibrated views of the real demo
clip against their calibration (``Calib.qca.txt``: the world's Z is up). Writes
results/world.json and prints the tables.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from scripts.bench.harness import Results, commit

ROOT = Path(__file__).resolve().parents[2]
#: (clip, stage, camera 'distance,height,fov,pitch,roll', seed): the clips are training.dataset's split
TAKES = {
    "train": [
        ("jump", "drop:0.6", "auto,,60,15,4", 0),
        ("jump", "step-up:0.2", "auto,,60,18,6", 4),
        ("jump", "flat", "auto,,60,25,-8", 1),
        ("walk", "flat", "auto,,60,20,8", 2),
        ("run", "flat", "auto,,60,8,-3", 3),
    ],
    "held-out": [
        ("backflip", "drop:1.0", "auto,,60,20,5", 10),
        ("backflip", "flat", "auto,,60,28,-7", 11),
        ("cartwheel", "flat", "auto,,60,12,9", 12),
        ("spinkick", "flat", "auto,,60,18,-4", 13),
        ("roll", "flat", "auto,,60,30,2", 14),
    ],
}
SHOWN = (
    "gravity error (deg)", "level height error (cm)", "contacts on the right level (%)", "flight CoM accel (m/s²)",
    "absolute MPJPE (mm)", "root error (mm)", "flight absolute MPJPE (mm)", "flight PA-MPJPE (mm)",
    "flight rotation error (deg)", "foot float (mm)", "deepest foot under its level (mm)", "foot sliding (mm/frame)",
)  # fmt: skip


def film(folder: Path, clip: str, stage: str, camera: str, seed: int) -> Path:
    """A synth take (cached by its folder)."""
    take = folder / f"{clip}-{stage.replace(':', '')}-{seed}"
    if not (take / "truth.npz").is_file():
        command = [sys.executable, "-m", "challencap_blender", "synth", "--clip", clip, "--stage", stage]
        subprocess.run(command + ["--camera", camera, "--seed", str(seed), "--out", str(take), "--quiet"],
                       check=True, capture_output=True)  # fmt: skip
    return take


def capture(take: Path, out: Path, extra: list[str], source: Path = ROOT) -> Path:
    """capture on the take's video as a user runs it (from ``source``'s code), cached by ``out``."""
    if not (out / "motion.npz").is_file():
        intrinsics = (take / "intrinsics.txt").read_text().strip()
        command = [sys.executable, "-m", "challencap_blender", "capture", str(take / "video.mp4"), "--intrinsics",
                   intrinsics, "--out", str(out), "--no-blender", "--quiet", *extra]  # fmt: skip
        env = dict(os.environ, PYTHONPATH=str(source))
        subprocess.run(command, check=True, capture_output=True, cwd=source, env=env)
    return out / "motion.npz"


def scores(take: Path, motion_path: Path) -> dict[str, float]:
    from challencap_blender.core.io.motion import Motion
    from challencap_blender.core.io.truth import load_truth
    from scripts.bench.score_capture import world_scores

    truth = load_truth(take / "truth.npz")
    motion = Motion.load(motion_path)
    frames = np.asarray(motion.frame_indices)
    return world_scores(motion, truth, frames[frames < len(truth["joints3d_cam"])])


def baseline_tree(commit: str, folder: Path) -> Path:
    """A git worktree of ``commit`` with this checkout's (untracked) model files linked in."""
    tree = folder / f"baseline-{commit[:10]}"
    if not tree.is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), commit], check=True,
                       capture_output=True)  # fmt: skip
        models = tree / "challencap_blender" / "models"
        for f in (ROOT / "challencap_blender" / "models").glob("*.tflite"):
            if not (models / f.name).exists():
                (models / f.name).symlink_to(f)
    return tree


def summary(rows: list[dict]) -> dict[str, float]:
    """Median of each score over takes (NaN-aware), and the worst gravity error."""
    out = {k: float(np.nanmedian([r.get(k, np.nan) for r in rows])) for k in SHOWN}
    out["worst gravity error (deg)"] = float(np.nanmax([r["gravity error (deg)"] for r in rows]))
    return out


def demo_views() -> list[dict]:
    """Gravity on each calibrated view of the demo clip (capture --intrinsics FX,FY,CX,CY)."""
    import importlib.util

    from challencap_blender.core.model.camera import load_qualisys_calibration
    from challencap_blender.core.optimize.gravity import angle

    root = Path(list(importlib.util.find_spec("Pose2Sim").submodule_search_locations)[0]) / "Demo_SinglePerson"
    cams = load_qualisys_calibration(root / "calibration" / "Calib.qca.txt")
    rows = []
    for name, cam in cams.items():
        out = ROOT / "out" / "world_bench" / "demo" / name
        K = cam.K
        motion = capture_video(root / "videos" / f"{name}.mp4", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", out)
        with np.load(motion) as m:
            up = -m["gravity"]
            cues = json.loads(str(m["gravity_cues"]))
        true_up = cam.R @ np.array([0.0, 0.0, 1.0])
        rows.append({
            "view": name, "gravity error (deg)": float(np.degrees(angle(up, true_up))),
            "camera vertical error (deg)": float(np.degrees(angle(np.array([0.0, -1.0, 0.0]), true_up))),
            "cues": ", ".join(f"{c['name']} {np.degrees(angle(np.array(c['up']), true_up)):.1f}°"
                              f"{'' if c['agreed'] else ' (not heard)'}" for c in cues["cues"]) or "none",
        })  # fmt: skip
    return rows


def capture_video(video: Path, intrinsics: str, out: Path) -> Path:
    if not (out / "motion.npz").is_file():
        command = [sys.executable, "-m", "challencap_blender", "capture", str(video), "--intrinsics", intrinsics,
                   "--out", str(out), "--no-blender", "--quiet"]  # fmt: skip
        subprocess.run(command, check=True, capture_output=True, cwd=ROOT)
    return out / "motion.npz"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "world_bench", help="takes and captures")
    parser.add_argument("--baseline", help="a commit to capture the same takes with (today's code)")
    parser.add_argument("--tune", action="store_true", help="try E_G's weights on the training takes")
    parser.add_argument("--demo", action="store_true", help="gravity on the demo clip's calibrated views")
    parser.add_argument("--splits", default="train,held-out", help="which takes: train, held-out or both")
    args = parser.parse_args()
    results = Results("world", args)
    variants = {"ours": []}
    if args.tune:
        variants |= {f"lambda_flight {w:g}": ["--lambda-flight", str(w)] for w in (0.3, 1.0, 3.0, 10.0)}
    for split, takes in TAKES.items():
        if split not in args.splits.split(","):
            continue
        filmed = [film(args.out / "takes", *t) for t in takes]
        per_variant = {}
        for name, extra in variants.items():
            if split != "train" and name != "ours":
                continue
            tag = name.replace(" ", "_")
            here = args.out / f"captures-{commit()}" / tag  # a new commit captures afresh
            per_variant[name] = [scores(t, capture(t, here / t.name, extra)) for t in filmed]
        if args.baseline:
            tree = baseline_tree(args.baseline, args.out)
            per_variant[f"today ({args.baseline[:7]})"] = [
                scores(t, capture(t, args.out / f"today-{args.baseline[:7]}" / t.name, [], tree)) for t in filmed
            ]
        table = results.table(f"world, {split} takes (median)", ["variant", *SHOWN, "worst gravity error (deg)"])
        for name, rows in per_variant.items():
            s = summary(rows)
            table.add(name, *(s[k] for k in SHOWN), s["worst gravity error (deg)"])
        table.print()
        per_take = results.table(f"world, {split} takes, each", ["take", "variant", *SHOWN])
        for name, rows in per_variant.items():
            for t, r in zip(filmed, rows, strict=True):
                per_take.add(t.name, name, *(r.get(k, float("nan")) for k in SHOWN))
        per_take.print()
    if args.demo:
        rows = demo_views()
        table = results.table("gravity on the demo clip's calibrated views",
                              ["view", "gravity error (deg)", "camera vertical error (deg)", "cues"])  # fmt: skip
        for r in rows:
            table.add(r["view"], r["gravity error (deg)"], r["camera vertical error (deg)"], r["cues"])
        table.print()
    results.write()


if __name__ == "__main__":
    main()
