#!/usr/bin/env python
"""Retarget of a long capture onto a generated Rigify rig (706 bones), headless Blender.

    .venv/bin/python -m scripts.bench.retarget [--frames 1000,10000]

Rows per length: the retarget maths alone (rigging/retarget.py: world rotations, rest
alignment, the rig's hierarchy, root motion), the whole bake (blender/retarget.py: that, plus
reading the rig, the new action, 15 bones' quaternion F-curves, root location, the IK/FK keys),
and the memory the maths holds at its peak (tracemalloc). Also the same bake onto a Mixamo-named
bone table (22 bones) at the longest length, and the proof measure (bone-direction error after
a rigid alignment per frame, median / p95 / max degrees) on Rigify at 1,000 frames, read back
from Blender's evaluated pose."""

from __future__ import annotations

import argparse
import platform
import time
import tracemalloc

import bpy
import numpy as np

from challencap_blender.blender.retarget import armature_rest, retarget_motion
from challencap_blender.core.io.motion import Motion
from challencap_blender.core.model.blender_space import motion_camera_matrix, motion_foot_height
from challencap_blender.core.model.body import anny_template
from challencap_blender.references import synthetic_motion as synthetic
from challencap_blender.rigging.bone_map import resolve_bone_map
from challencap_blender.rigging.retarget import direction_errors, joints_of, retarget, source_motion
from scripts.bench.harness import add_frames, recorded


def make_motion(template, T: int) -> Motion:
    rng = np.random.default_rng(0)
    theta = synthetic.smooth_motion(synthetic.random_poses(rng, T // 30 + 2, fraction=0.6), 30)[:T]
    root = synthetic.facing_camera(np.linspace(0, 6, T))
    t = np.stack([np.sin(np.linspace(0, 9, T)), np.zeros(T), 3 + np.cos(np.linspace(0, 9, T))], 1)
    return Motion(template.skeleton.angles_to_quats(theta, root), t, np.ones((T, 15)), 30.0, template.joints)


def rigify_rig():
    import addon_utils  # Blender's own module: importable once bpy is

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("rigify", default_set=True, persistent=True)
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    return next(o for o in bpy.data.objects if o.type == "ARMATURE" and o.name != "metarig")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_frames(parser, "1000,10000", "comma-separated lengths")
    args = parser.parse_args()
    lengths = [int(v) for v in args.frames.split(",")]
    template = anny_template()
    rows = []
    for T in lengths:
        motion = make_motion(template, T)
        arm = rigify_rig()
        rest = armature_rest(arm)
        bone_map = resolve_bone_map("auto", rest.names)
        tick = time.perf_counter()
        source = source_motion(motion, motion_camera_matrix(motion), motion_foot_height(motion))
        tracemalloc.start()
        retarget(source, rest, bone_map)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        maths = time.perf_counter() - tick
        tick = time.perf_counter()
        retarget_motion(arm, motion, "auto", name="bench")
        bake = time.perf_counter() - tick
        rows.append((f"Rigify ({len(rest.names)} bones)", T, maths, bake, peak / 2**20))
    from tests.support.humanoid_rigs import build_in_blender, humanoid_bones

    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = build_in_blender(humanoid_bones("mixamo", "T", "+Y"))
    T = lengths[-1]
    motion = make_motion(template, T)
    tick = time.perf_counter()
    retarget_motion(arm, motion, "auto", name="bench")
    bake = time.perf_counter() - tick
    rows.append((f"Mixamo table ({len(arm.data.bones)} bones)", T, float("nan"), bake, float("nan")))

    print(f"retarget benchmark ({platform.processor() or platform.machine()}, Blender {bpy.app.version_string})\n")
    print("| target | frames | maths (s) | whole bake (s) | bake ms/frame | maths peak (MiB) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, T, maths, bake, peak in rows:
        print(f"| {name} | {T} | {maths:.2f} | {bake:.2f} | {1000 * bake / T:.3f} | {peak:.0f} |")

    arm = rigify_rig()
    motion = make_motion(template, 1000)
    _, keys, bone_map = retarget_motion(arm, motion, "auto")
    rest = armature_rest(arm)
    heads = []
    for f in range(1, 1001, 5):
        bpy.context.scene.frame_set(f)
        heads.append([np.array(arm.pose.bones[n].head) for n in rest.names])
    joints, _ = joints_of(bone_map, rest, np.array(heads))
    err = direction_errors(joints, motion.joints3d()[::5])
    print(
        f"\nproof on Rigify, 200 frames of 1,000 read back from Blender: bone-direction error median "
        f"{np.median(err):.2f} deg, p95 {np.percentile(err, 95):.2f}, max {err.max():.2f}"
    )


if __name__ == "__main__":
    with recorded("retarget"):
        main()
