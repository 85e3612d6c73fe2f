"""A capture as a Blender scene: rigged template, baked action, capture camera over the video,
check renders, and the .blend / FBX / glTF / BVH files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.model.blender_space import (  # noqa: F401 (template_foot_height re-exported)
    motion_camera_matrix,
    support_meshes,
    template_foot_height,
)
from ..core.pipeline.capture import CaptureResult
from ..core.pipeline.options import DEFAULT_FBX_PRESET
from ..core.util.files import atomic_write
from .armature import build_rig
from .bake import bake_motion
from .export import export_bvh, export_fbx, export_gltf
from .scene import add_capture_camera, render_check_frames, render_side_frames


def build_capture_scene(result: CaptureResult, name: str | None = None, scene=None):
    """Rig, bake and camera for a capture in the current scene, and a mesh for each support
    level it stood on (a ground plane, boxes for the higher ones); returns (armature, mesh,
    camera, action). The performer stands on the lowest level at Z = 0, with gravity along -Z;
    the camera sees them as the video did."""
    import bpy

    scene = scene or bpy.context.scene
    name = name or result.video.path.stem
    motion = result.motion
    camera_matrix = motion_camera_matrix(motion, template_foot_height(result.template))
    arm, mesh = build_rig(result.template, name=name, collection=scene.collection)
    action = bake_motion(arm, motion, camera_matrix, name=name, frame_start=1, scene=scene)
    cam = add_capture_camera(
        result.camera,
        camera_matrix,
        result.video.path,
        scene_frame_start=1,
        first_video_frame=result.frames.start,
        name=f"{name}_camera",
        scene=scene,
    )
    add_support_levels(motion, camera_matrix, scene)
    return arm, mesh, cam, action


def add_support_levels(motion, camera_matrix, scene) -> list:
    """The capture's support levels (core/model/blender_space.support_meshes) as mesh objects in a
    'ChallenCap Ground' collection of ``scene``; returns them."""
    import bpy

    meshes = support_meshes(motion, camera_matrix)
    if not meshes:
        return []
    collection = bpy.data.collections.new("ChallenCap Ground")
    scene.collection.children.link(collection)
    objects = []
    for label, vertices, faces in meshes:
        data = bpy.data.meshes.new(label)
        data.from_pydata([tuple(v) for v in vertices], [], faces)
        data.update()
        obj = bpy.data.objects.new(label, data)
        obj.color = (0.55, 0.55, 0.52, 1.0)
        collection.objects.link(obj)
        objects.append(obj)
    return objects


def _atomic(path: Path, write) -> Path:
    with atomic_write(path) as tmp:
        write(tmp)
    return path


def write_blender_outputs(
    result: CaptureResult,
    out_dir: str | Path,
    fbx_preset: str = DEFAULT_FBX_PRESET,
    checks: int = 4,
    progress=None,
    target: str | None = None,
    bone_map: str = "auto",
) -> dict[str, Path]:
    """In a fresh empty scene, or with ``target`` ('SCENE.blend:ARMATURE') in that scene on the
    animator's armature (``bone_map``: blender/retarget.py): build the capture scene, render
    ``checks`` check frames of the skinned mesh over the video (check_*.png) and from beside
    the camera on the ground plane (check_side_*.png), and write capture.blend/.fbx/.glb/.bvh."""
    import bpy

    from ..core.detect.video import iter_frames

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if target:
        from .retarget import build_target_scene, open_target_armature, parse_target

        arm = open_target_armature(*parse_target(target))
        scene = bpy.context.scene
        arm, meshes, cam, action = build_target_scene(result, arm, bone_map, scene=scene)
    else:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        arm, mesh, cam, action = build_capture_scene(result, scene=scene)
        meshes = [mesh]
    T = len(result.motion)
    steps = ["checks", "blend", "fbx", "glb", "bvh"]
    report = progress or (lambda *a: None)
    report("blender", 0, len(steps))
    picks = sorted(set(np.linspace(0, T - 1, min(checks, T)).round().astype(int).tolist()))
    wanted = {result.frames[i]: i for i in picks}
    backgrounds = {}
    for index, frame in iter_frames(result.video.path, result.frames, rgb=False):
        if index in wanted:
            backgrounds[wanted[index]] = frame
        if len(backgrounds) == len(wanted):
            break
    picks = [p for p in picks if p in backgrounds and meshes]  # an armature alone shows nothing
    paths = {
        "checks": render_check_frames(
            [1 + p for p in picks],
            [backgrounds[p] for p in picks],
            [out / f"check_{result.frames[p]:05d}.png" for p in picks],
            scene=scene,
        )
    }
    paths["side_checks"] = (
        render_side_frames(
            [1 + p for p in picks],
            [out / f"check_side_{result.frames[p]:05d}.png" for p in picks],
            cam,
            meshes[0],
            scene=scene,
        )  # fmt: skip
        if meshes
        else []
    )
    report("blender", 1, len(steps))
    paths["blend"] = _atomic(
        out / "capture.blend", lambda p: bpy.ops.wm.save_as_mainfile(filepath=str(p), copy=True, check_existing=False)
    )
    report("blender", 2, len(steps))
    paths["fbx"] = _atomic(out / "capture.fbx", lambda p: export_fbx(p, arm, meshes, fbx_preset))
    report("blender", 3, len(steps))
    paths["glb"] = _atomic(out / "capture.glb", lambda p: export_gltf(p, arm, meshes))
    report("blender", 4, len(steps))
    paths["bvh"] = _atomic(out / "capture.bvh", lambda p: export_bvh(p, arm, scene.frame_start, scene.frame_end))
    report("blender", 5, len(steps))
    return paths
