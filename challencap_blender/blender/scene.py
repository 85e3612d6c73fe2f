"""The capture camera in Blender (intrinsics, pose, the video as background) and check renders."""

from __future__ import annotations

import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..core.model.camera import Camera, lens_from_intrinsics


def add_capture_camera(
    camera: Camera,
    matrix_world: np.ndarray,
    video: Path | None = None,
    scene_frame_start: int = 1,
    first_video_frame: int = 0,
    name: str = "CaptureCamera",
    scene=None,
):
    """A Blender camera reproducing ``camera``'s intrinsics at ``matrix_world`` (4, 4), with the
    video as its background so the capture overlays the footage in the viewport; it becomes
    the scene camera and sets the render resolution to the video's."""
    import bpy
    from mathutils import Matrix

    scene = scene or bpy.context.scene
    data = bpy.data.cameras.new(name)
    lens = lens_from_intrinsics(camera.K, camera.width, camera.height)
    data.lens, data.sensor_width, data.sensor_fit = lens["lens"], lens["sensor_width"], lens["sensor_fit"]
    data.shift_x, data.shift_y = lens["shift_x"], lens["shift_y"]
    data.clip_start, data.clip_end = 0.05, 200.0
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    obj.matrix_world = Matrix(np.asarray(matrix_world).tolist())
    scene.camera = obj
    scene.render.resolution_x, scene.render.resolution_y = camera.width, camera.height
    scene.render.resolution_percentage = 100
    aspect = lens["pixel_aspect_y_over_x"]
    scene.render.pixel_aspect_x, scene.render.pixel_aspect_y = (1.0, aspect) if aspect >= 1 else (1 / aspect, 1.0)
    if video is not None:
        clip = bpy.data.movieclips.load(str(video), check_existing=True)
        clip.frame_start = scene_frame_start - first_video_frame
        bg = data.background_images.new()
        bg.source = "MOVIE_CLIP"
        bg.clip = clip
        bg.alpha = 1.0
        data.show_background_images = True
    return obj


@contextmanager
def _render_settings(scene, settings: dict):
    """Set ``settings`` {dotted path below ``scene``: value} (e.g. 'render.engine') for the
    block; afterwards they, the render file path and the current frame are as they were."""
    paths = [*settings, "render.filepath"]

    def owner(path):
        *parents, name = path.split(".")
        obj = scene
        for part in parents:
            obj = getattr(obj, part)
        return obj, name

    saved = [getattr(*owner(path)) for path in paths]
    frame = scene.frame_current
    for path, value in settings.items():
        setattr(*owner(path), value)
    try:
        yield
    finally:
        for path, value in zip(paths, saved, strict=False):
            setattr(*owner(path), value)
        scene.frame_set(frame)


def render_check_frames(
    scene_frames: list[int], backgrounds_bgr: list[np.ndarray], out_paths: list[Path], scale: float = 0.5, scene=None
) -> list[Path]:
    """Render the scene camera (Workbench, headless) at ``scene_frames`` and composite each
    render over its video frame (BGR, full size); writes the PNGs ``out_paths``."""
    import bpy
    import cv2

    scene = scene or bpy.context.scene
    shading = scene.display.shading
    shading.light, shading.color_type = "STUDIO", "SINGLE"
    shading.single_color = (0.35, 0.75, 0.95)
    written = []
    workbench = {"render.engine": "BLENDER_WORKBENCH", "render.film_transparent": True,
                 "render.resolution_percentage": int(round(100 * scale)),
                 "render.image_settings.file_format": "PNG", "render.image_settings.color_mode": "RGBA"}  # fmt: skip
    with _render_settings(scene, workbench), tempfile.TemporaryDirectory() as tmp:
        for frame, bg, out in zip(scene_frames, backgrounds_bgr, out_paths, strict=False):
            scene.frame_set(frame)
            scene.render.filepath = str(Path(tmp) / f"r{frame}.png")
            bpy.ops.render.render(write_still=True)
            rgba = cv2.imread(scene.render.filepath, cv2.IMREAD_UNCHANGED)
            base = cv2.resize(bg, (rgba.shape[1], rgba.shape[0]), interpolation=cv2.INTER_AREA)
            alpha = rgba[..., 3:4].astype(np.float32) / 255.0 * 0.7
            comp = (rgba[..., :3] * alpha + base * (1 - alpha)).astype(np.uint8)
            cv2.imwrite(str(out), comp)
            written.append(Path(out))
    return written


#: colours of the side view: the body as in the check renders, the ground a light grey
_SIDE_BODY = (0.35, 0.75, 0.95, 1.0)
_SIDE_GROUND = (0.62, 0.62, 0.6, 1.0)


def render_side_frames(
    scene_frames: list[int], out_paths: list[Path], capture_camera, body, scale: float = 0.5, scene=None
) -> list[Path]:
    """Render the capture from 90 degrees beside ``capture_camera`` (same distance from the
    performer, who stands on Blender's ground plane near the origin), with a ground plane at
    Z = 0, so lean, depth and the feet show at a glance. ``body`` is the skinned mesh object.
    A temporary camera, plane and sky are added and removed again; writes the PNGs ``out_paths``."""
    import bpy
    from mathutils import Vector

    scene = scene or bpy.context.scene
    cam_pos = np.array(capture_camera.matrix_world.translation)
    horizontal = np.hypot(cam_pos[0], cam_pos[1])
    angle = np.arctan2(cam_pos[1], cam_pos[0]) + np.pi / 2
    height = max(float(cam_pos[2]), 1.0)
    data = bpy.data.cameras.new("SideCheck")
    data.lens, data.sensor_width, data.clip_start, data.clip_end = 30.0, 36.0, 0.05, 200.0
    cam = bpy.data.objects.new("SideCheck", data)
    scene.collection.objects.link(cam)
    cam.location = (max(horizontal, 3.0) * np.cos(angle), max(horizontal, 3.0) * np.sin(angle), height)
    direction = Vector((0.0, 0.0, 0.9)) - cam.location
    cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    mesh = bpy.data.meshes.new("SideGround")
    mesh.from_pydata([(-6, -6, 0), (6, -6, 0), (6, 6, 0), (-6, 6, 0)], [], [(0, 1, 2, 3)])
    ground = bpy.data.objects.new("SideGround", mesh)
    scene.collection.objects.link(ground)
    ground.color, body_color = _SIDE_GROUND, tuple(body.color)
    body.color = _SIDE_BODY
    world = bpy.data.worlds.new("SideSky")
    world.color = (0.8, 0.84, 0.9)  # a light sky, so the horizon and the ground read
    side = {"camera": cam, "world": world, "render.engine": "BLENDER_WORKBENCH", "render.film_transparent": False,
            "render.resolution_percentage": int(round(100 * scale)), "render.image_settings.file_format": "PNG",
            "render.image_settings.color_mode": "RGB", "display.shading.light": "STUDIO",
            "display.shading.color_type": "OBJECT"}  # fmt: skip
    written = []
    try:
        with _render_settings(scene, side):
            for frame, out in zip(scene_frames, out_paths, strict=False):
                scene.frame_set(frame)
                with tempfile.TemporaryDirectory() as tmp:
                    scene.render.filepath = str(Path(tmp) / "side.png")
                    bpy.ops.render.render(write_still=True)
                    Path(out).write_bytes(Path(scene.render.filepath).read_bytes())
                written.append(Path(out))
    finally:
        body.color = body_color
        bpy.data.worlds.remove(world)
        bpy.data.objects.remove(cam)
        bpy.data.cameras.remove(data)
        bpy.data.objects.remove(ground)
        bpy.data.meshes.remove(mesh)
    return written
