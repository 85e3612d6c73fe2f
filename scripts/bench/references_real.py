#!/usr/bin/env python
"""The paper's references from the user, checked on real footage (issue 36): pose2sim's 4-view
demo. For each view in turn, a reference session of the other three views' first 60 frames is
built and the shipped prior fine-tuned on it (``references build``, ``train --finetune``, as a
user runs them); then the held-out view's last 40 frames are captured monocularly with the
shipped weights and with the fine-tuned ones (``capture --weights``), and scored against the
demo's 4-view triangulation (all of its frames, Full detections, robust to one bad view).

    .venv/bin/python -m scripts.bench.references_real [--out out/references_real] [--epochs 15]

A small, honest check, not a tuning target: 60 frames of one person's lunges and arm swings.
Writes results/references_real.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from scripts.bench.harness import Results
from scripts.bench.world import ROOT

VIEWS = ("cam01", "cam02", "cam03", "cam04")
SESSION, CAPTURED = "0:60", "60:100"


def main() -> None:
    from challencap_blender.core.io.motion import Motion
    from challencap_blender.core.model.metrics import mpjpe, pa_mpjpe
    from challencap_blender.core.model.skeleton import JOINT_INDEX
    from challencap_blender.core.pipeline.demo import demo_clip
    from challencap_blender.references.calibration import load_calibration
    from challencap_blender.references.detector_model import robust_triangulation
    from challencap_blender.training.sessions import capture_view

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "references_real")
    parser.add_argument("--epochs", type=int, default=15)
    args = parser.parse_args()
    results = Results("references_real", args)
    video, _ = demo_clip()
    videos, calibration = video.parent, video.parent.parent / "calibration" / "Calib.qca.txt"
    cams = load_calibration(calibration)
    args.out.mkdir(parents=True, exist_ok=True)
    seen = {v: capture_view(videos / f"{v}.mp4", cams[v]).observations for v in VIEWS}  # the reference's detections
    kp = np.stack([seen[v].keypoints for v in VIEWS], 1)
    conf = np.stack([seen[v].confidence for v in VIEWS], 1)
    reference, _ = robust_triangulation([cams[v] for v in VIEWS], kp, conf)
    joints = [j for j in range(15) if j != JOINT_INDEX["spine"]]
    pelvis = joints.index(JOINT_INDEX["pelvis"])
    columns = ["shipped MPJPE (mm)", "fine-tuned MPJPE (mm)", "shipped PA-MPJPE (mm)", "fine-tuned PA-MPJPE (mm)",
               "held-out L_sv before", "held-out L_sv after"]  # fmt: skip
    table = results.table(f"held-out view's frames {CAPTURED}, session of the other three views' frames {SESSION}",
                          ["view", *columns])  # fmt: skip
    rows = []
    for held in VIEWS:
        folder = args.out / f"session-{held}"
        folder.mkdir(exist_ok=True)
        for v in VIEWS:
            link = folder / f"{v}.mp4"
            if v != held and not link.exists():
                link.symlink_to(videos / f"{v}.mp4")
        if not (folder / calibration.name).exists():
            (folder / calibration.name).symlink_to(calibration)
        refs, weights = args.out / f"refs-{held}", args.out / f"finetuned-{held}.pt"
        _cli("references", "build", str(folder), "--out", str(refs), "--frames", SESSION, "--min-seconds", "0.9")
        _cli("train", "--finetune", str(ROOT / "challencap_blender" / "weights" / "hybridnet.pt"), "--references",
             str(refs), "--out", str(weights), "--epochs", str(args.epochs))  # fmt: skip
        record = _finetune_record(weights)
        scores = {}
        for name, extra in (("shipped", []), ("fine-tuned", ["--weights", str(weights)])):
            out = args.out / f"capture-{held}-{name}"
            intr = cams[held].K
            _cli("capture", str(videos / f"{held}.mp4"), "--frames", CAPTURED, "--out", str(out), "--no-blender",
                 "--intrinsics", f"{intr[0, 0]},{intr[1, 1]},{intr[0, 2]},{intr[1, 2]}", *extra)  # fmt: skip
            motion = Motion.load(out / "motion.npz")
            frames = np.asarray(motion.frame_indices)
            truth = cams[held].world_to_camera(reference[frames])
            ok = np.isfinite(truth[:, joints]).all(axis=(1, 2))
            P, R = motion.joints3d()[ok][:, joints], truth[ok][:, joints]
            scores[name] = (1000 * mpjpe(P, R, root=pelvis), 1000 * pa_mpjpe(P, R))
        row = [scores["shipped"][0], scores["fine-tuned"][0], scores["shipped"][1], scores["fine-tuned"][1],
               record["held_out_L_sv_before"], record["held_out_L_sv"]]  # fmt: skip
        table.add(held, *row)
        rows.append(row)
    table.add("mean", *np.mean(np.array(rows, float), axis=0))
    table.print()
    results.write()


def _cli(*argv: str) -> None:
    subprocess.run([sys.executable, "-m", "challencap_blender", *argv, "--quiet"], check=True, cwd=ROOT,
                   capture_output=True)  # fmt: skip


def _finetune_record(weights: Path) -> dict:
    from challencap_blender.core.hybridnet.network import read_weights

    record = read_weights(weights)["finetune"]
    return json.loads(json.dumps(record))


if __name__ == "__main__":
    main()
