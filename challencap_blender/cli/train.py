"""``train``: HybridNet trained on synthetic multi-modal takes."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..core.util.console import terminal
from ..core.util.progress import TerminalProgress


def add_parser(sub) -> None:
    """The ``train`` command's arguments."""
    tr = sub.add_parser(
        "train",
        help="train HybridNet on synthetic multi-modal takes",
        description="Build the synthetic takes (cached) and train HybridNet's generator and motion discriminator.",
    )
    tr.add_argument(
        "--config",
        type=Path,
        default=None,
        help="TOML config (default: challencap_blender/training/configs/hybridnet.toml)",
    )
    tr.add_argument("--out", type=Path, required=True, help="weights file to write (.pt)")
    tr.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    tr.add_argument("--workers", type=int, default=2, help="processes synthesizing takes (default 2)")
    tr.add_argument("--resume", action="store_true", help="continue from OUT.ckpt if it exists")
    tr.add_argument(
        "--ddp", type=int, default=1, metavar="N",
        help="train in N processes with DistributedDataParallel (gloo on CPU, NCCL with --device cuda); default 1",
    )  # fmt: skip
    tr.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from ..training.dataset import load_or_build
    from ..training.train import DEFAULT_CONFIG, TrainRun, load_config, train

    config = load_config(args.config or DEFAULT_CONFIG)
    start = time.perf_counter()
    bar = TerminalProgress(enabled=not args.quiet)
    data = load_or_build("train", config.data, workers=args.workers, progress=bar.stage("takes"))
    bar.close()
    print(
        f"{len(data)} training takes, {data.offsets[-1]} frames, {len(data.markers)} marker frames "
        f"({time.perf_counter() - start:.0f} s)",
        file=terminal(),
    )
    try:
        run = TrainRun(args.device, args.resume, not args.quiet, args.ddp, cache_init_fits=True)  # the config's own set
        out = train(config, args.out, data, run, log=lambda m: print(m, file=terminal()))
    except KeyboardInterrupt:
        print(f"interrupted: the last finished epoch is in {args.out}.ckpt (continue with --resume)", file=terminal())
        return 130
    print(f"trained in {time.perf_counter() - start:.0f} s; wrote {out}", file=terminal())
    return 0
