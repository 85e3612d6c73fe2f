"""Command line: ``python -m challencap_blender COMMAND ...``, one module per command (each has
``add_parser(sub)`` and ``run(args)``)."""

from __future__ import annotations

import argparse
import sys

from ..core.util.progress import CancelledError
from . import bake, capture, retarget, rig, synth, train
from .flags import add_option_flags, given_options, options_from_args

COMMANDS = {"capture": capture, "train": train, "bake": bake, "synth": synth, "retarget": retarget, "rig": rig}
__all__ = ["COMMANDS", "add_option_flags", "build_parser", "given_options", "main", "options_from_args"]


def build_parser() -> argparse.ArgumentParser:
    """The whole command line: every command's arguments."""
    parser = argparse.ArgumentParser(
        prog="python -m challencap_blender", description="ChallenCap: monocular capture of challenging human motion."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS.values():
        command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit code (2: a bad input, said in one line; 130: cancelled)."""
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command].run(args)
    except (KeyboardInterrupt, CancelledError):  # the run's finally closed its bars; its outputs are atomic
        print("cancelled: nothing new was written", file=sys.stderr)
        return 130
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the disk: say which file and what to do, in one line
        import errno

        where = exc.filename or "the output"
        if exc.errno == errno.ENOSPC:
            print(f"error: the disk is full writing {where}: free some space or choose another --out "
                  "(nothing partial was kept)", file=sys.stderr)  # fmt: skip
        else:
            print(f"error: {where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
