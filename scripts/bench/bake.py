#!/usr/bin/env python
"""Bulk bake (whole F-curves via foreach_set) vs a keyframe_insert loop, headless Blender.

    .venv/bin/python -m scripts.bench.bake

Rows: the full ``bake_motion`` (bone-space conversion, root, action/slot/channelbag setup,
63 F-curves: 15 bones x 4 quaternion channels + root location) at 1k, 3k and 10k frames; the
raw bulk write of 60 F-curves alone at 10k; and the per-key ``keyframe_insert`` loop on the
same data at 1k and 3k frames (it grows quadratically)."""

from __future__ import annotations

import time

import bpy
import numpy as np

from challencap_blender.blender.armature import BONES, build_rig
from challencap_blender.blender.bake import bake_motion, write_fcurve
from challencap_blender.core.io.motion import Motion
from challencap_blender.core.model.blender_space import ground_camera_matrix
from challencap_blender.core.model.body import anny_template
from challencap_blender.references import synthetic_motion as synthetic
from scripts.bench.harness import recorded


def make_motion(template, T: int) -> Motion:
    rng = np.random.default_rng(0)
    theta = synthetic.smooth_motion(synthetic.random_poses(rng, T // 30 + 2), 30)[:T]
    root = synthetic.facing_camera(np.linspace(0, 6, T))
    t = np.stack([np.sin(np.linspace(0, 9, T)), np.zeros(T), 3 + np.cos(np.linspace(0, 9, T))], 1)
    return Motion(
        quats=template.skeleton.angles_to_quats(theta, root),
        root_t=t,
        conf=np.ones((T, 15)),
        fps=30.0,
        rest_joints=template.joints,
    )


def fresh_rig(template):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return build_rig(template)[0]


def bulk(template, motion, camera) -> float:
    arm = fresh_rig(template)
    tick = time.perf_counter()
    bake_motion(arm, motion, camera, name="bench")
    return time.perf_counter() - tick


def raw_write(template, T: int) -> float:
    arm = fresh_rig(template)
    action = bpy.data.actions.new("raw")
    slot = action.slots.new(id_type="OBJECT", name=arm.name)
    bag = action.layers.new("L").strips.new(type="KEYFRAME").channelbag(slot, ensure=True)
    curves = [bag.fcurves.new(f'pose.bones["{b}"].rotation_quaternion', index=c) for b in BONES for c in range(4)]
    frames = np.arange(1, T + 1, dtype=np.float64)
    values = np.random.default_rng(0).normal(size=(len(curves), T))
    tick = time.perf_counter()
    for fc, v in zip(curves, values, strict=False):
        write_fcurve(fc, frames, v)
    return time.perf_counter() - tick


def insert_loop(template, motion) -> float:
    arm = fresh_rig(template)
    arm.animation_data_create().action = bpy.data.actions.new("loop")
    quats = motion.quats
    pbs = [arm.pose.bones[b] for b in BONES]
    for pb in pbs:
        pb.rotation_mode = "QUATERNION"
    tick = time.perf_counter()
    for t in range(len(motion)):
        for j, pb in enumerate(pbs):
            pb.rotation_quaternion = quats[t, j]
            pb.keyframe_insert("rotation_quaternion", frame=t + 1)
        pbs[0].location = motion.root_t[t]
        pbs[0].keyframe_insert("location", frame=t + 1)
    return time.perf_counter() - tick


def main() -> None:
    template = anny_template()
    print(f"Blender {bpy.app.version_string} (bpy module), headless\n")
    print(
        "| frames | bulk bake_motion (s) | raw bulk write, 60 F-curves (s) | keyframe_insert loop (s) | loop / bulk |"
    )
    print("|---:|---:|---:|---:|---:|")
    for T in (1000, 3000, 10000):
        motion = make_motion(template, T)
        camera = ground_camera_matrix(motion.joints3d())
        b = min(bulk(template, motion, camera) for _ in range(3))
        raw = min(raw_write(template, T) for _ in range(3))
        loop = insert_loop(template, motion) if T <= 3000 else None
        loop_s = f"{loop:.2f}" if loop is not None else "-"
        ratio = f"{loop / b:.0f}x" if loop is not None else "-"
        print(f"| {T} | {b:.3f} | {raw:.3f} | {loop_s} | {ratio} |")


if __name__ == "__main__":
    with recorded("bake"):
        main()
