"""FBX mocap (a MotionBuilder, Mixamo or Rokoko library) as BVH for the reference sessions, by
Blender's own FBX importer and BVH exporter. The session build (training/sessions.py) reads the
BVH written for each FBX file; the FBX itself needs Blender, which the pure packages never
import.

In a process of its own (the CLI with the bpy module, ``blender -b``) the conversion runs there,
in an emptied scene; inside Blender's window it runs in a background Blender of the same binary,
so the artist's scene is never touched.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from ..references.session import find_session

#: how long one FBX file's conversion in a background Blender may take (s)
CONVERT_TIMEOUT_S = 600


def fbx_to_bvh(fbx: str | Path, out: str | Path) -> Path:
    """Write ``fbx``'s animated armature (the one with the most bones) as BVH ``out`` over its
    action's frames, in this process: the scene is emptied first. ValueError naming the file
    where it is no FBX Blender reads or holds no animated armature."""
    import bpy

    from .export import export_bvh

    fbx, out = Path(fbx), Path(out)
    if not fbx.is_file():
        raise FileNotFoundError(f"{fbx}: no such FBX file")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    try:
        bpy.ops.import_scene.fbx(filepath=str(fbx))
    except RuntimeError as exc:  # the importer's own report ("ASCII FBX files are not supported", ...)
        raise ValueError(f"{fbx}: Blender cannot read this FBX file ({str(exc).strip().splitlines()[-1]})") from None
    animated = [o for o in bpy.context.scene.objects
                if o.type == "ARMATURE" and o.animation_data and o.animation_data.action]  # fmt: skip
    if not animated:
        raise ValueError(f"{fbx}: no animated armature (mocap in FBX is a skeleton with an animation)")
    arm = max(animated, key=lambda o: len(o.data.bones))
    start, end = (int(round(v)) for v in arm.animation_data.action.frame_range)
    _object_motion_onto_bones(arm, start, end)
    out.parent.mkdir(parents=True, exist_ok=True)
    return export_bvh(out, arm, start, end)


def _object_motion_onto_bones(arm, start: int, end: int) -> None:
    """Where the armature object itself moves (BVH keeps only the bones' motion), its motion is
    keyed onto the bones instead: each bone keeps its world pose on every frame, the object stays
    where it is on the first frame."""
    import bpy
    import numpy as np

    scene = bpy.context.scene
    frames = range(start, end + 1)
    bones = list(arm.pose.bones)  # parents before children (Blender's order)
    placements, poses = [], []
    for f in frames:
        scene.frame_set(f)
        placements.append(arm.matrix_world.copy())
        poses.append([placements[-1] @ b.matrix for b in bones])
    if all(np.allclose(m, placements[0], atol=1e-6) for m in placements):
        return
    rotation = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}
    arm.animation_data.action = bpy.data.actions.new(f"{arm.animation_data.action.name}-bones")  # the bones' keys
    arm.matrix_world = placements[0]
    inverse = placements[0].inverted()
    for f, pose in zip(frames, poses, strict=True):
        scene.frame_set(f)
        for bone, world in zip(bones, pose, strict=True):
            bone.matrix = inverse @ world
            bpy.context.view_layer.update()  # the children's pose follows this bone's
            bone.keyframe_insert("location", frame=f)
            bone.keyframe_insert(rotation.get(bone.rotation_mode, "rotation_euler"), frame=f)
            bone.keyframe_insert("scale", frame=f)


def convert_session_fbx(folder: str | Path, into: str | Path, in_background: bool) -> dict[str, str]:
    """Every FBX mocap file of the session ``folder`` converted to BVH in ``into``:
    {fbx path: bvh path} for the session build. ``in_background``: in a background Blender (as
    the panel does, whose Blender holds the artist's scene) rather than in this process (the CLI)."""
    session = find_session(folder)
    fbx_files = [p for p in session.mocap if p.suffix.lower() == ".fbx"]
    converted = {}
    for k, fbx in enumerate(fbx_files):
        out = Path(into) / f"{k:02d}-{fbx.stem}.bvh"
        if in_background:
            _convert_in_background(fbx, out)
        else:
            fbx_to_bvh(fbx, out)
        converted[str(fbx)] = str(out)
    return converted


def _convert_in_background(fbx: Path, out: Path) -> None:
    """fbx_to_bvh in ``blender -b`` of this Blender's binary; its one-line error raised here."""
    import bpy

    package_parent = Path(__file__).resolve().parents[2]
    script = (f"import sys; sys.path.insert(0, {str(package_parent)!r})\n"
              "from challencap_blender.blender.mocap_fbx import fbx_to_bvh\n"
              "try:\n"
              f"    fbx_to_bvh({str(fbx)!r}, {str(out)!r})\n"
              "except (ValueError, FileNotFoundError) as exc:\n"
              "    print('CHALLENCAP-ERROR', exc); sys.exit(3)\n")  # fmt: skip
    if bpy.app.binary_path:  # a Blender
        command = [bpy.app.binary_path, "-b", "--factory-startup", "--python-expr", script]
    else:  # the bpy module: another Python of it
        command = [sys.executable, "-c", script]
    done = subprocess.run(command, capture_output=True, text=True, timeout=CONVERT_TIMEOUT_S)
    said = [line.split("CHALLENCAP-ERROR ", 1)[1] for line in done.stdout.splitlines() if "CHALLENCAP-ERROR " in line]
    if said:
        raise ValueError(said[-1])
    if done.returncode != 0 or not out.is_file():
        raise ValueError(f"{fbx}: the background Blender could not convert it (exit {done.returncode})")
