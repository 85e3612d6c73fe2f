#!/usr/bin/env python
"""Fit the frame-trust model (core/pipeline/trust.py) on rendered training takes captured as a
user runs capture.

    .venv/bin/python -m scripts.models.fit_trust [--every 28] [--out challencap_blender/weights/trust.json]

The takes are every ``--every``-th of the shipped config's training split (training/dataset.py
take_specs: the eleven training clips and the random motions on the training bodies), each
rendered as the dataset renders it for the detector and written as a synth folder
(scripts/bench/held_out.py's film_take), then captured from its video file by the CLI from a
git worktree of this commit (cached under out/trust). A frame is wrong where the final
motion's root-aligned joints are on average further than DOUBT_MM from the truth. Prints the
fit's AUC on the training frames; scripts/bench/trust.py reports it on the held-out takes.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

import numpy as np

from scripts.bench.held_out import film_take
from scripts.bench.world import ROOT, baseline_tree, capture


def frame_errors(take: Path, motion_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The capture's trust features (T', F) and its final motion's root-aligned error (T',) mm,
    on the frames the truth covers."""
    from challencap_blender.core.io.motion import Motion
    from challencap_blender.core.io.truth import load_truth
    from challencap_blender.core.model.metrics import frame_mpjpe
    from challencap_blender.core.pipeline.trust import trust_features

    truth = load_truth(take / "truth.npz")
    motion = Motion.load(motion_path)
    frames = np.asarray(motion.frame_indices)
    inside = frames < len(truth["joints3d_cam"])
    error = 1000 * frame_mpjpe(motion.joints3d()[inside], truth["joints3d_cam"][frames[inside]])
    return trust_features(motion)[inside], error


def captured_takes(split: str, every: int, out: Path) -> list[tuple[Path, Path]]:
    """(take folder, motion.npz) of every ``every``-th take of ``split``, filmed and captured
    (a take capture refuses, e.g. nobody detected, is left out)."""
    from challencap_blender.training.dataset import take_specs
    from challencap_blender.training.train import DEFAULT_CONFIG, load_config

    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
    tree = baseline_tree(head.stdout.strip(), out)
    specs = take_specs(split, load_config(DEFAULT_CONFIG).data)[::every]
    pairs = []
    for i, (spec, body) in enumerate(specs):
        take = film_take(spec, body, out / "takes" / f"{spec.clip}-{i:03d}")
        try:
            pairs.append((take, capture(take, out / "captures" / take.name, [], tree)))
        except subprocess.CalledProcessError as exc:
            print(f"{take.name}: {exc.stderr.decode(errors='replace').strip().splitlines()[-1]}")
    return pairs


def main() -> None:
    from challencap_blender.core.model.metrics import roc_auc
    from challencap_blender.core.pipeline.trust import DOUBT_MM, TRUST_MODEL, fit_trust_model
    from challencap_blender.core.util.files import atomic_write_text

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every", type=int, default=28, help="every k-th training take")
    parser.add_argument("--takes", type=Path, default=ROOT / "out" / "trust", help="takes and captures")
    parser.add_argument("--out", type=Path, default=TRUST_MODEL)
    args = parser.parse_args()
    pairs = captured_takes("train", args.every, args.takes)
    features, errors = zip(*(frame_errors(t, m) for t, m in pairs), strict=True)
    x, error = np.concatenate(features), np.concatenate(errors)
    wrong = error > DOUBT_MM
    model = fit_trust_model(x, wrong)
    atomic_write_text(args.out, json.dumps(model.to_dict(), indent=1) + "\n")
    auc = roc_auc(-model.trust(x), wrong)
    print(f"{len(pairs)} training takes, {len(x)} frames, {100 * wrong.mean():.1f} % over {DOUBT_MM:g} mm; "
          f"training AUC {auc:.3f}; wrote {args.out}")  # fmt: skip


if __name__ == "__main__":
    main()
