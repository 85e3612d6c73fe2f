"""``retarget``: a capture's motion.npz baked onto an armature of a .blend."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..core.pipeline.options import DEFAULT_FBX_PRESET, FBX_PRESETS
from ..core.util.console import terminal
from .flags import add_option_flags, options_from_args


def add_parser(sub) -> None:
    """The ``retarget`` command's arguments."""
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
    ret.add_argument("--fbx-preset", choices=tuple(FBX_PRESETS), default=DEFAULT_FBX_PRESET, help="axes of the FBX")
    ret.add_argument("--glb", type=Path, help="also export to this binary glTF")
    ret.add_argument("--bvh", type=Path, help="also export the armature's motion to this BVH")
    ret.add_argument("--save-map", type=Path, metavar="MAP_JSON", help="write the bone map used, to edit and reuse")
    ret.add_argument("--name", help="the new action's name (default: the motion's folder name)")


def run(args: argparse.Namespace) -> int:
    import bpy

    from ..blender.export import export_bvh, export_fbx, export_gltf, skinned_meshes
    from ..blender.retarget import open_target_armature, retarget_motion
    from ..core.io.motion import Motion
    from ..core.util.files import atomic_write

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
        file=terminal(),
    )
    for path, _ in writes:
        print(f"  {path}", file=terminal(False))
    if args.save_map:
        print(f"  {args.save_map}", file=terminal(False))
    return 0
