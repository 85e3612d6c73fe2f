"""Command line: ``python -m challencap_blender COMMAND ...``, one module per command (each has
``add_parser(sub)`` and ``run(args)``)."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from ..core.util.console import quiet_console, terminal
from ..core.util.progress import CancelledError
from . import bake, capture, references, retarget, rig, synth, train
from .flags import add_option_flags, given_options, options_from_args

COMMANDS = {"capture": capture, "train": train, "bake": bake, "synth": synth, "retarget": retarget, "rig": rig,
            "references": references}  # fmt: skip
__all__ = ["COMMANDS", "add_option_flags", "build_parser", "given_options", "main", "options_from_args"]


def build_parser() -> argparse.ArgumentParser:
    """The whole command line: every command's arguments."""
    parser = argparse.ArgumentParser(
        prog="python -m challencap_blender", description="ChallenCap: monocular capture of challenging human motion."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS.values():
        command.add_parser(sub)
    for command in sub.choices.values():
        command.add_argument(
            "--verbose",
            action="store_true",
            help="also show what the libraries print (Warp, TFLite, Blender's renders and exporters); "
            "without it that goes to a log file: OUT/challencap.log, or ~/.cache/challencap/logs",
        )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit code (2: a bad input, said in one line; 130: cancelled). Only our
    own progress and messages reach the terminal; the libraries' output goes to a log file
    (core.util.console.quiet_console), kept beside the command's output folder, unless
    ``--verbose``."""
    args = build_parser().parse_args(argv)
    if args.verbose:
        return _dispatch(args)
    log = _new_log(args.command)
    code = None
    try:
        with quiet_console(log):
            code = _dispatch(args)
    finally:
        kept = _keep_log(log, args, code)
        if code is None and kept is not None:  # a crash: its traceback follows; say where the rest is
            print(f"the libraries' output is in {kept}", file=terminal())
    return code


#: how many logs of runs without an output folder the cache keeps
KEPT_LOGS = 20


def _new_log(command: str) -> Path:
    import os
    import time

    from ..core.util.paths import cache_root

    return cache_root() / "logs" / f"{command}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"


def _keep_log(log: Path, args: argparse.Namespace, code: int | None) -> Path | None:
    """Where the run's log ends: OUT/challencap.log after a run that wrote OUT (or the
    --refine-only folder), else the cache's logs (the newest KEPT_LOGS); None if it was empty."""
    if not log.is_file() or log.stat().st_size == 0:
        log.unlink(missing_ok=True)
        return None
    folder = getattr(args, "out", None) or getattr(args, "refine_only", None)
    if code == 0 and folder is not None and Path(folder).is_dir():
        target = Path(folder) / "challencap.log"
        shutil.copyfile(log, target)  # over an earlier run's log, on any platform
        log.unlink()
        return target
    for old in sorted(log.parent.glob("*.log"), key=lambda p: p.stat().st_mtime)[:-KEPT_LOGS]:
        old.unlink(missing_ok=True)
    return log


def _dispatch(args: argparse.Namespace) -> int:
    try:
        return COMMANDS[args.command].run(args)
    except (KeyboardInterrupt, CancelledError):  # the run's finally closed its bars; its outputs are atomic
        print("cancelled: nothing new was written", file=terminal())
        return 130
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=terminal())
        return 2
    except OSError as exc:  # the disk: say which file and what to do, in one line
        import errno

        where = exc.filename or "the output"
        if exc.errno == errno.ENOSPC:
            print(f"error: the disk is full writing {where}: free some space or choose another --out "
                  "(nothing partial was kept)", file=terminal())  # fmt: skip
        else:
            print(f"error: {where}: {exc.strerror or exc}", file=terminal())
        return 2
