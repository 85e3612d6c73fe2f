#!/usr/bin/env python
"""Render a rigged scan in two strongly bent poses (Workbench, headless) to check the skinning
by eye: elbows, knees, hips and shoulders folded, a twisting spine - no candy-wrapper, no torn
cloth.

    .venv/bin/python -m scripts.bench.render_rig_check --out check.png [--rig RIG.npz]

Without --rig a synthetic clothed, voxel-remeshed scan is made and rigged first."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from scripts.bench.harness import add_out

POSES = {
    "crouch, arms folded": {
        "spine.x": 0.5,
        "l_shoulder.x": -1.4,
        "r_shoulder.x": -1.4,
        "l_elbow.hinge": 2.3,
        "r_elbow.hinge": 2.3,
        "l_hip.x": -1.6,
        "r_hip.x": -1.6,
        "l_knee.hinge": 2.2,
        "r_knee.hinge": 2.2,
    },
    "kick, twist": {
        "spine.y": 0.6,
        "spine.z": 0.3,
        "l_shoulder.z": 2.2,
        "r_shoulder.y": 1.2,
        "r_elbow.hinge": 1.8,
        "l_hip.x": -1.9,
        "l_knee.hinge": 0.4,
        "r_knee.hinge": 1.2,
        "r_hip.z": 0.6,
        "neck.y": 0.5,
    },
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_out(parser)
    parser.add_argument("--rig", type=Path)
    args = parser.parse_args()
    import bpy
    import cv2
    from mathutils import Vector

    from challencap_blender.blender.armature import BONES, bone_rest_rotations, build_rig
    from challencap_blender.core.model.blender_space import BODY_TO_BLENDER, bone_space_quats
    from challencap_blender.core.model.camera import CV_TO_BLENDER_CAMERA
    from challencap_blender.core.model.skeleton import DOF_NAMES, NUM_DOF
    from challencap_blender.rigging.rig import RiggedScan, rig_scan

    if args.rig:
        rig = RiggedScan.load(args.rig)
    else:
        from challencap_blender.rigging.scan import normalize_scan
        from tests.support.synthetic_scans import make_scan

        s = make_scan(
            dict(gender=0.4, age=0.5, muscle=0.5, weight=0.6, height=0.5, proportions=0.5),
            "A",
            voxel_size=0.008,
            cloth=0.015,
            noise=0.001,
        )
        rig = rig_scan(normalize_scan(s.vertices, s.faces, units="m", up="z"))
    template = rig.template()
    tiles = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, pose in POSES.items():
            bpy.ops.wm.read_factory_settings(use_empty=True)
            scene = bpy.context.scene
            arm, mesh = build_rig(template)
            theta = np.zeros(NUM_DOF)
            for name, value in pose.items():
                theta[DOF_NAMES.index(name)] = value
            quats = template.skeleton.angles_to_quats(theta, np.zeros(3))
            # a "camera" whose frame is the body frame: the root stays upright, facing -Y
            body_camera = np.eye(4)
            body_camera[:3, :3] = BODY_TO_BLENDER @ CV_TO_BLENDER_CAMERA
            local = bone_space_quats(quats[None], bone_rest_rotations(arm), body_camera)[0]
            for j, bone in enumerate(BONES):
                pb = arm.pose.bones[bone]
                pb.rotation_mode = "QUATERNION"
                pb.rotation_quaternion = local[j]
            scene.render.engine = "BLENDER_WORKBENCH"
            scene.display.shading.light = "STUDIO"
            scene.display.shading.color_type = "SINGLE"
            scene.render.resolution_x, scene.render.resolution_y = 480, 640
            cam_data = bpy.data.cameras.new("cam")
            cam = bpy.data.objects.new("cam", cam_data)
            scene.collection.objects.link(cam)
            scene.camera = cam
            centre = Vector(template.joints[0] @ BODY_TO_BLENDER.T)
            for view, direction in (("front", Vector((0.3, -1, 0.15))), ("side", Vector((1, -0.2, 0.15)))):
                cam.location = centre + direction.normalized() * 4.2
                cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
                cam_data.lens = 50
                scene.render.filepath = str(Path(tmp) / f"{len(tiles)}.png")
                bpy.ops.render.render(write_still=True)
                img = cv2.imread(scene.render.filepath)
                cv2.putText(img, f"{label} ({view})", (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (20, 20, 20), 1)
                tiles.append(img)
    cv2.imwrite(str(args.out), np.vstack([np.hstack(tiles[:2]), np.hstack(tiles[2:])]))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
