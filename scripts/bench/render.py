#!/usr/bin/env python
"""Rendering synthetic takes for the real detector: frames/s of skinning + rendering, of
mediapipe's detection on the renders (keypoints only, and with segmentation, as capture runs
it), and of the two together, on one cartwheel take at the sizes mediapipe sees well.

    .venv/bin/python -m scripts.bench.render [--frames 60] [--sizes 720x405,1280x720]

The renderer is core.render.raster (a vectorized numpy z-buffer) + references.render (regions,
shading, background, blur, noise): no bpy. Blender's Workbench through bpy, the alternative
measured when the renderer was chosen, is timed once per size for comparison (``--no-bpy``
skips it)."""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from challencap_blender.core.detect.keypoints import PoseDetector
from challencap_blender.references.deepmimic import load_clip, to_capture_joints
from challencap_blender.references.synth import SynthCamera, SynthOptions, synthesize
from scripts.bench.harness import add_frames, recorded


def workbench_seconds(film, frames: int) -> float:
    """Seconds a frame through Blender's Workbench (bpy) for the same posed mesh and camera."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    w, h = film.options.camera.size
    mesh = bpy.data.meshes.new("body")
    vertices = film.template.skin(film.quats[0], film.root_t[0])
    mesh.from_pydata((vertices * [1, -1, -1]).tolist(), [], film.template.faces.tolist())  # OpenCV -> Blender camera
    obj = bpy.data.objects.new("body", mesh)
    scene.collection.objects.link(obj)
    cam_data = bpy.data.cameras.new("cam")
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.lens = cam_data.sensor_width * film.K[0, 0] / w
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = w, h, 100
    with tempfile.TemporaryDirectory() as tmp:
        scene.render.filepath = str(Path(tmp) / "f.png")
        bpy.ops.render.render(write_still=True)  # warm-up
        start = time.perf_counter()
        for i in range(frames):
            mesh.vertices.foreach_set("co", (film.template.skin(film.quats[i], film.root_t[i]) * [1, -1, -1]).ravel())
            mesh.update()
            bpy.ops.render.render(write_still=True)
        return (time.perf_counter() - start) / frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_frames(parser, 60)
    parser.add_argument("--sizes", default="720x405,405x720,1280x720")
    parser.add_argument("--no-bpy", action="store_true", help="skip the Workbench comparison")
    args = parser.parse_args()
    clip = load_clip("cartwheel")
    joints = to_capture_joints(clip)
    print(f"cartwheel take, {args.frames} frames; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}")  # fmt: skip
    print()
    print("| size | skin + render (ms) | detect, keypoints (ms) | detect + masks (ms) | render + detect + masks "
          "(frames/s) | Workbench via bpy (ms) |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|")
    for size in args.sizes.split(","):
        w, h = (int(v) for v in size.split("x"))
        film = synthesize(joints, np.ones(joints.shape[:2]), clip.fps,
                          SynthOptions(frames=f"0:{args.frames * 2 + 2}", camera=SynthCamera(size=(w, h))))  # fmt: skip
        n = min(args.frames, len(film.quats))
        start = time.perf_counter()
        images = [image for _, image, _ in film][:n]
        render = (time.perf_counter() - start) / len(film.quats)
        rates = {}
        for segmentation in (False, True):
            with PoseDetector(segmentation=segmentation) as detector:
                detector.detect(images[0])
                start = time.perf_counter()
                for image in images:
                    detector.detect(image)
                rates[segmentation] = (time.perf_counter() - start) / len(images)
        bench = "-" if args.no_bpy else f"{1000 * workbench_seconds(film, min(n, 10)):.0f}"
        print(f"| {w}x{h} | {1000 * render:.1f} | {1000 * rates[False]:.1f} | {1000 * rates[True]:.1f} | "
              f"{1 / (render + rates[True]):.1f} | {bench} |")  # fmt: skip


if __name__ == "__main__":
    with recorded("render"):
        main()
