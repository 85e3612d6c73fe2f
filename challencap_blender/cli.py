"""Command line: ``python -m challencap_blender capture VIDEO --out DIR`` (or ``--demo``)."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

STAGE_UNITS = {"detect": "frame", "fit": "stage", "hybrid": "pass", "refine": "iteration", "silhouettes": "step",
               "overlay": "frame", "blender": "file", "fit body": "step"}


class TerminalProgress:
    """A tqdm bar per pipeline stage on stderr: stage name, frames done / total, frames/s."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self._bar = None
        self._stage = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        if stage != self._stage:
            self.close()
            self._stage = stage
            self._bar = tqdm(total=total, desc=f"{stage:>8}", unit=STAGE_UNITS.get(stage, "it"),
                             file=sys.stderr, dynamic_ncols=True, leave=True)
        self._bar.n = done
        self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m challencap_blender",
                                     description="ChallenCap: monocular capture of challenging human motion.")
    sub = parser.add_subparsers(dest="command", required=True)
    cap = sub.add_parser("capture", help="capture a motion from a video",
                         description="Capture a 3D skeletal motion from one RGB video.")
    cap.add_argument("video", nargs="?", type=Path, help="input video (any format OpenCV reads)")
    cap.add_argument("--demo", action="store_true",
                     help="use the built-in demo clip (pose2sim Demo_SinglePerson cam01, calibrated)")
    cap.add_argument("--out", type=Path, required=True, help="output folder (created if missing)")
    cap.add_argument("--template", default="anny", help="'anny' (default body) or a saved template .npz")
    cam = cap.add_mutually_exclusive_group()
    cam.add_argument("--fov", type=float, metavar="DEG", help="horizontal field of view of the image width")
    cam.add_argument("--focal-mm", type=float, metavar="F", help="lens focal length in mm (with --sensor-mm)")
    cam.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="calibrated intrinsics in pixels")
    cap.add_argument("--sensor-mm", type=float, metavar="S",
                     help="sensor width in mm, spanning the longer image side (Blender's AUTO fit)")
    cap.add_argument("--frames", metavar="A:B", help="frame range, Python slice style (B exclusive)")
    cap.add_argument("--keypoints", type=Path, metavar="OPENPOSE_DIR",
                     help="use OpenPose BODY_25 JSON files instead of running mediapipe")
    cap.add_argument("--stages", default="init,hybrid,refine", metavar="LIST",
                     help="stages to run, comma-separated: init (initial fit, always), hybrid (HybridNet), "
                          "refine (robust optimization against keypoints and silhouettes); default all")
    cap.add_argument("--no-silhouettes", action="store_true",
                     help="refine without the silhouette term (no person masks are computed)")
    cap.add_argument("--weights", type=Path, metavar="PT",
                     help="HybridNet weights (default: the shipped model)")
    cap.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where HybridNet runs (default cpu)")
    cap.add_argument("--fbx-preset", choices=("unity", "unreal"), default="unity",
                     help="axes and scale of capture.fbx (default: unity)")
    cap.add_argument("--no-blender", action="store_true",
                     help="skip the Blender scene, check renders and FBX/glTF/BVH exports")
    cap.add_argument("--quiet", action="store_true", help="no progress bars")

    tr = sub.add_parser("train", help="train HybridNet on synthetic multi-modal takes",
                        description="Build the synthetic takes (cached) and train HybridNet's generator "
                                    "and motion discriminator.")
    tr.add_argument("--config", type=Path, default=None, help="TOML config (default: challencap_blender/training/configs/hybridnet.toml)")
    tr.add_argument("--out", type=Path, required=True, help="weights file to write (.pt)")
    tr.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    tr.add_argument("--workers", type=int, default=2, help="processes synthesizing takes (default 2)")
    tr.add_argument("--resume", action="store_true", help="continue from OUT.ckpt if it exists")
    tr.add_argument("--quiet", action="store_true", help="no progress bars")
    bake = sub.add_parser("bake", help="batch: capture every take of a jobs file into .blend/.fbx/.glb/.bvh",
                          description="Headless batch capture (challencap_blender/batch.py documents the jobs file).")
    bake.add_argument("--jobs", type=Path, required=True, help="the jobs file (TOML)")
    bake.add_argument("--workers", type=int, default=None, help="takes at once, each in its own process")
    bake.add_argument("--limit", type=int, default=None, help="capture at most N takes this run")
    bake.add_argument("--force", action="store_true", help="redo takes that are already done")
    rig = sub.add_parser("rig", help="rig a scan: fit the anny body and transfer its skin weights",
                         description="Rig a scanned template (OBJ, PLY, glTF/GLB, STL, OFF or FBX) "
                                     "to the capture skeleton.")
    rig.add_argument("scan", type=Path, help="the scan mesh")
    rig.add_argument("--out", type=Path, required=True, help="rig file to write (.npz)")
    rig.add_argument("--units", choices=("m", "cm", "mm"), help="scan units (default: detected from its size)")
    rig.add_argument("--up", choices=("y", "z", "-y", "-z", "x", "-x"),
                     help="the scan's up axis (default: the longer of y and z)")
    rig.add_argument("--max-influences", type=int, default=None, metavar="N",
                     help="keep at most N weights per vertex (e.g. 4 for game engines)")
    rig.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def run_rig(args: argparse.Namespace) -> int:
    from .rigging.rig import load_any_scan, rig_scan
    from .rigging.transfer import TransferOptions

    if args.out.suffix != ".npz":
        raise ValueError(f"--out must be a .npz file, got {args.out}")
    if args.max_influences is not None and not 1 <= args.max_influences <= 15:
        raise ValueError("--max-influences must be between 1 and 15")
    progress = TerminalProgress(enabled=not args.quiet)
    start = time.perf_counter()
    try:
        scan = load_any_scan(args.scan, args.units, args.up)
        for note in scan.notes:
            print(f"{args.scan.name}: {note}", file=sys.stderr)
        rig = rig_scan(scan, transfer=TransferOptions(max_influences=args.max_influences), progress=progress)
    except KeyboardInterrupt:
        progress.close()
        print("cancelled: nothing was written", file=sys.stderr)
        return 130
    finally:
        progress.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rig.save(args.out)
    r = rig.report
    print(f"rigged {args.scan.name} ({r['vertices']} vertices) in {time.perf_counter() - start:.1f} s: "
          f"body fit {1000 * r['scan_to_body_mean_m']:.1f} mm mean, {100 * r['accepted_fraction']:.0f}% of "
          f"vertices weighted directly, the rest inpainted; wrote {args.out}", file=sys.stderr)
    return 0


def run_train(args: argparse.Namespace) -> int:
    from .training.dataset import load_or_build
    from .training.train import DEFAULT_CONFIG, _bar, load_config, train

    config = load_config(args.config or DEFAULT_CONFIG)
    start = time.perf_counter()
    data = load_or_build("train", config.data, workers=args.workers, progress=_bar("takes", not args.quiet))
    print(f"{len(data)} training takes, {data.offsets[-1]} frames, {len(data.markers)} marker frames "
          f"({time.perf_counter() - start:.0f} s)", file=sys.stderr)
    try:
        out = train(config, args.out, device=args.device, resume=args.resume, data=data, progress=not args.quiet,
                    log=lambda m: print(m, file=sys.stderr))
    except KeyboardInterrupt:
        print(f"interrupted: the last finished epoch is in {args.out}.ckpt (continue with --resume)", file=sys.stderr)
        return 130
    print(f"trained in {time.perf_counter() - start:.0f} s; wrote {out}", file=sys.stderr)
    return 0


def run_capture(args: argparse.Namespace) -> int:
    from .core.pipeline import CaptureCancelled, CaptureOptions, capture, demo_clip, write_outputs

    if args.demo == (args.video is not None):
        raise ValueError("give a VIDEO or --demo (not both)")
    if args.sensor_mm is not None and args.focal_mm is None:
        raise ValueError("--sensor-mm needs --focal-mm")
    calibrated = None
    video = args.video
    if args.demo:
        video, calibrated = demo_clip()
    options = CaptureOptions(template=args.template, fov_deg=args.fov, focal_mm=args.focal_mm,
                             sensor_mm=args.sensor_mm if args.focal_mm is not None else None,
                             intrinsics=args.intrinsics, frames=args.frames,
                             keypoints_dir=str(args.keypoints) if args.keypoints else None,
                             stages=args.stages, silhouettes=not args.no_silhouettes,
                             weights=str(args.weights) if args.weights else None, device=args.device)
    if args.focal_mm is not None and args.sensor_mm is None:
        options.sensor_mm = 36.0  # Blender's default sensor width
    progress = TerminalProgress(enabled=not args.quiet)
    start = time.perf_counter()
    try:
        result = capture(video, options, progress=progress, calibrated_camera=calibrated)
        paths = write_outputs(result, args.out, progress=progress)
        if not args.no_blender:
            from .blender.capture_scene import write_blender_outputs

            blender_paths = write_blender_outputs(result, args.out, fbx_preset=args.fbx_preset, progress=progress)
            paths.update({k: v for k, v in blender_paths.items() if k != "checks"})
            paths.update({p.stem: p for p in blender_paths["checks"]})
    except (KeyboardInterrupt, CaptureCancelled):
        progress.close()
        print("cancelled: nothing new was written", file=sys.stderr)
        return 130
    finally:
        progress.close()
    t = result.timings
    n = len(result.motion)
    print(f"captured {n} frames of {video.name} in {time.perf_counter() - start:.1f} s "
          f"(fit {1000 * t['fit'] / n:.1f} ms/frame); wrote:", file=sys.stderr)
    for p in paths.values():
        print(f"  {p}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "capture":
            return run_capture(args)
        if args.command == "rig":
            return run_rig(args)
        if args.command == "train":
            return run_train(args)
        if args.command == "bake":
            from .batch import main as bake_main

            return bake_main(["--jobs", str(args.jobs)] + (["--workers", str(args.workers)] if args.workers else [])
                             + (["--limit", str(args.limit)] if args.limit is not None else [])
                             + (["--force"] if args.force else []))
    except (FileNotFoundError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command}")
    return 2
