#!/usr/bin/env python
"""Score a capture against the truth of a ``synth`` clip, for every stage its motion.npz holds.

    python -m challencap_blender synth --clip cartwheel --out clip
    python -m challencap_blender capture clip/video.mp4 --intrinsics $(cat clip/intrinsics.txt) --out cap
    .venv/bin/python -m scripts.bench.score_capture --truth clip/truth.npz --motion cap/motion.npz

Frames are matched by video frame index (motion.npz's frame_indices). Metrics, over matched
frames: root-aligned MPJPE and PA-MPJPE (mm), PCK@0.5 and @0.3 (% of joints within that share
of the torso length, root-aligned), absolute MPJPE in the camera frame (mm; global position),
acceleration error (mm/frame^2, root-aligned) and foot sliding (mm/frame on frames where the
true ankle moves under 5 mm). Prints a markdown table; ``--json`` writes the numbers too.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from challencap_blender.core.io.motion import Motion
from challencap_blender.core.io.truth import load_truth
from challencap_blender.core.model.metrics import acceleration_error, foot_sliding, mpjpe, pa_mpjpe, pck, still_ankles
from challencap_blender.core.model.skeleton import Skeleton
from scripts.bench.harness import recorded


def stage_motions(motion: Motion) -> dict[str, np.ndarray]:
    """(T, 15, 3) camera-frame joints of every stage the capture saved."""
    skeleton = Skeleton(motion.rest_joints)
    out = {}
    if "quats_init" in motion.extras:
        out["initial fit"] = skeleton.joints_from_quats(motion.extras["quats_init"], motion.extras["root_t_init"])
    if "quats_hybrid" in motion.extras:
        out["+ HybridNet"] = skeleton.joints_from_quats(motion.extras["quats_hybrid"], motion.extras["root_t_init"])
    stages = str(motion.extras.get("stages", ""))
    if "refine" in stages:
        out["+ robust optimization (final)"] = motion.joints3d()
    elif not out:
        out["final"] = motion.joints3d()
    return out


def score(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """The metrics of ``pred`` against ``truth`` (both (T, 15, 3) camera frame, metres)."""
    contact = still_ankles(truth)
    rel = lambda x: x - x[:, :1]  # noqa: E731
    return {
        "MPJPE": 1000 * mpjpe(pred, truth),
        "PA-MPJPE": 1000 * pa_mpjpe(pred, truth),
        "PCK@0.5": pck(pred, truth, 0.5),
        "PCK@0.3": pck(pred, truth, 0.3),
        "absolute MPJPE": 1000 * mpjpe(pred, truth, root=None),
        "accel error": 1000 * acceleration_error(rel(pred), rel(truth)) if len(pred) > 2 else float("nan"),
        "foot sliding": 1000 * foot_sliding(pred, contact) if contact[1:].any() else float("nan"),
    }


def motion_up(motion: Motion) -> np.ndarray:
    """The capture's up (3,) in the camera frame: its gravity's opposite, or for captures from
    before gravity its ground plane's normal."""
    if "gravity" in motion.extras:
        return -np.asarray(motion.extras["gravity"], float)
    plane = np.asarray(motion.extras["ground_plane"], float)
    return plane[:3] / np.linalg.norm(plane[:3])


def total_turn(joints: np.ndarray) -> float:
    """Degrees the whole body turns over joints (T, 15, 3): the norm of its torso's frame-to-frame
    rotations (metrics.torso_frames) summed as rotation vectors, so a flip's full turn counts
    360, not the 0 between its first and last frames."""
    from scipy.spatial.transform import Rotation

    from challencap_blender.core.model.metrics import torso_frames

    frames = Rotation.from_matrix(torso_frames(joints))
    steps = (frames[1:] * frames[:-1].inv()).as_rotvec()
    return float(np.degrees(np.linalg.norm(steps.sum(0))))


def _deepest(heights: np.ndarray) -> float:
    """mm: how far the deepest of these foot points (heights over their level, m) sinks under
    it (0 where none does; NaN for none)."""
    return 1000 * float(np.clip(-heights, 0.0, None).max()) if heights.size else float("nan")


def world_scores(motion: Motion, truth: dict, frames: np.ndarray) -> dict[str, float]:
    """The world's scores of a capture against a truth with its world (synth's gravity_cam,
    support_planes, flight): gravity angle (deg); each true level's height over the floor
    against the nearest captured level's (worst, cm; a level the capture lacks counts in full);
    the share of true contact frames whose captured level is the right one (%); the captured
    CoM's downward acceleration over the true flight frames (m/s², and its error as % of G) and
    the body's turn over them against the truth's (deg, total_turn);
    absolute MPJPE (mm) overall and in flight with PA-MPJPE there; the root's (pelvis's)
    trajectory error (mm); the contact feet's float over their level, the deepest one's sink
    under it, and their sliding (mm)."""
    from challencap_blender.core.model.body import PHENOTYPES, anny_template
    from challencap_blender.core.model.mass import centre_of_mass
    from challencap_blender.core.optimize.gravity import G, angle, fit_acceleration
    from challencap_blender.core.optimize.ground import foot_offsets, motion_foot_positions

    out: dict[str, float] = {}
    up_true = -np.asarray(truth["gravity_cam"], float)
    up = motion_up(motion)
    out["gravity error (deg)"] = float(np.degrees(angle(up, up_true)))
    pred, gt = motion.joints3d()[: len(frames)], truth["joints3d_cam"][frames]
    out["absolute MPJPE (mm)"] = 1000 * mpjpe(pred, gt, root=None)
    out["root error (mm)"] = 1000 * float(np.linalg.norm(pred[:, 0] - gt[:, 0], axis=-1).mean())
    flight = np.asarray(truth["flight"], bool)[frames]
    if flight.sum() >= 4:
        out["flight absolute MPJPE (mm)"] = 1000 * mpjpe(pred[flight], gt[flight], root=None)
        out["flight PA-MPJPE (mm)"] = 1000 * pa_mpjpe(pred[flight], gt[flight])
        idx = np.flatnonzero(flight)
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
        longest = max(runs, key=len)
        acc, _ = fit_acceleration(centre_of_mass(pred[longest]), float(truth["fps"]))
        down = float(-acc @ up_true)
        out["flight CoM accel (m/s²)"] = down
        out["flight CoM accel error (% of g)"] = 100 * abs(down - G) / G
        out["flight rotation error (deg)"] = abs(total_turn(pred[longest]) - total_turn(gt[longest]))
    planes = np.asarray(truth["support_planes"], float)
    true_rel = -(planes[:, 3] - planes[0, 3])  # each level's height over the floor
    template = anny_template(**dict(zip(PHENOTYPES, truth["phenotype"], strict=True)))
    offsets = foot_offsets(template)
    true_points = motion_foot_positions(template.skeleton, truth["quats"][frames], truth["root_t"][frames], offsets)
    true_h = true_points @ planes[:, :3].T + planes[:, 3] - 0.0  # (T, 4, K) over each true level
    true_level = np.where(np.abs(true_h) < 0.05, np.arange(len(planes)), len(planes)).min(-1)  # K: none
    true_level = np.where(flight[:, None], len(planes), true_level)
    if "support_levels" in motion.extras:
        levels = np.asarray(motion.extras["support_levels"], float)
        cap_rel = levels[:, 0]
        errors = [np.min(np.abs(cap_rel - h)) if len(cap_rel) else h for h in true_rel]
        out["level height error (cm)"] = 100 * float(np.max(errors))
        mapping = np.array([np.argmin(np.abs(true_rel - h)) for h in cap_rel])
        level_of = np.asarray(motion.extras["support_level_of"])[: len(frames)]
        on = (true_level < len(planes)) & (level_of >= 0)
        out["contacts on the right level (%)"] = (
            100 * float((mapping[level_of[on]] == true_level[on]).mean()) if on.any() else float("nan")
        )
        cap_points = motion_foot_positions(Skeleton(motion.rest_joints), motion.quats[: len(frames)],
                                           motion.root_t[: len(frames)], offsets)  # fmt: skip
        cap_h = cap_points @ up + levels[np.maximum(level_of, 0), 1] * (level_of >= 0)
        truth_on = true_level < len(planes)
        rows = truth_on & (level_of >= 0)
        out["foot float (mm)"] = 1000 * float(np.abs(cap_h[rows]).mean()) if rows.any() else float("nan")
        out["deepest foot under its level (mm)"] = _deepest(cap_h[rows])
    else:  # one ground plane
        plane = np.asarray(motion.extras["ground_plane"], float)
        out["level height error (cm)"] = 100 * float(np.max(np.abs(true_rel))) if len(true_rel) > 1 else 0.0
        cap_points = motion_foot_positions(Skeleton(motion.rest_joints), motion.quats[: len(frames)],
                                           motion.root_t[: len(frames)], offsets)  # fmt: skip
        cap_h = cap_points @ plane[:3] + plane[3]
        truth_on = true_level < len(planes)
        out["contacts on the right level (%)"] = (
            100 * float((true_level[truth_on] == 0).mean()) if truth_on.any() else float("nan")
        )
        out["foot float (mm)"] = 1000 * float(np.abs(cap_h[truth_on]).mean()) if truth_on.any() else float("nan")
        out["deepest foot under its level (mm)"] = _deepest(cap_h[truth_on])
    contact = still_ankles(gt)
    out["foot sliding (mm/frame)"] = 1000 * foot_sliding(pred, contact, up) if contact[1:].any() else float("nan")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--truth", type=Path, required=True, help="truth.npz written by synth")
    parser.add_argument("--motion", type=Path, required=True, help="motion.npz written by capture")
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    args = parser.parse_args(argv)
    try:
        truth = load_truth(args.truth)
        if not args.motion.is_file():
            raise FileNotFoundError(f"{args.motion}: no such file (capture writes OUT/motion.npz)")
        motion = Motion.load(args.motion)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    frames = np.asarray(motion.frame_indices)
    keep = frames < len(truth["joints3d_cam"])
    if not keep.any():
        print(f"error: {args.motion} has no frame of the {len(truth['joints3d_cam'])}-frame truth", file=sys.stderr)
        return 2
    gt = truth["joints3d_cam"][frames[keep]]
    rows = {name: score(joints[keep], gt) for name, joints in stage_motions(motion).items()}
    world = world_scores(motion, truth, frames[keep]) if "gravity_cam" in truth else None
    cols = list(next(iter(rows.values())))
    units = {"PCK@0.5": "%", "PCK@0.3": "%", "accel error": "mm/frame²", "foot sliding": "mm/frame"}
    print(f"{args.motion} against {args.truth}: {int(keep.sum())} frames")
    print("| stage | " + " | ".join(f"{c} ({units.get(c, 'mm')})" for c in cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for name, s in rows.items():
        print(f"| {name} | " + " | ".join(f"{s[c]:.1f}" for c in cols) + " |")
    if world is not None:
        print("\n| world | value |\n|---|---:|")
        for name, value in world.items():
            print(f"| {name} | {value:.1f} |")
    if args.json:
        args.json.write_text(json.dumps({"frames": int(keep.sum()), "stages": rows, "world": world}, indent=2))
    return 0


if __name__ == "__main__":
    with recorded("score_capture"):
        code = main()
    raise SystemExit(code)
