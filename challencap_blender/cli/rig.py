"""``rig``: a scan rigged to the capture skeleton."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..core.util.console import terminal
from ..core.util.progress import TerminalProgress


def add_parser(sub) -> None:
    """The ``rig`` command's arguments."""
    rig = sub.add_parser(
        "rig",
        help="rig a scan: fit the anny body and transfer its skin weights",
        description="Rig a scanned template (OBJ, PLY, glTF/GLB, STL, OFF or FBX) to the capture skeleton.",
    )
    rig.add_argument("scan", type=Path, help="the scan mesh")
    rig.add_argument("--out", type=Path, required=True, help="rig file to write (.npz)")
    rig.add_argument("--units", choices=("m", "cm", "mm"), help="scan units (default: detected from its size)")
    size = rig.add_mutually_exclusive_group()
    size.add_argument(
        "--height",
        type=float,
        metavar="M",
        help="the character's height in metres: a mesh in any units is scaled to it (instead of --units)",
    )
    size.add_argument("--scale", type=float, metavar="M_PER_UNIT",
                      help="metres per file unit, for a mesh in any units (instead of --units)")  # fmt: skip
    rig.add_argument(
        "--up", choices=("y", "z", "-y", "-z", "x", "-x"), help="the scan's up axis (default: the longer of y and z)"
    )
    rig.add_argument(
        "--max-influences",
        type=int,
        default=None,
        metavar="N",
        help="keep at most N weights per vertex (e.g. 4 for game engines)",
    )
    rig.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from ..rigging.rig import load_any_scan, rig_scan
    from ..rigging.transfer import TransferOptions

    if args.out.suffix != ".npz":
        raise ValueError(f"--out must be a .npz file, got {args.out}")
    if args.max_influences is not None and not 1 <= args.max_influences <= 15:
        raise ValueError("--max-influences must be between 1 and 15")
    progress = TerminalProgress(enabled=not args.quiet)
    start = time.perf_counter()
    try:
        from ..blender.scan_import import scan_readers

        scan = load_any_scan(args.scan, args.units, args.up, scan_readers(), args.height, args.scale)
        for note in scan.notes:
            print(f"{args.scan.name}: {note}", file=terminal())
        rig = rig_scan(scan, transfer=TransferOptions(max_influences=args.max_influences), progress=progress)
    except KeyboardInterrupt:
        progress.close()
        print("cancelled: nothing was written", file=terminal())
        return 130
    finally:
        progress.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rig.save(args.out)
    r = rig.report
    for warning in r.get("warnings", []):
        print(f"warning: {args.scan.name}: {warning}", file=terminal())
    print(
        f"rigged {args.scan.name} ({r['vertices']} vertices) in {time.perf_counter() - start:.1f} s: "
        f"body fit {1000 * r['scan_to_body_mean_m']:.1f} mm mean, {100 * r['accepted_fraction']:.0f}% of "
        f"vertices weighted directly, the rest inpainted; wrote {args.out}",
        file=terminal(),
    )
    return 0
