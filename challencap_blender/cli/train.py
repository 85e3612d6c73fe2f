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
    tr.add_argument(
        "--finetune",
        type=Path,
        default=None,
        metavar="WEIGHTS",
        help="fine-tune these weights (e.g. challencap_blender/weights/hybridnet.pt) on --references "
        "instead of training from the synthetic set",
    )
    tr.add_argument(
        "--references",
        type=Path,
        nargs="+",
        default=None,
        metavar="DIR",
        help="folders 'references build' wrote (their takes.npz), for --finetune",
    )
    tr.add_argument("--epochs", type=int, default=None,
                    help="--finetune: at most this many epochs (default 15)")  # fmt: skip
    tr.add_argument("--lr", type=float, default=None, help="--finetune: the learning rate (default 2e-4)")
    tr.add_argument("--user-share", type=float, default=None,
                    help="--finetune: the references' share of a batch, the rest the replay (default 0.5)")  # fmt: skip
    tr.add_argument("--patience", type=int, default=None,
                    help="--finetune: stop after this many epochs without a better held-out loss (3)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    if args.finetune is not None or args.references:
        return _finetune(args)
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


def _finetune(args: argparse.Namespace) -> int:
    """train --finetune WEIGHTS --references DIR...: fine-tune on the user's reference takes."""
    from dataclasses import replace

    from ..training.finetune import FinetuneOptions, finetune

    if args.finetune is None or not args.references:
        raise ValueError("fine-tuning takes both --finetune WEIGHTS and --references DIR...")
    given = {"epochs": args.epochs, "lr": args.lr, "user_share": args.user_share, "patience": args.patience}
    options = replace(FinetuneOptions(), **{k: v for k, v in given.items() if v is not None})
    if options.epochs < 1 or options.patience < 1:
        raise ValueError(f"--epochs and --patience must be at least 1, got {options.epochs} and {options.patience}")
    if not 0.0 < options.lr < 1.0 or not 0.0 < options.user_share <= 1.0:
        raise ValueError(f"--lr must lie in (0, 1) and --user-share in (0, 1], "
                         f"got {options.lr} and {options.user_share}")  # fmt: skip
    start = time.perf_counter()
    record = finetune(args.finetune, args.references, args.out, options, log=lambda m: print(m, file=terminal()))
    before, after = record["held_out_L_sv_before"], record["held_out_L_sv"]
    print(f"fine-tuned in {time.perf_counter() - start:.0f} s: held-out L_sv {before:.4f} -> {after:.4f} "
          f"(epoch {record['best_epoch']}); wrote {args.out}", file=terminal())  # fmt: skip
    return 0
