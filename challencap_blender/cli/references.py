"""``references build``: a reference session (2-4 views of one performance, a calibration or a
board, optional mocap) made into HybridNet training takes for ``train --finetune``."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from ..core.util.console import terminal
from ..core.util.progress import TerminalProgress


def add_parser(sub) -> None:
    """The ``references`` command's arguments."""
    ref = sub.add_parser(
        "references",
        help="the paper's references from your own footage: build training takes from a reference session",
        description="Make a reference session (a folder of 2-4 videos of one performance, its calibration or "
        "board images, optional BVH mocap) into training takes for train --finetune.",
    )
    actions = ref.add_subparsers(dest="action", required=True)
    build = actions.add_parser("build", help="build a session's training takes", description=__doc__.splitlines()[0])
    build.add_argument("session", type=Path, help="the session folder")
    build.add_argument(
        "--out", type=Path, required=True, help="folder to write (takes.npz, calibration.toml, session.json)"
    )
    build.add_argument(
        "--board",
        default=None,
        metavar="COLSxROWS@MM",
        help="the checkerboard of calibration/intrinsics and extrinsics: inner corners and square (mm)",
    )
    build.add_argument("--synchronized", action="store_true", help="the clips start together: do not search offsets")
    build.add_argument("--max-offset", type=float, default=5.0, metavar="S", help="largest offset searched (s)")
    build.add_argument("--min-seconds", type=float, default=2.0, metavar="S", help="the shortest session kept (s)")
    build.add_argument("--frames", default="", metavar="A:B", help="the first view's frames to keep (after sync)")
    build.add_argument("--quiet", action="store_true", help="no progress bars")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from ..references.session import BuildOptions
    from ..training.sessions import build_session

    options = BuildOptions(args.board, args.synchronized, args.max_offset, args.min_seconds, args.frames)
    start = time.perf_counter()
    bar = TerminalProgress(enabled=not args.quiet)
    try:
        with tempfile.TemporaryDirectory(prefix="challencap-fbx-") as scratch:
            report = build_session(args.session, args.out, options, progress=bar,
                                   mocap_bvh=_fbx_as_bvh(args.session, Path(scratch)))  # fmt: skip
    finally:
        bar.close()
    out = terminal()
    if report["views"]:
        _say_views(report, args, time.perf_counter() - start, out)
    if report["mocap"]:
        print(f"  mocap: {', '.join(report['mocap'])} ({report['marker_frames']} marker frames)", file=out)
    print(f"wrote {args.out}", file=out)
    return 0


def _fbx_as_bvh(session: str, scratch: Path) -> dict[str, str]:
    """The session's FBX mocap converted to BVH here, by Blender's own importer and exporter
    (with the bpy module installed; without it the build says how to go on)."""
    from ..references.session import find_session

    if not any(p.suffix.lower() == ".fbx" for p in find_session(session).mocap):
        return {}
    try:
        from ..blender.mocap_fbx import convert_session_fbx
    except ImportError:  # no bpy: build_session names the FBX file and the ways around it
        return {}
    return convert_session_fbx(session, scratch, in_background=False)


def _say_views(report: dict, args: argparse.Namespace, seconds: float, out) -> None:
    offsets = ", ".join(f"{v} {o:+.2f}" for v, o in zip(report["views"], report["offsets_frames"], strict=True))
    first, stop = report["frames"]
    print(f"built {len(report['views'])} views, {report['seconds']:.1f} s each ({stop - first} frames at "
          f"{report['fps']:g} fps) in {seconds:.0f} s", file=out)  # fmt: skip
    error = report["reprojection_error_px"]
    print(f"  calibration: {report['calibration']}; multi-view reprojection error {error:.1f} px", file=out)
    print(f"  offsets (frames): {offsets}" + ("" if args.synchronized else " (from the performer's motion)"), file=out)
    for name, why in report.get("dropped_views", {}).items():
        print(f"  warning: {name} left out: {why}", file=out)
