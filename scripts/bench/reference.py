#!/usr/bin/env python
"""Real video, the paper's reference-view check: capture pose2sim's Demo_SinglePerson from each
of its four calibrated views alone, and score it against a 3D reference triangulated from all
four, and against one from the other three views only.

    .venv/bin/python -m scripts.bench.reference [--path capture|solver] [--frames A:B] [--views cam01,cam02,...]
        [--set KEY=VALUE ...]

``--path capture`` (the default) captures each view as a user does, from its video file:
``capture VIDEO --intrinsics FX,FY,CX,CY`` (the person scan, the crop capture follows where it
finds several people, the label-flip fix, the scene's lines, every stage), once per method
with that method's flags (``--terms``, ``--keep-shape``); the peer's row is the detector's own
world joints from that same capture. ``--path solver`` (results/reference_solver.json) skips
the person path: every view's whole-frame detections (+ the label-flip fix), masks and scene
lines computed once and solve_stages called directly. Either way, the reference is the
whole-frame Full detections of all four views, triangulated, dropping a view when
leaving it out explains the rest far better (robust to one bad view). Then each view in turn is
the monocular input, and each method is scored on the frames where every joint was triangulated
from 2+ views (14 joints; the spine is a derived point):

* MPJPE root-aligned in that camera's frame, PA-MPJPE (per-frame similarity alignment), both mm;
* the same two against a leave-one-out reference, triangulated from the other 3 views only (the
  4-view reference contains the scored view's own detections, which favours whatever stays
  close to them), on the frames where it has every joint from 2+ of them;
* acceleration error of the root-aligned joints (mm/frame^2, the jitter an animator cleans up);
* the frames whose whole body lies nearer the reference mirrored in depth than the reference,
  and the limb-frames whose arm or leg lies nearer one of its depth twins (%;
  core/model/depth_twins.py);
* PCK@0.3 of its reprojection in the 3 views it never saw, against their detections (the
  paper's reference-view verification; needs a global position);
* silhouette IoU in its own view: the posed template's rasterized mask vs mediapipe's mask.

Methods: mediapipe's own ``pose_world_landmarks`` from that view (hip-centred metric 3D in
camera-aligned axes: what BlendArMocap bakes; given capture's flip fix too), our initial fit,
+ HybridNet, + robust optimization (the shipped pipeline, feet on the ground included), and
the full pipeline without the silhouette term, and without the contact term. The template is
the default anny body, not the performer's scan; the last row fits it to all four views, the
floor its joint definitions and proportions allow."""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from challencap_blender.core.detect.detection import DetectOptions, detect_keypoints
from challencap_blender.core.detect.observations import score_detections
from challencap_blender.core.detect.video import parse_frame_range, probe
from challencap_blender.core.fit.monocular import fit_multiview
from challencap_blender.core.model.camera import load_qualisys_calibration
from challencap_blender.core.model.depth_twins import body_twin_frames, limb_twin_frames
from challencap_blender.core.model.metrics import acceleration_error, mask_iou, mpjpe, pa_mpjpe, pck
from challencap_blender.core.model.skeleton import JOINT_INDEX
from challencap_blender.core.optimize.gravity import background_vertical
from challencap_blender.core.optimize.options import TERMS
from challencap_blender.core.pipeline.demo import demo_clip
from challencap_blender.core.pipeline.options import CaptureOptions
from challencap_blender.core.pipeline.stages import solve_stages
from challencap_blender.core.render.masks import render_masks
from challencap_blender.references.detector_model import robust_triangulation
from challencap_blender.templates import resolve_template
from scripts.bench.harness import Results, add_frames

JOINTS = [j for j in range(15) if j != JOINT_INDEX["spine"]]
PELVIS = JOINTS.index(JOINT_INDEX["pelvis"])
FLOOR = "(floor: the same template fitted to all 4 views)"
METHODS = (
    "mediapipe world landmarks (BlendArMocap)",
    "initial fit",
    "+ HybridNet",
    "+ robust optimization (ours)",
    "ours without E_S",
    "ours without E_C",
    "ours with the default body's shape kept",
    FLOOR,
)


def detections(cams, frames, pose_model: str = "full"):
    """Each view's detections scored as capture scores them (the label-flip fix, which the
    peer's world joints get too, and C): the Observations in that camera's undistorted pixels
    (without the landmarks, as this benchmark has always solved). ``observations``: what the
    view is captured from (``pose_model``'s); ``reference``: the Full model's, which the 3D
    reference is triangulated from and the unseen views are scored against, so the yardstick
    stays put whichever model is captured."""
    out = {}
    for name, cam in cams.items():
        for model in dict.fromkeys(("full", pose_model)):
            found = detect_keypoints(cams_video(name), frames, settings=DetectOptions(pose_model=model))
            raw = score_detections(found, probe(cams_video(name)).fps)
            seen = replace(raw.undistorted(cam), landmarks=None, landmarks_world=None)
            # the scene's verticals, as capture finds them (the world's image-lines cue)
            seen.image_up = background_vertical(cams_video(name), frames, cam, raw.keypoints, raw.confidence)
            view = {"reference": seen} if model == "full" else {}
            if model == pose_model:
                view["observations"] = seen
            out[name] = out.get(name, {}) | view
    return out


def cams_video(name: str) -> Path:
    video, _ = demo_clip()
    return video.parent / f"{name}.mp4"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_frames(parser, None)
    parser.add_argument("--views", default=None, help="comma-separated views to capture from (default: all 4)")
    parser.add_argument("--weights", default=None, help="HybridNet weights (default: the shipped ones)")
    parser.add_argument("--confidence", default="calibrated", choices=("calibrated", "visibility"),
                        help="capture's keypoint confidence (reference and scoring use visibility)")  # fmt: skip
    parser.add_argument("--pose-model", default="full", choices=("lite", "full", "heavy"),
                        help="the landmark model each view is captured from (the reference stays Full's)")  # fmt: skip
    parser.add_argument("--path", default="capture", choices=("capture", "solver"),
                        help="capture: each view through the CLI, as a user runs it; solver: detections scored and "
                        "solve_stages called directly (results/reference_solver.json)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("out") / "reference", help="the CLI captures (--path capture)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="capture options for every run, e.g. keypoint_model=joints (ablations)")  # fmt: skip
    args = parser.parse_args()
    video, _ = demo_clip()
    cams = load_qualisys_calibration(video.parent.parent / "calibration" / "Calib.qca.txt")
    names = list(cams)
    frames = parse_frame_range(args.frames, probe(video).frame_count)
    tick = time.perf_counter()
    det = detections(cams, frames, args.pose_model)
    print(f"detected 4 views x {len(frames)} frames in {time.perf_counter() - tick:.0f} s", file=sys.stderr)
    kp = np.stack([det[n]["reference"].keypoints for n in names], 1)
    conf = np.stack([det[n]["reference"].visibility for n in names], 1)
    ref, used = robust_triangulation(list(cams.values()), kp, conf, 0.5)
    ok = np.all(used[:, JOINTS] >= 2, axis=1)
    template = resolve_template("anny")
    # how close this template's skeleton can get at all: its multi-view fit to the 4 views
    # (joint definitions and proportions differ from mediapipe's, which the reference is made of)
    multi = fit_multiview(template.skeleton, list(cams.values()), kp, conf)
    floor_world = template.skeleton.joints_from_angles(multi.theta, multi.root_rotvec, multi.root_t)
    views = args.views.split(",") if args.views else names
    table: dict[str, dict[str, list[float]]] = {m: {} for m in METHODS}
    for name in views:
        cam = cams[name]
        # the leave-one-out reference: triangulated from the 3 other views only, so the scored
        # view's own detections are not in it
        others = [i for i, n in enumerate(names) if n != name]
        ref_loo, used_loo = robust_triangulation([cams[names[i]] for i in others], kp[:, others], conf[:, others], 0.5)
        references = (cam.world_to_camera(ref), ok, cam.world_to_camera(ref_loo), np.all(used_loo[:, JOINTS] >= 2, 1))
        if args.path == "capture":
            observed, motions = _user_captures(args, name, cam, template)
        else:
            observed, motions = _captures(args, name, template, cam, det[name]["observations"])
        for method in METHODS:
            if method in motions:
                q, t, body = motions[method]
                pred_cam = body.skeleton.joints_from_quats(q, t)
            elif method == FLOOR:
                pred_cam = cam.world_to_camera(floor_world)
            else:
                pred_cam = observed.world  # hip-centred, camera-aligned axes
            _score_3d(table[method], pred_cam, references)
            if method in motions:
                _score_in_images(table[method], (q, t, body), (name, cams, det, ok), observed)
        print(f"{name}: done ({ok.sum()} scored frames)", file=sys.stderr)
    _report(args, table, frames, views, ok)


def _captures(args, name, template, cam, observed):
    """The view's observations as the solve takes them, and each method's (quats, root_t, body)."""
    options = CaptureOptions.from_dict(
        {"weights": args.weights, "confidence": args.confidence, **dict(kv.split("=", 1) for kv in args.set)}
    )
    if args.confidence != "calibrated":
        observed = replace(observed, confidence=observed.visibility)
    full = solve_stages(template, cam, observed, options)
    without = {
        term: solve_stages(
            template, cam, observed, CaptureOptions.from_dict({"terms": tuple(k for k in TERMS if k != term)}, options)
        )
        for term in ("silhouette", "contact")
    }
    kept = solve_stages(template, cam, observed, CaptureOptions.from_dict({"keep_shape": True}, options))
    if full.shape is not None:
        print(f"{name}: {full.shape.summary()}", file=sys.stderr)
    # each motion with the body it is on (the fitted one after core/fit/shape.py)
    return observed, {
        "initial fit": (full.extras["quats_init"], full.extras["root_t_init"], template),
        "+ HybridNet": (full.extras["quats_hybrid"], full.extras["root_t_init"], template),
        "+ robust optimization (ours)": (full.quats, full.root_t, full.template),
        "ours without E_S": (without["silhouette"].quats, without["silhouette"].root_t, without["silhouette"].template),
        "ours without E_C": (without["contact"].quats, without["contact"].root_t, without["contact"].template),
        "ours with the default body's shape kept": (kept.quats, kept.root_t, kept.template),
    }


#: the capture flags of each method run through the CLI (--path capture)
USER_RUNS = {
    "+ robust optimization (ours)": ("ours", []),
    "ours without E_S": ("no-silhouette", ["--terms", ",".join(t for t in TERMS if t != "silhouette")]),
    "ours without E_C": ("no-contact", ["--terms", ",".join(t for t in TERMS if t != "contact")]),
    "ours with the default body's shape kept": ("keep-shape", ["--keep-shape"]),
}


def _user_captures(args, name, cam, template):
    """Each method as a user captures the view: ``capture VIDEO --intrinsics FX,FY,CX,CY`` from
    the video file (the person scan, the crop it follows where it finds several people, the
    label-flip fix, the scene's lines, every stage), cached under ``args.out``; the observations
    (RefineInputs: the detector's world joints, the silhouettes) and each method's (quats,
    root_t, body). The initial fit and HybridNet rows are the shipped capture's own stages."""
    import subprocess

    from challencap_blender.core.io.detections import REFINE_INPUTS, RefineInputs
    from challencap_blender.core.io.motion import Motion

    K = cam.K
    motions, observed = {}, None
    for method, (slug, flags) in USER_RUNS.items():
        out = args.out / f"{name}-{slug}"
        if not (out / "motion.npz").is_file():
            command = [sys.executable, "-m", "challencap_blender", "capture", str(cams_video(name)), "--intrinsics",
                       f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", "--out", str(out), "--no-blender", "--quiet",
                       "--pose-model", args.pose_model, *flags, *(f"--{kv.split('=', 1)[0].replace('_', '-')}="
                       f"{kv.split('=', 1)[1]}" for kv in args.set)]  # fmt: skip
            subprocess.run(command, check=True, capture_output=True)
        motion, inputs = Motion.load(out / "motion.npz"), RefineInputs.load(out / REFINE_INPUTS)
        motions[method] = (motion.quats, motion.root_t, inputs.template)
        if method == "+ robust optimization (ours)":
            observed = inputs.observations
            motions["initial fit"] = (motion.extras["quats_init"], motion.extras["root_t_init"], template)
            motions["+ HybridNet"] = (motion.extras["quats_hybrid"], motion.extras["root_t_init"], template)
    return observed, motions


def _score_3d(row: dict, pred_cam, references) -> None:
    """MPJPE, PA-MPJPE and acceleration error against the 4-view reference, and the first two
    against the leave-one-out one; ``references`` = (reference, its frames, 3-view one, its frames)."""
    ref_cam, ok, loo_cam, ok_loo = references
    valid = ok & np.isfinite(pred_cam).all(axis=(1, 2))
    P = pred_cam[valid][:, JOINTS]
    R = ref_cam[valid][:, JOINTS]
    row.setdefault("MPJPE root-aligned (mm)", []).append(1000 * mpjpe(P, R, root=PELVIS))
    row.setdefault("PA-MPJPE (mm)", []).append(1000 * pa_mpjpe(P, R))
    rel = lambda x: x - x[:, PELVIS : PELVIS + 1]  # noqa: E731
    row.setdefault("accel error (mm/frame^2)", []).append(1000 * acceleration_error(rel(P), rel(R)))
    row.setdefault("body mirrored in depth (%)", []).append(
        100 * float(body_twin_frames(pred_cam[valid], ref_cam[valid]).mean())
    )
    row.setdefault("limbs on a depth twin (%)", []).append(
        100 * float(limb_twin_frames(pred_cam[valid], ref_cam[valid]).mean())
    )
    loo = ok_loo & np.isfinite(pred_cam).all(axis=(1, 2))
    P3, R3 = pred_cam[loo][:, JOINTS], loo_cam[loo][:, JOINTS]
    row.setdefault("MPJPE root-aligned, 3-view reference (mm)", []).append(1000 * mpjpe(P3, R3, root=PELVIS))
    row.setdefault("PA-MPJPE, 3-view reference (mm)", []).append(1000 * pa_mpjpe(P3, R3))


def _score_in_images(row: dict, motion, views, observed) -> None:
    """PCK@0.3 of the motion reprojected in the views it never saw, and its silhouette IoU in its own."""
    (q, t, body), (name, cams, det, ok) = motion, views
    cam = cams[name]
    pred_cam = body.skeleton.joints_from_quats(q, t)
    world_pts = (pred_cam - cam.t) @ cam.R  # camera -> world
    scores = []
    for other in cams:
        if other == name:
            continue
        uv = cams[other].project(world_pts)
        seen = det[other]["reference"].visibility > 0.5
        scores.append(pck(uv, det[other]["reference"].keypoints, 0.3, root=None, visible=seen & ok[:, None]))
    row.setdefault("reprojection PCK@0.3 in the 3 unseen views (%)", []).append(float(np.mean(scores)))
    sil = observed.silhouettes.undistort(cam.K, cam.dist) if cam.has_distortion else observed.silhouettes
    masks = render_masks(body.skin(q, t), body.faces, cam.K, sil.image_size)
    both = sil.valid
    row.setdefault("silhouette IoU, own view (%)", []).append(mask_iou(masks.masks[both], sil.masks[both]))


def _report(args, table: dict, frames, views, ok) -> None:
    """The mean and per-view tables, printed and kept in results/reference.json."""
    metrics = list(table["+ robust optimization (ours)"])
    name = "reference" if args.pose_model == "full" else f"reference_{args.pose_model}"
    name += "_solver" if args.path == "solver" else ""
    results = Results(name, args, module="reference")
    mean = results.table(
        f"demo: {len(frames)} frames x {len(views)} views ({', '.join(views)}) each captured alone; "
        f"{ok.sum()} frames with every joint triangulated from 2+ views. Mean over views:",
        ["method", *metrics],
    )
    for method in METHODS:
        mean.add(method, *(float(np.mean(table[method][m])) if m in table[method] else None for m in metrics))
    mean.print()
    for metric in ("PA-MPJPE (mm)", "MPJPE root-aligned (mm)", "body mirrored in depth (%)"):
        per_view = results.table(f"Per view, {metric}:", ["method", *views])
        for method in METHODS:
            per_view.add(method, *(float(v) for v in table[method][metric]))
        per_view.print()
    results.write()


if __name__ == "__main__":
    main()
