"""Command line: ``python -m challencap_blender capture VIDEO --out DIR`` (or ``--demo``)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .batch import add_engine_arguments
from .core.util.progress import Cancelled, TerminalProgress


def add_option_flags(parser: argparse.ArgumentParser, only: tuple[str, ...] | None = None) -> None:
    """One flag per capture option, generated from the schema (core/options.py), grouped as the
    schema groups them. Every flag defaults to 'not given', so only what the user typed overrides
    the defaults or ``--options-from``; values are checked by the schema, not by argparse."""
    from .core.pipeline.options import CaptureOptions, option_leaves
    from .core.util.schema import groups

    titles = {name: g["help"] for name, g in groups(CaptureOptions).items()}
    arg_groups = {"": parser.add_argument_group("capture options")}
    for leaf in option_leaves():
        if only is not None and leaf.key not in only:
            continue
        if leaf.group not in arg_groups:
            arg_groups[leaf.group] = parser.add_argument_group(f"{leaf.group} options", titles[leaf.group])
        flag = leaf.meta["flag"] or "--" + leaf.key.replace("_", "-")
        shown = leaf.default if not isinstance(leaf.default, tuple) else ",".join(leaf.default)
        help_text = f"{leaf.help} (default: {'none' if shown is None else shown})".replace(
            "%", "%%"
        )  # argparse formats it
        kwargs = dict(dest=leaf.key, default=argparse.SUPPRESS, help=help_text)
        if leaf.kind == "bool":
            arg_groups[leaf.group].add_argument(flag, action=argparse.BooleanOptionalAction, **kwargs)
        else:
            if leaf.meta["choices"] is not None and leaf.kind != "strs":
                kwargs["choices"] = leaf.meta["choices"]
            kwargs["metavar"] = leaf.meta["metavar"] or ("N" if leaf.kind in ("int", "float") else None)
            if kwargs["metavar"] is None:
                kwargs.pop("metavar")
            arg_groups[leaf.group].add_argument(flag, **kwargs)


def options_from_args(args: argparse.Namespace, base=None):
    """CaptureOptions from ``base`` (default: the defaults) and the option flags given on the
    command line."""
    from .core.pipeline.options import CaptureOptions

    return CaptureOptions.from_dict(given_options(args), base=base)


def given_options(args: argparse.Namespace) -> dict:
    """{key: value} of the option flags given on the command line (the others are absent)."""
    from .core.pipeline.options import option_leaves

    return {leaf.key: getattr(args, leaf.key) for leaf in option_leaves() if hasattr(args, leaf.key)}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m challencap_blender", description="ChallenCap: monocular capture of challenging human motion."
    )
    sub = parser.add_subparsers(dest="command", required=True)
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
    bake = sub.add_parser(
        "bake",
        help="batch: capture every take of a jobs file into .blend/.fbx/.glb/.bvh",
        description="Headless batch capture (challencap_blender/batch.py documents the jobs file).",
    )
    bake.add_argument("--jobs", type=Path, required=True, help="the jobs file (TOML)")
    bake.add_argument("--workers", type=int, default=None, help="takes at once, each in its own process")
    bake.add_argument("--limit", type=int, default=None, help="capture at most N takes this run")
    bake.add_argument("--force", action="store_true", help="redo takes that are already done")
    add_engine_arguments(bake)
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
        metavar="DIST,HEIGHT,FOV",
        help="camera distance (m; 'auto'), lens height (m), horizontal fov (deg); default auto,1.2,60",
    )
    syn.add_argument("--size", default="1280x720", metavar="WxH", help="video size in px (default 1280x720)")
    syn.add_argument("--seed", type=int, default=0, help="seed of the look: clothes, light, background, blur, noise")
    syn.add_argument("--quiet", action="store_true", help="no progress bars")
    ret = sub.add_parser(
        "retarget",
        help="bake a capture's motion.npz onto an armature of a .blend (Rigify, Mixamo, UE, ours)",
        description="Retarget a motion.npz onto an animator's armature, bone by bone in world space "
        "(blender/retarget.py), as a new action (the old one stashed); save the scene and export it.",
    )
    ret.add_argument("motion", type=Path, help="a capture's motion.npz")
    ret.add_argument("--blend", type=Path, required=True, help="the .blend holding the character")
    ret.add_argument("--armature", required=True, help="the armature object's name in it")
    add_option_flags(ret, only=("bone_map",))
    ret.add_argument("--out", type=Path, required=True, help="the .blend to write (the scene with the new action)")
    ret.add_argument("--fbx", type=Path, help="also export the armature and its meshes to this FBX")
    ret.add_argument("--fbx-preset", choices=("unity", "unreal"), default="unity", help="axes of the FBX")
    ret.add_argument("--glb", type=Path, help="also export to this binary glTF")
    ret.add_argument("--bvh", type=Path, help="also export the armature's motion to this BVH")
    ret.add_argument("--save-map", type=Path, metavar="MAP_JSON", help="write the bone map used, to edit and reuse")
    ret.add_argument("--name", help="the new action's name (default: the motion's folder name)")
    rig = sub.add_parser(
        "rig",
        help="rig a scan: fit the anny body and transfer its skin weights",
        description="Rig a scanned template (OBJ, PLY, glTF/GLB, STL, OFF or FBX) to the capture skeleton.",
    )
    rig.add_argument("scan", type=Path, help="the scan mesh")
    rig.add_argument("--out", type=Path, required=True, help="rig file to write (.npz)")
    rig.add_argument("--units", choices=("m", "cm", "mm"), help="scan units (default: detected from its size)")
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
        from .blender.scan_import import scan_readers

        scan = load_any_scan(args.scan, args.units, args.up, readers=scan_readers())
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
    print(
        f"rigged {args.scan.name} ({r['vertices']} vertices) in {time.perf_counter() - start:.1f} s: "
        f"body fit {1000 * r['scan_to_body_mean_m']:.1f} mm mean, {100 * r['accepted_fraction']:.0f}% of "
        f"vertices weighted directly, the rest inpainted; wrote {args.out}",
        file=sys.stderr,
    )
    return 0


def run_retarget(args: argparse.Namespace) -> int:
    import bpy

    from .blender.export import export_bvh, export_fbx, export_gltf, skinned_meshes
    from .blender.retarget import open_target_armature, retarget_motion
    from .core.io.motion import Motion
    from .core.util.files import atomic_write

    if args.out.suffix != ".blend":
        raise ValueError(f"--out must be a .blend file, got {args.out}")
    bone_map = options_from_args(args).export.bone_map
    motion = Motion.load(args.motion)
    start = time.perf_counter()
    arm = open_target_armature(args.blend, args.armature)
    name = args.name or args.motion.resolve().parent.name
    action, keys, used = retarget_motion(arm, motion, bone_map, name=name)
    seconds = time.perf_counter() - start
    meshes = skinned_meshes(arm)
    scene = bpy.context.scene
    args.out.parent.mkdir(parents=True, exist_ok=True)
    writes = [(args.out, lambda p: bpy.ops.wm.save_as_mainfile(filepath=str(p), copy=True, check_existing=False))]
    if args.fbx:
        writes.append((args.fbx, lambda p: export_fbx(p, arm, meshes, args.fbx_preset)))
    if args.glb:
        writes.append((args.glb, lambda p: export_gltf(p, arm, meshes)))
    if args.bvh:
        writes.append((args.bvh, lambda p: export_bvh(p, arm, scene.frame_start, scene.frame_end)))
    for path, write in writes:
        with atomic_write(path) as tmp:
            write(tmp)
    if args.save_map:
        used.save(args.save_map)
    missing = f"; bones the map names that {arm.name} lacks: {', '.join(used.missing)}" if used.missing else ""
    print(
        f"baked {len(motion)} frames onto {arm.name} ({used.name} map, {len(keys.bones)} bones, root motion on "
        f"{keys.root} x {keys.scale:.2f}) as action {action.name} in {seconds:.1f} s{missing}; wrote:",
        file=sys.stderr,
    )
    for path, _ in writes:
        print(f"  {path}")
    if args.save_map:
        print(f"  {args.save_map}")
    return 0


def run_synth(args: argparse.Namespace) -> int:
    from .references.synth import SynthOptions, load_source, parse_body, parse_camera, synthesize, write_synth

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
        seed=args.seed,
    )  # fmt: skip
    joints, conf, fps, name = load_source(args.clip, args.bvh)
    progress = TerminalProgress(enabled=not args.quiet)
    start = time.perf_counter()
    try:  # a cancel (Ctrl-C) reaches main(), which says so and exits 130
        film = synthesize(joints, conf, fps, options, progress)
        paths = write_synth(film, args.out)
    finally:
        progress.close()
    seconds = time.perf_counter() - start
    print(f"filmed {name}: {len(film.quats)} frames at {options.fps:g} fps in {seconds:.1f} s; wrote:", file=sys.stderr)
    for p in paths.values():
        print(f"  {p}")
    return 0


def run_train(args: argparse.Namespace) -> int:
    from .training.dataset import load_or_build
    from .training.train import DEFAULT_CONFIG, load_config, train

    config = load_config(args.config or DEFAULT_CONFIG)
    start = time.perf_counter()
    bar = TerminalProgress(enabled=not args.quiet)
    data = load_or_build("train", config.data, workers=args.workers, progress=bar.stage("takes"))
    bar.close()
    print(
        f"{len(data)} training takes, {data.offsets[-1]} frames, {len(data.markers)} marker frames "
        f"({time.perf_counter() - start:.0f} s)",
        file=sys.stderr,
    )
    try:
        out = train(
            config,
            args.out,
            device=args.device,
            resume=args.resume,
            data=data,
            progress=not args.quiet,
            log=lambda m: print(m, file=sys.stderr),
            cache_init_fits=True,  # the set is the config's own
            ddp=args.ddp,
        )
    except KeyboardInterrupt:
        print(f"interrupted: the last finished epoch is in {args.out}.ckpt (continue with --resume)", file=sys.stderr)
        return 130
    print(f"trained in {time.perf_counter() - start:.0f} s; wrote {out}", file=sys.stderr)
    return 0


def run_capture(args: argparse.Namespace) -> int:
    """``capture``: the output folder checked first (and removed again if the run fails while
    it is still empty), then the capture; ``--refine-only`` goes to run_refine_only."""
    if args.refine_only is not None:
        return run_refine_only(args)
    if args.out is None:
        raise ValueError("give --out DIR, the folder to write the capture into")
    from .core.io.checkpoints import Checkpoints
    from .core.util.files import check_output_folder, remove_if_empty

    created = check_output_folder(args.out)  # before any work, not after it
    checkpoints = Checkpoints.in_output(args.out, resume=args.resume)
    if args.resume and not checkpoints.stages():
        raise ValueError(
            f"{args.out}: nothing to resume (no stages of an interrupted capture there); run it without --resume"
        )
    try:
        code = _run_capture(args, checkpoints)
    except (ValueError, FileNotFoundError):  # a bad input: nothing of the run is kept
        checkpoints.clear()
        if created:
            remove_if_empty(args.out)
        raise
    except BaseException as exc:  # a cancel or a crash: the finished stages stay for --resume
        if checkpoints.stages():
            what = "cancelled" if isinstance(exc, (KeyboardInterrupt, Cancelled)) else "stopped"
            print(
                f"{what}: the stages it finished are kept in {checkpoints.folder}; "
                "the same command with --resume continues from there",
                file=sys.stderr,
            )
            if what == "cancelled":
                return 130
        elif created:
            remove_if_empty(args.out)
        raise
    checkpoints.clear()  # every output is written: the checkpoints have served
    return code


def _run_capture(args: argparse.Namespace, checkpoints) -> int:
    from .core.pipeline.capture import capture
    from .core.pipeline.demo import demo_clip
    from .core.pipeline.options import CaptureOptions, load_provenance
    from .templates import template_resolver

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
    calibrated = None
    if demo:
        video, calibrated = demo_clip()
    progress = TerminalProgress(enabled=not args.quiet)
    start = time.perf_counter()
    try:
        from .blender.scan_import import scan_readers

        resolver = template_resolver(options.body.phenotype(), scan_readers(), progress)
        result = capture(
            video, options, progress=progress, calibrated_camera=calibrated, resolve_template=resolver,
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
        file=sys.stderr,
    )
    if checkpoints.loaded:
        chunks = sum(s.startswith("detect-") for s in checkpoints.loaded)
        names = {"fit": "initial fit", "hybrid": "HybridNet", "shape": "body fit", "refine": "optimization"}
        taken = [names.get(s, s) for s in checkpoints.loaded if not s.startswith("detect-")]
        taken = ([f"{chunks} detection chunk{'s' if chunks > 1 else ''}"] if chunks else []) + taken
        print(f"resumed: {', '.join(taken)} taken from the interrupted run", file=sys.stderr)
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if "template_phenotype" in result.motion.extras:
        from .core.fit.shape import body_summary

        print(body_summary(str(result.motion.extras["template_phenotype"])), file=sys.stderr)
    for p in paths.values():
        print(f"  {p}")
    return 0


def _write_all(result, out: Path, options, progress) -> dict:
    """motion.npz, overlay, sheets and, unless --no-blender, the Blender scene and exports."""
    from .core.pipeline.outputs import write_outputs

    paths = write_outputs(result, out, progress=progress)
    if options.export.blender:
        from .blender.capture_scene import write_blender_outputs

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
    from .core.pipeline.options import CaptureOptions
    from .core.pipeline.refine_again import refine_again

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
    try:
        result = refine_again(folder, given_options(args), progress=progress)
        options = CaptureOptions.from_dict(result.provenance["options"])
        paths = _write_all(result, out, options, progress)
    finally:
        progress.close()
    n = len(result.motion)
    print(
        f"refined {n} frames again in {time.perf_counter() - start:.1f} s "
        f"(optimization {result.timings.get('refine', 0.0):.1f} s); wrote:",
        file=sys.stderr,
    )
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
        if args.command == "retarget":
            return run_retarget(args)
        if args.command == "synth":
            return run_synth(args)
        if args.command == "train":
            return run_train(args)
        if args.command == "bake":
            from .batch import main as bake_main

            return bake_main(
                ["--jobs", str(args.jobs)]
                + (["--workers", str(args.workers)] if args.workers else [])
                + (["--limit", str(args.limit)] if args.limit is not None else [])
                + (["--force"] if args.force else [])
                + ["--engine", args.engine]
                + (["--address", args.address] if args.address else [])
            )
    except (KeyboardInterrupt, Cancelled):  # the run's finally closed its bars; its outputs are atomic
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
    parser.error(f"unknown command {args.command}")
    return 2
