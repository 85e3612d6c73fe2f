"""``capture``: a video (or the demo) into a capture folder; ``--refine-only`` the robust optimization again."""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

from ..core.util.console import terminal
from ..core.util.progress import CancelledError, TerminalProgress
from .flags import add_option_flags, given_options, options_from_args


def add_parser(sub) -> None:
    """The ``capture`` command's arguments."""
    cap = sub.add_parser(
        "capture", help="capture a motion from a video", description="Capture a 3D skeletal motion from one RGB video."
    )
    cap.add_argument("video", nargs="?", type=Path, help="input video (any format OpenCV reads)")
    cap.add_argument(
        "--demo", action="store_true", help="use the built-in demo clip (pose2sim Demo_SinglePerson cam01, calibrated)"
    )
    cap.add_argument("--out", type=Path, help="output folder (created if missing; with --refine-only, DIR itself)")
    cap.add_argument(
        "--refine-only",
        type=Path,
        metavar="DIR",
        help="rerun only the robust optimization of the capture in DIR (its saved detections and HybridNet "
        "output) with the option flags given: weights, --smoothness, --no-silhouettes, --no-feet-on-ground ...",
    )
    cap.add_argument(
        "--pins",
        type=Path,
        metavar="PINS_JSON",
        help="with --refine-only: poses an animator pinned on some frames (core/io/pins.py), held by E_pin while "
        "the whole clip is solved again; kept as DIR/pins.json, so later refines hold them too",
    )
    cap.add_argument(
        "--resume",
        action="store_true",
        help="continue a capture into --out that crashed or was cancelled, from the stages it finished "
        "(kept in OUT/.challencap-resume; the same video and options, or the stages are computed again)",
    )
    cap.add_argument(
        "--options-from",
        type=Path,
        metavar="MOTION_NPZ",
        help="rerun with the options saved in a capture's motion.npz or take.json (its video too, "
        "unless VIDEO is given); flags given beside it override",
    )
    add_option_flags(cap)
    cap.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """``capture``: the output folder checked first (and removed again if the run fails while
    it is still empty), then the capture; ``--refine-only`` goes to run_refine_only."""
    if args.refine_only is not None:
        return run_refine_only(args)
    if args.pins is not None:
        raise ValueError("--pins goes with --refine-only DIR (pins are set on a finished capture)")
    if args.out is None:
        raise ValueError("give --out DIR, the folder to write the capture into")
    from ..core.io.checkpoints import Checkpoints
    from ..core.util.files import check_output_folder, remove_if_empty

    created = check_output_folder(args.out)  # before any work, not after it
    checkpoints = Checkpoints.in_output(args.out, resume=args.resume)
    if args.resume and not checkpoints.stages():  # a run killed before its first checkpoint: start afresh
        print(f"note: nothing to resume in {args.out} (no stages of an interrupted capture); starting afresh",
              file=terminal())  # fmt: skip
    try:
        code = _run_capture(args, checkpoints)
    except (ValueError, FileNotFoundError):  # a bad input: nothing of the run is kept
        checkpoints.clear()
        if created:
            remove_if_empty(args.out)
        raise
    except BaseException as exc:  # a cancel or a crash: the finished stages stay for --resume
        if checkpoints.stages():
            what = "cancelled" if isinstance(exc, (KeyboardInterrupt, CancelledError)) else "stopped"
            print(
                f"{what}: the stages it finished are kept in {checkpoints.folder}; "
                "the same command with --resume continues from there",
                file=terminal(),
            )
            if what == "cancelled":
                return 130
        elif created:
            remove_if_empty(args.out)
        raise
    checkpoints.clear()  # every output is written: the checkpoints have served
    return code


def _run_capture(args: argparse.Namespace, checkpoints) -> int:
    from ..core.pipeline.capture import capture
    from ..core.pipeline.demo import demo_clip
    from ..core.pipeline.options import CaptureOptions, load_provenance
    from ..templates import template_resolver

    base, video, demo = None, args.video, args.demo
    if args.options_from is not None:
        record = load_provenance(args.options_from)
        base = CaptureOptions.from_dict(record["options"])
        if video is None and not demo:
            demo = bool(record.get("demo"))
            if not demo:
                if not record.get("video"):
                    raise ValueError(f"{args.options_from} names no video: give VIDEO")
                video = Path(record["video"])
    if demo == (video is not None):
        raise ValueError("give a VIDEO or --demo (not both)")
    options = options_from_args(args, base)
    if options.export.blender and importlib.util.find_spec("bpy") is None:  # say so now, not after the capture
        raise ValueError(
            "the Blender scene and exports need Blender's bpy module (run inside Blender, or pip install bpy); "
            "--no-blender writes motion.npz and the previews only"
        )
    calibrated = None
    if demo:
        video, calibrated = demo_clip()
    progress = TerminalProgress(enabled=not args.quiet)
    start = time.perf_counter()
    try:
        from ..blender.scan_import import scan_readers

        resolver = template_resolver(options.body.phenotype(), scan_readers(), progress, height=options.template_height)
        result = capture(
            video, options, progress=progress, calibrated_camera=calibrated, template=resolver,
            checkpoints=checkpoints,
        )  # fmt: skip
        paths = _write_all(result, args.out, options, progress)
    finally:
        progress.close()
    t = result.timings
    n = len(result.motion)
    print(
        f"captured {n} frames of {video.name} in {time.perf_counter() - start:.1f} s "
        + (f"(fit {1000 * t['fit'] / n:.1f} ms/frame); wrote:" if "fit" in t else "(resumed after the fit); wrote:"),
        file=terminal(),
    )
    if checkpoints.loaded:
        segments = sum(s.startswith("detect-") and "-seg-" in s for s in checkpoints.loaded)
        chunks = sum(s.startswith("detect-") for s in checkpoints.loaded) - segments
        names = {"fit": "initial fit", "hybrid": "HybridNet", "shape": "body fit", "refine": "optimization"}
        taken = [names.get(s, s) for s in checkpoints.loaded if not s.startswith("detect-")]
        plural = lambda n, what: f"{n} {what}{'s' if n > 1 else ''}"  # noqa: E731
        taken = [
            plural(n, what) for n, what in ((chunks, "detection chunk"), (segments, "detection segment")) if n
        ] + taken
        print(f"resumed: {', '.join(taken)} taken from the interrupted run", file=terminal())
    for warning in result.warnings:
        print(f"warning: {warning}", file=terminal())
    if "template_phenotype" in result.motion.extras:
        from ..core.fit.shape import body_summary

        print(body_summary(str(result.motion.extras["template_phenotype"])), file=terminal())
    _print_review(result.motion)
    for p in paths.values():
        print(f"  {p}", file=terminal(False))
    return 0


def _print_review(motion) -> None:
    """The capture's review in one line: doubtful stretches, identity switches, flights, levels."""
    from ..core.pipeline.trust import capture_report, report_line

    print(f"review: {report_line(capture_report(motion))}", file=terminal())


def _write_all(result, out: Path, options, progress) -> dict:
    """motion.npz, overlay, sheets and, unless --no-blender, the Blender scene and exports."""
    from ..core.pipeline.outputs import write_outputs

    paths = write_outputs(result, out, progress=progress)
    if options.export.blender:
        from ..blender.capture_scene import write_blender_outputs

        blender_paths = write_blender_outputs(
            result, out, fbx_preset=options.export.fbx_preset, progress=progress, target=options.export.target,
            bone_map=options.export.bone_map,
        )  # fmt: skip
        checks = ("checks", "side_checks")
        paths.update({k: v for k, v in blender_paths.items() if k not in checks})
        paths.update({p.stem: p for key in checks for p in blender_paths[key]})
    return paths


def run_refine_only(args: argparse.Namespace) -> int:
    """``capture --refine-only DIR``: the robust optimization again, from DIR's saved detections."""
    from ..core.pipeline.options import CaptureOptions
    from ..core.pipeline.refine_again import refine_again

    if args.video is not None or args.demo or args.options_from is not None:
        raise ValueError(
            "--refine-only DIR takes its video and options from DIR's capture: no VIDEO, --demo or --options-from"
        )
    folder = args.refine_only
    if not (folder / "motion.npz").is_file():
        raise FileNotFoundError(f"{folder}: no capture there (no motion.npz)")
    out = args.out or folder
    progress = TerminalProgress(enabled=not args.quiet)
    start = time.perf_counter()
    pins = None
    if args.pins is not None:
        from ..core.io.pins import load_pins

        pins = load_pins(args.pins)
    try:
        result = refine_again(folder, given_options(args), progress=progress, pins=pins)
        options = CaptureOptions.from_dict(result.provenance["options"])
        paths = _write_all(result, out, options, progress)
        if pins is not None:
            from ..core.io.pins import PINS_FILE, save_pins

            paths["pins"] = save_pins(Path(out) / PINS_FILE, pins)
    finally:
        progress.close()
    n = len(result.motion)
    print(
        f"refined {n} frames again in {time.perf_counter() - start:.1f} s "
        f"(optimization {result.timings.get('refine', 0.0):.1f} s); wrote:",
        file=terminal(),
    )
    _print_review(result.motion)
    for p in paths.values():
        print(f"  {p}", file=terminal(False))
    return 0
