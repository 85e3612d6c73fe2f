"""``bake``: every take of a jobs file captured (the batch, challencap_blender/batch.py)."""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    """The ``bake`` command's arguments (declared once, in batch.add_bake_arguments)."""
    from ..batch import add_bake_arguments

    add_bake_arguments(
        sub.add_parser(
            "bake",
            help="batch: capture every take of a jobs file into .blend/.fbx/.glb/.bvh",
            description="Headless batch capture (challencap_blender/batch.py documents the jobs file).",
        )
    )


def run(args: argparse.Namespace) -> int:
    from ..batch import run_bake

    return run_bake(args)
