#!/usr/bin/env python
"""How long ``train --finetune`` takes on a 1-minute 3-view reference session (issue 36: at
most 20 minutes on 2 cores).

    .venv/bin/python -m scripts.bench.finetune_time [--seconds 60] [--views 3] [--out out/finetune_time]

The session's takes.npz is made of the replay set's rendered takes (weights/replay.npz: the
real detector's input on synthetic renders, the arrays ``references build`` writes), laid end to
end into ``--views`` takes of ``--seconds`` at 30 fps, with a mocap file's worth of marker
frames. Fine-tuning then runs as ``train --finetune`` runs it (training/finetune.finetune, the
default options), once as it is (stopping early) and once with early stopping off (every epoch:
the longest it can take). Writes results/finetune_time.json.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from scripts.bench.harness import Results
from scripts.bench.world import ROOT


def session_takes(seconds: float, views: int, out: Path) -> Path:
    """A takes.npz of ``views`` takes of ``seconds`` (30 fps) from the replay's takes."""
    from challencap_blender.training.dataset import TakeSet
    from challencap_blender.training.finetune import REPLAY

    replay = TakeSet.load(REPLAY)
    frames = int(round(30 * seconds))
    order = np.concatenate([np.arange(a, b) for a, b in zip(replay.offsets[:-1], replay.offsets[1:], strict=True)])
    rows = [np.resize(np.roll(order, -k * frames // views), frames) for k in range(views)]
    arrays = {k: np.concatenate([v[r] for r in rows]) for k, v in replay.arrays.items()}
    data = TakeSet(arrays, np.arange(views + 1, dtype=np.int64) * frames, [f"view{k}" for k in range(views)],
                   np.repeat(replay.rest_joints[:1], views, 0), replay.markers[:600],
                   np.array([0, min(600, len(replay.markers))], np.int64))  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    return data.save(out / "takes.npz").parent


def main() -> None:
    import torch

    from challencap_blender.training.finetune import FinetuneOptions, finetune

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--views", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "finetune_time")
    args = parser.parse_args()
    results = Results("finetune_time", args)
    refs = session_takes(args.seconds, args.views, args.out / "refs")
    table = results.table(f"train --finetune on a {args.seconds:g} s {args.views}-view session "
                          f"({torch.get_num_threads()} torch threads)",
                          ["run", "epochs run", "best epoch", "seconds", "seconds per epoch", "held-out L_sv before",
                           "held-out L_sv after"])  # fmt: skip
    default = FinetuneOptions()
    for name, options in (("as train --finetune runs", default),
                          ("every epoch (no early stop)", replace(default, patience=default.epochs + 1))):  # fmt: skip
        lines = []
        started = time.perf_counter()
        record = finetune(None, [refs], args.out / f"{name.split()[0]}.pt", options, log=lines.append)
        seconds = time.perf_counter() - started
        epochs = sum(line.startswith("epoch ") for line in lines)
        table.add(name, epochs, record["best_epoch"], seconds, seconds / max(epochs, 1),
                  record["held_out_L_sv_before"], record["held_out_L_sv"])  # fmt: skip
    table.print()
    results.write()


if __name__ == "__main__":
    main()
