#!/usr/bin/env python
"""Measure mediapipe's error model on the real 4-view pose2sim demo and save it.

    .venv/bin/python -m scripts.models.detector_error_model [--out challencap_blender/references/detector_model.json]

mediapipe runs on all four calibrated views (whole-body label flips undone, as in capture);
each view's detections are compared with the
leave-one-out triangulation of the other three; visibility comes from a depth test against the
anny body fitted to all views (its height slider matched to the triangulated torso). Prints the
real residuals and the fitted statistics side by side, and writes the model as JSON."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from challencap_blender.core.detect.detection import detect_keypoints
from challencap_blender.core.detect.keypoints import fix_label_flips
from challencap_blender.core.detect.video import probe
from challencap_blender.core.fit.monocular import fit_multiview, triangulate
from challencap_blender.core.model.body import anny_template
from challencap_blender.core.model.camera import load_qualisys_calibration
from challencap_blender.core.model.skeleton import JOINT_INDEX, JOINT_NAMES
from challencap_blender.core.pipeline.demo import demo_clip
from challencap_blender.references.detector_model import leave_one_out_residuals, measure, visibility
from scripts.bench.harness import add_out, recorded

DEFAULT_OUT = Path(__file__).resolve().parents[2] / "challencap_blender" / "references" / "detector_model.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_out(parser, DEFAULT_OUT)
    args = parser.parse_args()
    video, _ = demo_clip()
    cams = load_qualisys_calibration(video.parent.parent / "calibration" / "Calib.qca.txt")
    names = list(cams)
    cam_list = [cams[n] for n in names]
    frames = range(probe(video).frame_count)
    kp, conf = [], []
    for name in names:
        k, c, _ = detect_keypoints(video.parent / f"{name}.mp4", frames)
        k, c, _ = fix_label_flips(k, c)  # as capture does: the model describes what the fit sees
        kp.append(cams[name].undistort_pixels(k))
        conf.append(c)
    kp, conf = np.stack(kp, 1), np.stack(conf, 1)
    # a body of the performer's size: the height slider whose torso matches the triangulation
    pts, _ = triangulate(cam_list, kp, conf, 0.5)
    torso = np.nanmedian(np.linalg.norm(pts[:, JOINT_INDEX["neck"]] - pts[:, JOINT_INDEX["pelvis"]], axis=-1))
    best = min(
        (abs(np.linalg.norm(t.joints[2] - t.joints[0]) - torso), h, t)
        for h, t in ((h, anny_template(height=h)) for h in np.linspace(0.0, 1.0, 11))
    )
    template = best[2]
    fit = fit_multiview(template.skeleton, cam_list, kp, conf)
    quats = fit.quats(template.skeleton)
    world_v = template.skin(quats, fit.root_t)
    world_j = template.skeleton.joints_from_quats(quats, fit.root_t)
    vis = np.stack(
        [
            visibility(c.world_to_camera(world_v), c.world_to_camera(world_j), c.K, (c.width, c.height))
            for c in cam_list
        ],
        1,
    )
    torso_px = np.stack(
        [
            np.linalg.norm(
                c.project(world_j[:, JOINT_INDEX["neck"]]) - c.project(world_j[:, JOINT_INDEX["pelvis"]]), axis=-1
            )
            for c in cam_list
        ],
        1,
    )
    model = measure(cam_list, kp, conf, vis, torso_px)
    res = np.linalg.norm(leave_one_out_residuals(cam_list, kp, conf), axis=-1)
    for v, name in enumerate(names):
        per_view = res[:, v][np.isfinite(res[:, v]) & (conf[:, v] >= 0.3)]
        print(f"{name}: median residual {np.median(per_view):.1f} px, p90 {np.percentile(per_view, 90):.1f} px")
    print(
        f"pose2sim Demo_SinglePerson: {len(frames)} frames x {len(names)} views; template height slider "
        f"{best[1]:.1f} (torso {torso:.3f} m); {100 * (~vis).mean():.1f}% of joints hidden by the depth test\n"
    )
    print("| joint | real residual median / p90 (px) | median torso (px) | fitted noise std (torso) | outliers (%) |")
    print("|---|---:|---:|---:|---:|")
    for j, name in enumerate(JOINT_NAMES):
        r = res[..., j][np.isfinite(res[..., j]) & (conf[..., j] >= 0.3)]
        real = f"{np.median(r):.1f} / {np.percentile(r, 90):.1f}" if r.size else "- (derived joint, low confidence)"
        print(
            f"| {name} | {real} | {np.median(torso_px):.0f} | {model.noise_std[j]:.4f} | "
            f"{100 * model.outlier_rate[j]:.1f} |"
        )
    print()
    print(model.table())
    # the real residuals the model was fitted to, in torso lengths, for scripts/bench/accuracy.py
    rel = res / np.maximum(torso_px[..., None], 1.0)
    real = {"median": [], "p90": []}
    for j in range(len(JOINT_NAMES)):
        r = rel[..., j][np.isfinite(rel[..., j]) & (conf[..., j] >= 0.3)]
        real["median"].append(float(np.median(r)) if r.size else None)
        real["p90"].append(float(np.percentile(r, 90)) if r.size else None)
    args.out.write_text(json.dumps({**model.to_dict(), "real_residuals": real}, indent=1))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    with recorded("models-detector_error_model"):
        main()
