"""``synth``: a mocap clip filmed on the default body, a test video with its 3D truth."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..core.util.console import terminal
from ..core.util.progress import TerminalProgress


def add_parser(sub) -> None:
    """The ``synth`` command's arguments."""
    syn = sub.add_parser(
        "synth",
        help="film a mocap clip on the default body: a test video with its 3D truth",
        description="Render a DeepMimic clip or a BVH file on an anny body seen by one camera: video.mp4, "
        "truth.npz (joints in the camera frame) and intrinsics.txt, to capture and score.",
    )
    src = syn.add_mutually_exclusive_group(required=True)
    src.add_argument("--clip", metavar="NAME", help="a DeepMimic clip (walk, cartwheel, backflip, ...)")
    src.add_argument("--bvh", type=Path, metavar="FILE", help="a BVH file (CMU, Mixamo, Rokoko names; any fps)")
    syn.add_argument("--out", type=Path, required=True, help="output folder")
    syn.add_argument("--fps", type=float, default=30.0, help="frame rate of the video (default 30)")
    syn.add_argument("--frames", metavar="A:B", help="source frames to film (Python slice, B exclusive)")
    syn.add_argument("--body", metavar="gender=..,height=..", help="anny phenotype sliders, 0-1 (default 0.5)")
    syn.add_argument(
        "--camera",
        metavar="DIST,HEIGHT,FOV[,PITCH,ROLL]",
        help="camera distance (m; 'auto'), lens height (m), horizontal fov (deg), and optionally its pitch down at "
        "the performer and roll (deg; the pitch sets the height); default auto,1.2,60,,0",
    )
    syn.add_argument(
        "--stage",
        metavar="KIND[:H]",
        help="a prop: flat (default), drop:H (the clip's longest flight falls from an H m box onto the floor) or "
        "step-up:H (onto an H m box), under true gravity",
    )
    syn.add_argument("--size", default="1280x720", metavar="WxH", help="video size in px (default 1280x720)")
    syn.add_argument("--seed", type=int, default=0, help="seed of the look: clothes, light, background, blur, noise")
    syn.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from ..references.synth import SynthOptions, load_source, parse_body, parse_camera, synthesize, write_synth

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size is WxH in pixels, got {args.size!r}") from None
    if not (64 <= w <= 4096 and 64 <= h <= 4096):
        raise ValueError(f"--size must be 64-4096 px a side, got {args.size}")
    if not 1.0 <= args.fps <= 240.0:
        raise ValueError(f"--fps must be within 1-240, got {args.fps}")
    options = SynthOptions(
        fps=args.fps, frames=args.frames, body=parse_body(args.body), camera=parse_camera(args.camera, (w, h)),
        seed=args.seed, stage=args.stage,
    )  # fmt: skip
    from ..references.props import parse_stage

    parse_stage(args.stage)  # a clear error before the clip loads
    joints, conf, fps, name = load_source(args.clip, args.bvh)
    progress = TerminalProgress(enabled=not args.quiet)
    start = time.perf_counter()
    try:  # a cancel (Ctrl-C) reaches main(), which says so and exits 130
        film = synthesize(joints, conf, fps, options, progress)
        paths = write_synth(film, args.out)
    finally:
        progress.close()
    seconds = time.perf_counter() - start
    print(f"filmed {name}: {len(film.quats)} frames at {options.fps:g} fps in {seconds:.1f} s; wrote:", file=terminal())
    for p in paths.values():
        print(f"  {p}", file=terminal(False))
    return 0
