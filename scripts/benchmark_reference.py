#!/usr/bin/env python
"""The paper's reference-view check on real video: capture the demo from camera 1 alone, and
compare with a 3D reference triangulated from all four calibrated, synchronized views.

    .venv/bin/python scripts/benchmark_reference.py [--frames A:B]

Each view's detections get capture's left/right flip correction; the reference is a
triangulation robust to one bad view. Prints MPJPE (absolute, root-aligned, Procrustes-aligned)
of the monocular capture - its initial fit and HybridNet's refinement - against the triangulated
reference (14 joints; spine excluded, being a derived point), and the median reprojection error
of the capture in the three views it never saw."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from challencap_blender.core.camera import load_qualisys_calibration  # noqa: E402
from challencap_blender.core.keypoints import fix_label_flips  # noqa: E402
from challencap_blender.core.metrics import mpjpe as mean_error, pa_mpjpe  # noqa: E402
from challencap_blender.core.pipeline import CaptureOptions, capture, demo_clip, detect_keypoints  # noqa: E402
from challencap_blender.core.skeleton import JOINT_INDEX  # noqa: E402
from challencap_blender.core.video import parse_frame_range, probe  # noqa: E402
from challencap_blender.references.detector_model import robust_triangulation  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default=None)
    args = parser.parse_args()
    video, _ = demo_clip()
    cams = load_qualisys_calibration(video.parent.parent / "calibration" / "Calib.qca.txt")
    names = list(cams)
    frames = parse_frame_range(args.frames, probe(video).frame_count)
    kp, conf = [], []
    for name in names:
        k, c, _ = detect_keypoints(video.parent / f"{name}.mp4", frames)
        k, c, _ = fix_label_flips(k, c)  # as capture does; cam02 flips for ~30 frames
        kp.append(cams[name].undistort_pixels(k))
        conf.append(c)
    kp, conf = np.stack(kp, 1), np.stack(conf, 1)
    ref, views = robust_triangulation(list(cams.values()), kp, conf, 0.5)
    mono = capture(video, CaptureOptions(frames=args.frames), calibrated_camera=cams["cam01"])
    c1 = cams["cam01"]
    joints = [j for j in range(15) if j != JOINT_INDEX["spine"]]
    ok = np.all(views[:, joints] >= 2, axis=1)
    pelvis = joints.index(JOINT_INDEX["pelvis"])
    motion = mono.motion
    columns = {"initial fit": motion.skeleton.joints_from_quats(motion.extras["quats_init"], motion.root_t),
               "+ HybridNet": motion.joints3d()}
    table = {}
    for col, cam_pts in columns.items():
        pred = (cam_pts - c1.t) @ c1.R  # camera 1 frame -> world
        P, Rf = pred[ok][:, joints], ref[ok][:, joints]
        rows = {"MPJPE (mm)": 1000 * mean_error(P, Rf, root=None),
                "root-aligned MPJPE (mm)": 1000 * mean_error(P, Rf, root=pelvis),
                "PA-MPJPE (mm)": 1000 * pa_mpjpe(P, Rf)}
        for v, name in enumerate(names[1:], start=1):
            e = np.linalg.norm(cams[name].project(pred) - kp[:, v], axis=-1)
            rows[f"median reprojection in unseen {name} (px)"] = np.nanmedian(np.where(conf[:, v] > 0.5, e, np.nan))
        table[col] = rows
    ref_reproj = []
    for v, name in enumerate(names):
        e = np.linalg.norm(cams[name].project(ref) - kp[:, v], axis=-1)
        ref_reproj.append(np.nanmedian(np.where(conf[:, v] > 0.5, e, np.nan)))
    print(f"demo: {len(frames)} frames, {ok.sum()} with every joint triangulated from 2+ views; "
          f"reference reprojects to {np.mean(ref_reproj):.1f} px (median) in the 4 views\n")
    print("| capture (cam01 only) vs triangulated 4-view reference | " + " | ".join(table) + " |")
    print("|---|" + "---:|" * len(table))
    for key in table["initial fit"]:
        print(f"| {key} | " + " | ".join(f"{table[c][key]:.0f}" for c in table) + " |")
    P = ((columns["initial fit"] - c1.t) @ c1.R)[ok][:, joints]
    Rf = ref[ok][:, joints]
    ratio = np.linalg.norm(Rf[:, joints.index(JOINT_INDEX['neck'])] - Rf[:, pelvis], axis=-1).mean() / \
        np.linalg.norm(P[:, joints.index(JOINT_INDEX['neck'])] - P[:, pelvis], axis=-1).mean()
    print(f"| performer torso / template torso | {ratio:.2f} |")


if __name__ == "__main__":
    main()
