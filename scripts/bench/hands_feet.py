#!/usr/bin/env python
"""How well capture turns the hands and feet (core/optimize/extremities.py), on rendered takes seen by the
real detector.

    .venv/bin/python -m scripts.bench.hands_feet [--takes 6] [--frames 90] [--workers 2] [--tune]

Each take is a random performance (references/synthetic_takes.random_performance) whose wrists
and ankles also turn: cubic splines through random angles within 80 % of their limits, a key
every 10-20 frames. The anny body is rendered from a random camera of the take rig and seen by
capture's detection pass (mediapipe, label-flip fix, calibrated confidence; cached under
~/.cache/challencap/takes). Capture's initial fit runs on the detections; then the wrists and
ankles are solved from the hand and foot landmarks (solve_end_joints) and compared with leaving
them at rest, as capture did before.

Metrics, per end joint, median and 95th percentile over the frames where the detector saw the
person: the angle (deg) between the true and the captured local rotation of the wrist or
ankle, and the angle between the true and the captured direction of the hand (wrist to the
middle of the index and pinky knuckles) or foot (ankle to toe) in the camera frame, which
also counts the forearm's and shank's own error. Seeds 0.. are training takes, 1000.. test
takes; ``--tune`` grid-searches the solve's weights on the training takes (``_score``: the mean
of the median direction and local errors) and reports the best on the test takes (the shipped
defaults were chosen so).
"""

from __future__ import annotations

import argparse
import functools
import itertools
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.model.skeleton import JOINT_DOF_START, JOINT_INDEX, quat_to_rotmat
from challencap_blender.core.optimize.extremities import (
    END_JOINT_INDICES,
    END_JOINTS,
    HandsFeetOptions,
    end_point_offsets,
    solve_end_joints,
)
from scripts.bench.harness import add_frames, recorded

VERSION = "v1"
#: each end joint's "direction" point pair, as landmark names of its own END_LANDMARKS
HAND_FOOT_TIPS = {"wrist": (1, 2), "ankle": (2,)}


@functools.cache
def _template():
    from challencap_blender.core.model.body import anny_template

    return anny_template()


def make_take(seed: int, frames: int, long_side: int = 720) -> dict:
    """One rendered take with turning hands and feet (cached)."""
    from challencap_blender.references import augment
    from challencap_blender.references.synthetic_takes import _to_main, camera_rig, detect_rendered, random_performance
    from challencap_blender.training.dataset import cache_dir

    path = cache_dir() / f"hands-feet-{VERSION}-{seed}-{frames}{'' if long_side == 720 else f'-{long_side}px'}.npz"
    if path.is_file():
        return dict(np.load(path))
    template = _template()
    skeleton = template.skeleton
    rng = np.random.default_rng(seed)
    quats, root_t = random_performance(skeleton, rng, frames=(frames, frames + 1), fraction=0.5)
    theta, rootvec = skeleton.quats_to_angles(quats)
    step = int(rng.integers(10, 21))
    for joint in END_JOINTS:
        dofs = JOINT_DOF_START[JOINT_INDEX[joint]] + np.arange(2)
        keys = rng.uniform(0.8 * skeleton.lower[dofs], 0.8 * skeleton.upper[dofs], (frames // step + 2, 2))
        theta[:, dofs] = augment.key_track(keys, frames)
    theta = np.clip(theta, skeleton.lower, skeleton.upper)
    quats = skeleton.angles_to_quats(theta, rootvec)
    cams = camera_rig(rng, skeleton.joints_from_quats(quats, root_t))
    main = cams[0]
    quats_gt, root_t_gt = _to_main(quats, root_t, main)
    main_local = type(main)(K=main.K, width=main.width, height=main.height, name=main.name)
    seen = detect_rendered(template, quats_gt, root_t_gt, main_local, seed, long_side=long_side)
    take = {
        "quats_gt": quats_gt,
        "root_t_gt": root_t_gt,
        "K": main.K,
        **{k: seen[k] for k in ("keypoints", "conf", "world", "landmarks", "landmarks_world")},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **take)
    return take


def initial_fit(take: dict) -> tuple[np.ndarray, np.ndarray]:
    """Capture's initial fit on the take's detections (leaf joints at rest)."""
    from challencap_blender.core.fit.monocular import fit_monocular
    from challencap_blender.core.model.landmarks import keypoint_offsets

    template = _template()
    world = take["world"]
    fit = fit_monocular(
        template.skeleton,
        take["K"],
        Observations(take["keypoints"], take["conf"], world=world),
        keypoint_offsets=keypoint_offsets(template),
    )
    return fit.quats(template.skeleton), fit.root_t


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Degrees between rotation matrices (..., 3, 3)."""
    c = (np.einsum("...ij,...ij->...", a, b) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def _direction_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1, 1)))


def errors(
    take: dict, quats: np.ndarray, root_t: np.ndarray, offsets: dict
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per end joint: (local rotation error (T,), hand or foot direction error (T,)) in degrees,
    on the frames where the person was detected."""
    skeleton = _template().skeleton
    seen = take["conf"].max(1) > 0
    _, glob_gt = skeleton.forward(quat_to_rotmat(take["quats_gt"]), take["root_t_gt"])
    _, glob = skeleton.forward(quat_to_rotmat(quats), root_t)
    out = {}
    for joint in END_JOINTS:
        j = JOINT_INDEX[joint]
        local = _angle(quat_to_rotmat(take["quats_gt"][:, j]), quat_to_rotmat(quats[:, j]))
        tips = HAND_FOOT_TIPS[joint[2:]]
        tip = offsets[joint][list(tips)].mean(0)  # from the joint centre, body frame
        d_gt, d = glob_gt[:, j] @ tip, glob[:, j] @ tip
        out[joint] = (local[seen], _direction_angle(d_gt, d)[seen])
    return out


def _prepare(args) -> tuple[dict, np.ndarray, np.ndarray]:
    """A take (rendered and cached) and capture's initial fit on it."""
    seed, frames, long_side = args
    take = make_take(seed, frames, long_side)
    return (take, *initial_fit(take))


def evaluate(prepared: list, opts: HandsFeetOptions) -> list[dict]:
    """Per take: the errors with the end joints at rest and solved with ``opts``."""
    template = _template()
    offsets = end_point_offsets(template)
    out = []
    for take, quats, root_t in prepared:
        solved, _ = solve_end_joints(
            template.skeleton, quats, root_t, take["K"], take["landmarks"], take["landmarks_world"], offsets, opts
        )
        true_limbs = take["quats_gt"].copy()
        true_limbs[:, END_JOINT_INDICES] = [1.0, 0.0, 0.0, 0.0]
        oracle, _ = solve_end_joints(
            template.skeleton, true_limbs, take["root_t_gt"], take["K"], take["landmarks"], take["landmarks_world"],
            offsets, opts,
        )  # fmt: skip
        out.append({
            "rest": errors(take, quats, root_t, offsets), "solved": errors(take, solved, root_t, offsets),
            "oracle": errors(take, oracle, take["root_t_gt"], offsets),
        })  # fmt: skip
    return out


def _summary(results: list[dict], key: str) -> dict[str, tuple[float, float, float, float]]:
    out = {}
    for joint in END_JOINTS:
        local = np.concatenate([r[key][joint][0] for r in results])
        direction = np.concatenate([r[key][joint][1] for r in results])
        out[joint] = (np.median(local), np.percentile(local, 95), np.median(direction), np.percentile(direction, 95))
    return out


def _score(results: list[dict], key: str = "solved") -> float:
    """The tuning objective: over the end joints, the mean of the median hand / foot direction
    error (where they point) and the median local error (how the wrist or ankle turns)."""
    return float(np.mean([(v[0] + v[2]) / 2 for v in _summary(results, key).values()]))


def prepare(seeds, frames, workers, long_side=720) -> list:
    jobs = [(s, frames, long_side) for s in seeds]
    if workers <= 1:
        return [_prepare(j) for j in jobs]
    # spawn: the main process may already hold anny's and mediapipe's threads, which a fork would break
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(pool.map(_prepare, jobs))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--takes", type=int, default=6, help="test takes (and as many training takes with --tune)")
    add_frames(p, 90)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--long-side", type=int, default=720, help="px the takes are rendered at (720: the training takes')")
    p.add_argument("--tune", action="store_true", help="grid-search the weights on training takes first")
    a = p.parse_args(argv)
    opts = HandsFeetOptions()
    tick = time.perf_counter()
    if a.tune:
        train = prepare(range(a.takes), a.frames, a.workers, a.long_side)
        grid = {
            "sigma_2d": (0.01, 0.02),
            "outlier": (0.0, 2.0),
            "lambda_world": (0.0, 0.5),
            "sigma_step": (0.16, 0.32),
            "sigma_rest": (0.4, 0.8),
            "sigma_inversion": (0.08, 0.15, 0.3, 0.8),
        }
        best = None
        for values in itertools.product(*grid.values()):
            trial = replace(opts, **dict(zip(grid, values, strict=False)))
            score = _score(evaluate(train, trial))
            if best is None or score < best[0]:
                best = (score, trial)
            print(f"{dict(zip(grid, values, strict=False))}: {score:.2f} deg", flush=True)
        opts = best[1]
        print(f"at rest: {_score(evaluate(train, opts), 'rest'):.2f} deg")
        print(
            f"\nbest on the training takes ({best[0]:.2f} deg): " + ", ".join(f"{k}={getattr(opts, k)}" for k in grid)
        )
    results = evaluate(prepare(range(1000, 1000 + a.takes), a.frames, a.workers, a.long_side), opts)
    rest, solved, oracle = _summary(results, "rest"), _summary(results, "solved"), _summary(results, "oracle")
    frames = sum(len(r["rest"][END_JOINTS[0]][0]) for r in results)
    seconds = time.perf_counter() - tick
    print(f"\n{a.takes} test takes at {a.long_side} px, {frames} frames with the person seen ({seconds:.0f} s)\n")
    print(
        "| joint | direction, at rest (median / p95 deg) | direction, solved | local, at rest | local, solved "
        "| local, solved on the true limbs |"
    )
    print("|---|---|---|---|---|---|")
    for joint in END_JOINTS:
        r, s, o = rest[joint], solved[joint], oracle[joint]
        print(
            f"| {joint} | {r[2]:.1f} / {r[3]:.1f} | {s[2]:.1f} / {s[3]:.1f} | {r[0]:.1f} / {r[1]:.1f} "
            f"| {s[0]:.1f} / {s[1]:.1f} | {o[0]:.1f} / {o[1]:.1f} |"
        )
    return 0


if __name__ == "__main__":
    with recorded("hands_feet"):
        code = main()
    raise SystemExit(code)
