#!/usr/bin/env python
"""Pin and re-solve, measured: the truth pinned on the two worst frames of each bad stretch of
the held-out rendered takes, then ``capture --refine-only DIR --pins PINS.json`` as a user runs it.

    .venv/bin/python -m scripts.bench.pins [--held-out out/held_out] [--out out/pins_bench] [--flags '...']

The captures are scripts/bench/held_out.py's (run it first), each copied before it is refined.
A bad stretch is a run of at least MIN_STRETCH frames whose final motion is over DOUBT_MM
root-aligned from the truth (gaps of up to 2 frames joined; the two longest per take). Its two
worst frames get the truth's pose as pins (the true joint and root rotations, on the capture's
own body, where the capture placed it: an animator poses the body, not its distance).
Reported, before and after: the stretch's mean root-aligned error, the frames up to
30 either side of it (outside every stretch), and their worst change. Target (issue 35): the
stretch's error -60 %, no frame outside it worse by more than 2 mm. Writes results/pins.json.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from scripts.bench.harness import Results
from scripts.bench.world import ROOT

MIN_STRETCH = 5
AROUND = 30


def root_aligned_error(motion, truth) -> np.ndarray:
    """(T,) mm: each frame's mean joint distance to the truth, both root-aligned."""
    from challencap_blender.core.model.metrics import frame_mpjpe

    return 1000 * frame_mpjpe(motion.joints3d(), truth["joints3d_cam"][np.asarray(motion.frame_indices)])


def bad_stretches(error: np.ndarray, limit: float, most: int = 2) -> list[tuple[int, int]]:
    """The ``most`` longest runs (first, last) of frames over ``limit``, at least MIN_STRETCH long."""
    from challencap_blender.core.pipeline.trust import doubtful_stretches

    runs = [(a, b) for a, b, _ in doubtful_stretches(-error, -limit) if b - a + 1 >= MIN_STRETCH]
    return sorted(sorted(runs, key=lambda r: r[0] - r[1])[:most])


def pin_rows(error: np.ndarray, first: int, last: int, placement: str, count: int = 2) -> np.ndarray:
    """The ``count`` rows of the stretch first..last to pin: its worst (``worst``), or the worst
    of each of ``count`` equal parts (``parts``, as an animator spaces keys)."""
    rows = np.arange(first, last + 1)
    if placement == "parts" and len(rows) >= 2 * count:
        return np.array([part[np.argmax(error[part])] for part in np.array_split(rows, count)])
    return np.sort(rows[np.argsort(error[rows])[-count:]])


def main() -> None:
    from challencap_blender.core.io.motion import Motion
    from challencap_blender.core.io.pins import save_pins
    from challencap_blender.core.io.truth import load_truth
    from challencap_blender.core.pipeline.trust import DOUBT_MM

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--held-out", type=Path, default=ROOT / "out" / "held_out", help="held_out.py's folder")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "pins_bench", help="refined copies")
    parser.add_argument(
        "--placement",
        choices=("worst", "parts"),
        default="worst",
        help="worst: the stretch's worst frames (the issue's protocol; often neighbours); "
        "parts: the worst frame of each of --per-stretch equal parts, as an animator spaces keys",
    )
    parser.add_argument("--per-stretch", type=int, default=2, help="pins on each stretch")  # fmt: skip
    parser.add_argument("--flags", default="", help="more refine-only flags, e.g. '--pin-reach 0 --lambda-pin 10'")
    args = parser.parse_args()
    variant = "" if (args.placement, args.per_stretch) == ("worst", 2) else f"_{args.placement}{args.per_stretch}"
    results = Results(f"pins{variant}", args, module="pins")
    columns = ["stretch frames", "stretch before (mm)", "stretch after (mm)", "stretch change (%)",
               f"±{AROUND} before (mm)", f"±{AROUND} after (mm)", f"±{AROUND} worst change (mm)"]  # fmt: skip
    table = results.table("pins on the two worst frames of each bad stretch, held-out rendered takes",
                          ["take", "stretch", *columns])  # fmt: skip
    totals = []
    for source in sorted((args.held_out / "ours").glob("*/motion.npz")):
        take = args.held_out / "takes" / source.parent.name
        truth = load_truth(take / "truth.npz")
        motion = Motion.load(source)
        error = root_aligned_error(motion, truth)
        stretches = bad_stretches(error, DOUBT_MM)
        if not stretches:
            continue
        folder = args.out / take.name
        if folder.exists():
            shutil.rmtree(folder)
        shutil.copytree(source.parent, folder)
        frames = np.asarray(motion.frame_indices)
        pins = {}
        for a, b in stretches:
            worst = pin_rows(error, a, b, args.placement, args.per_stretch)
            for row in worst:  # the true pose where the capture has the body (one view cannot see its depth)
                pins[int(frames[row])] = (truth["quats"][frames[row]], motion.root_t[row])
        save_pins(folder / "truth_pins.json", pins)
        command = [sys.executable, "-m", "challencap_blender", "capture", "--refine-only", str(folder),
                   "--pins", str(folder / "truth_pins.json"), "--no-blender", "--quiet"]  # fmt: skip
        command += args.flags.split()
        subprocess.run(command, check=True, capture_output=True, cwd=ROOT)
        after = root_aligned_error(Motion.load(folder / "motion.npz"), truth)
        inside = np.zeros(len(error), bool)
        for a, b in stretches:
            inside[a : b + 1] = True
        for a, b in stretches:
            s = slice(a, b + 1)
            near = np.zeros(len(error), bool)
            near[max(a - AROUND, 0) : b + AROUND + 1] = True
            near &= ~inside
            row = [b - a + 1, error[s].mean(), after[s].mean(), 100 * (after[s].mean() / error[s].mean() - 1)]
            if near.any():
                row += [error[near].mean(), after[near].mean(), float((after[near] - error[near]).max())]
            else:
                row += [None, None, None]
            table.add(take.name, f"{int(frames[a])}-{int(frames[b])}", *row)
            totals.append(row)
    rows = np.array([[np.nan if v is None else v for v in r] for r in totals], float)
    summary = results.table("pins, all stretches", ["stretches", *columns])
    summary.add(len(rows), float(rows[:, 0].sum()), float(np.nanmean(rows[:, 1])), float(np.nanmean(rows[:, 2])),
                float(100 * (np.nanmean(rows[:, 2]) / np.nanmean(rows[:, 1]) - 1)), float(np.nanmean(rows[:, 4])),
                float(np.nanmean(rows[:, 5])), float(np.nanmax(rows[:, 6])))  # fmt: skip
    summary.print()
    table.print()
    results.write()


if __name__ == "__main__":
    main()
