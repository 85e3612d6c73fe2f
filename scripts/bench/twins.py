#!/usr/bin/env python
"""Depth twins through capture, as a user runs it: the per-frame fit against the twin path.

    .venv/bin/python -m scripts.bench.twins [--splits train,held-out]

Captures each of the world benchmark's ``synth`` takes (scripts/bench/world.py: training and
held-out clips, pitched and rolled cameras, cached under out/world_bench/takes) from its video
file with ``capture --intrinsics``, once per variant: the shipped default (the body's depth twin
chosen over the take, core/fit/twins.py), ``--no-fit-twin-path`` (each frame's twin chosen alone)
and ``--fit-twin-limbs`` (each limb's twins too). The peer is mediapipe's own world landmarks
from the same capture (pelvis on the truth's: they have no global position). Scored against the
take's truth on the frames capture fitted (motion.npz's ``fitted``), for the initial fit and
the final motion: root-aligned MPJPE and PA-MPJPE (mm), absolute MPJPE (final, mm), the frames
whose whole body lies nearer the truth mirrored in depth than the truth (%), and the limb-frames
whose arm or leg lies nearer one of its depth twins (%; core/model/depth_twins.py: nearer by 3 cm
and by half). Weights were chosen on the training takes (initial fit); the held-out ones are the
check. Writes results/twins.json.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from scripts.bench.harness import Results, column_means, commit
from scripts.bench.world import ROOT, TAKES, capture, film

VARIANTS = {
    "twin path (ours)": [],
    "per frame (--no-fit-twin-path)": ["--no-fit-twin-path"],
    "+ limb twins (--fit-twin-limbs)": ["--fit-twin-limbs"],
}
COLUMNS = ["MPJPE (mm)", "PA-MPJPE (mm)", "absolute MPJPE (mm)", "body mirrored (%)", "limbs on a twin (%)"]


def _scores(pred: np.ndarray, ref: np.ndarray, absolute: bool) -> list[float]:
    from challencap_blender.core.model.depth_twins import body_twin_frames, limb_twin_frames
    from challencap_blender.core.model.metrics import mpjpe, pa_mpjpe

    return [
        1000 * mpjpe(pred, ref),
        1000 * pa_mpjpe(pred, ref),
        1000 * mpjpe(pred, ref, root=None) if absolute else float("nan"),
        100 * float(body_twin_frames(pred, ref).mean()),
        100 * float(limb_twin_frames(pred, ref).mean()),
    ]


def fitted_stages(take: Path, motion_path: Path) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """One capture's stages (score_capture.stage_motions: camera-frame joints (T, 15, 3)), the
    frames it fitted that the take's truth has ((T,) bool) and the truth's joints (F, 15, 3) on them."""
    from challencap_blender.core.io.motion import Motion
    from challencap_blender.core.io.truth import load_truth
    from scripts.bench.score_capture import stage_motions

    truth = load_truth(take / "truth.npz")
    motion = Motion.load(motion_path)
    frames = np.asarray(motion.frame_indices)
    fitted = np.asarray(motion.extras["fitted"], bool) & (frames < len(truth["joints3d_cam"]))
    return stage_motions(motion), fitted, truth["joints3d_cam"][frames[fitted]]


def take_rows(take: Path, motion_path: Path, peer: bool) -> dict[str, list[float]]:
    """Each stage's scores (COLUMNS) of one capture against its take's truth; with ``peer`` also
    mediapipe's world landmarks' (from the capture's detections)."""
    stages, fitted, ref = fitted_stages(take, motion_path)
    rows = {
        "initial fit": _scores(stages["initial fit"][fitted], ref, False),
        "final": _scores(stages["+ robust optimization (final)"][fitted], ref, True),
    }
    if peer:
        with np.load(motion_path.parent / "detections.npz") as d:
            world = d["world"][fitted]
        seen = np.isfinite(world).all(axis=(1, 2))
        placed = world[seen] - world[seen][:, :1] + ref[seen][:, :1]
        rows["mediapipe"] = _scores(placed, ref[seen], False)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "twins_bench", help="captures")
    parser.add_argument("--takes", type=Path, default=ROOT / "out" / "world_bench" / "takes", help="synth takes")
    parser.add_argument("--splits", default="train,held-out", help="which takes: train, held-out or both")
    args = parser.parse_args()
    results = Results("twins", args)
    for split, takes in TAKES.items():
        if split not in args.splits.split(","):
            continue
        filmed = [film(args.takes, *t) for t in takes]
        per_take = results.table(f"depth twins, {split} takes, each", ["take", "variant", "stage", *COLUMNS])
        means: dict[tuple[str, str], list[list[float]]] = {}
        for name, extra in VARIANTS.items():
            slug = name.split(" (")[0].replace(" ", "-").replace("+", "plus")
            for take in filmed:
                motion = capture(take, args.out / f"captures-{commit()}" / slug / take.name, extra)  # per commit
                for stage, row in take_rows(take, motion, peer=name == "twin path (ours)").items():
                    label = "mediapipe world landmarks" if stage == "mediapipe" else name
                    stage = "-" if stage == "mediapipe" else stage
                    per_take.add(take.name, label, stage, *row)
                    means.setdefault((label, stage), []).append(row)
        title = f"depth twins, {split} takes (mean over {len(filmed)} takes)"
        mean = results.table(title, ["variant", "stage", *COLUMNS])
        for (label, stage), rows in means.items():
            mean.add(label, stage, *column_means(rows))
        mean.print()
        per_take.print()
    results.write()


if __name__ == "__main__":
    main()
