#!/usr/bin/env python
"""How well a capture's frame trust (core/pipeline/trust.py) predicts its per-frame error, on the
held-out rendered takes captured as a user runs capture.

    .venv/bin/python -m scripts.bench.trust [--held-out out/held_out]

The takes and their captures are scripts/bench/held_out.py's (run it first: its ``ours``
captures); the model is the shipped one, fitted on training takes (scripts/models/fit_trust.py).
Per clip and over all frames: Spearman's rank correlation between the trust and the final
motion's root-aligned per-frame error (negative: lower trust, larger error), the ROC AUC of
1 - trust for the frames over DOUBT_MM, and at the DOUBTFUL threshold the share of those frames
flagged (recall) and of the flagged frames that are over it (precision). Writes results/trust.json.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from scripts.bench.harness import Results
from scripts.bench.world import ROOT
from scripts.models.fit_trust import frame_errors


def main() -> None:
    from scipy.stats import spearmanr

    from challencap_blender.core.model.metrics import roc_auc
    from challencap_blender.core.pipeline.trust import DOUBT_MM, DOUBTFUL, load_trust_model

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--held-out", type=Path, default=ROOT / "out" / "held_out", help="held_out.py's folder")
    args = parser.parse_args()
    results = Results("trust", args)
    model = load_trust_model()
    per_clip: dict[str, list] = {}
    for motion in sorted((args.held_out / "ours").glob("*/motion.npz")):
        take = args.held_out / "takes" / motion.parent.name
        features, error = frame_errors(take, motion)
        per_clip.setdefault(take.name.rsplit("-", 1)[0], []).append((model.trust(features), error))
    if not per_clip:
        raise SystemExit(f"no captures under {args.held_out / 'ours'}: run scripts.bench.held_out first")
    columns = ["frames", f"over {DOUBT_MM:g} mm (%)", "Spearman (trust, error)", f"AUC (over {DOUBT_MM:g} mm)",
               f"recall at {DOUBTFUL}", f"precision at {DOUBTFUL}"]  # fmt: skip
    table = results.table("frame trust against the per-frame error, held-out rendered takes", ["clip", *columns])
    groups = {clip: rows for clip, rows in sorted(per_clip.items())}
    groups["all"] = [r for rows in per_clip.values() for r in rows]
    for clip, rows in groups.items():
        trust, error = (np.concatenate(x) for x in zip(*rows, strict=True))
        wrong, flagged = error > DOUBT_MM, trust < DOUBTFUL
        table.add(
            clip, len(trust), 100 * wrong.mean(), float(spearmanr(trust, error).statistic), roc_auc(-trust, wrong),
            float(flagged[wrong].mean()) if wrong.any() else None,
            float(wrong[flagged].mean()) if flagged.any() else None,
        )  # fmt: skip
    table.print()
    results.write()


if __name__ == "__main__":
    main()
