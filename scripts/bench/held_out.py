#!/usr/bin/env python
"""The held-out rendered takes through capture, as a user runs it: the hard-motion accuracy of
the whole pipeline on the user's path.

    .venv/bin/python -m scripts.bench.held_out [--baseline COMMIT] [--every 1] [--out out/held_out]

The takes are the held-out split of the shipped training config (training/dataset.py: backflip,
cartwheel, roll and spinkick on the three test bodies, two takes each, with their speed, mirror,
heading, camera wobble and perturbation), each rendered as the dataset renders it for the real
detector (synthetic_takes.RenderedView: 720 px long side, the take's random look) and written
as a ``synth`` folder (video.mp4, truth.npz, intrinsics.txt; cached under ``--out``/takes).
Each is then captured from its video file by the CLI (``capture --intrinsics``, with ``--person
X,Y`` on the performer as a user picks them: the background photos hold people too; the person
scan, the label-flip fix, the twin path and every stage), from a git worktree of this checkout's
commit, and with ``--baseline``'s code beside it ("today": the commit before the issue's work).
Scored against the truth on the frames capture fitted (scripts/bench/twins.py's take_rows):
root-aligned MPJPE and PA-MPJPE (mm), absolute MPJPE (final, mm), the frames whose whole body
lies nearer the truth mirrored in depth (%), the limb-frames on a depth twin (%), the frames
fitted (%); over all the take's frames, fitted or bridged, the share on which the body is turned
more than 90 degrees from the truth (%, metrics.body_turn), and of the frames upside down in
the truth the share on which the capture is upside down too (%). The peer is mediapipe's world
landmarks from the same capture (pelvis on the truth's). HybridNet runs on the held-out
benchmark's own weights where the code has them (``weights/hybridnet_held_out.pt``: the shipped
config without the held-out clips), else on the shipped ones; each row names them. A take
where capture stops (no person detected) is noted and left out of every row.
Writes results/held_out.json.
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import numpy as np

from scripts.bench.harness import Results, column_means
from scripts.bench.twins import COLUMNS, take_rows
from scripts.bench.world import ROOT, baseline_tree, capture


def film_take(spec, body: dict, folder: Path) -> Path:
    """One held-out take rendered into ``folder`` as a synth take (cached by its truth.npz)."""
    if (folder / "truth.npz").is_file():
        return folder
    from challencap_blender.core.model.body import PHENOTYPES, anny_template
    from challencap_blender.core.model.skeleton import JOINT_NAMES
    from challencap_blender.references.synth import write_take
    from challencap_blender.references.synthetic_takes import FPS, RenderedView, relative_to, take_performance

    template = anny_template(**body)
    quats, root_t, cams, _ = take_performance(spec, template)
    view = RenderedView(template, quats, root_t, relative_to(cams, cams[0])[0], spec.seed)
    truth = {
        "joints3d_cam": template.skeleton.joints_from_quats(quats, root_t),
        "joint_names": np.array(JOINT_NAMES),
        "quats": quats,
        "root_t": root_t,
        "K": view.K,
        "fps": np.float64(FPS),
        "phenotype": np.array([template.phenotype[n] for n in PHENOTYPES]),
        "phenotype_names": np.array(PHENOTYPES),
        "rest_joints": template.joints,
        "image_size": np.array(view.size),
    }
    write_take(folder, view, FPS, view.size, view.K, truth)
    return folder


def performer(take: Path) -> list[str]:
    """``--person X,Y`` at the performer's pelvis in the take's first frame (px), as a user picks
    them in the panel: the rendered takes' background photos hold people of their own, larger
    than the performer on some takes, whom ``--person largest`` would follow."""
    from challencap_blender.core.io.truth import load_truth

    truth = load_truth(take / "truth.npz")
    pelvis = truth["K"] @ truth["joints3d_cam"][0, 0]
    x, y = pelvis[:2] / pelvis[2]
    return ["--person", f"{x:.0f},{y:.0f}"]


#: the held-out benchmark's own HybridNet weights: the shipped config's, trained without the
#: held-out clips (training/configs/hybridnet_held_out.toml), where they exist
HELD_OUT_WEIGHTS = ROOT / "challencap_blender" / "weights" / "hybridnet_held_out.pt"


def weights_for(tree: Path) -> tuple[list[str], str]:
    """(capture's --weights arguments, the weights' name for the tables) for the code in ``tree``:
    its own held-out weights where it has them, else its shipped ones."""
    own = tree / HELD_OUT_WEIGHTS.relative_to(ROOT)
    return (["--weights", str(own)], own.name) if own.is_file() else ([], "hybridnet.pt")


#: the stages scored over all frames: the table's method name -> score_capture.stage_motions' name
STAGE_OF = {"initial fit": "initial fit", "final": "+ robust optimization (final)"}


def all_frame_shares(take: Path, motion_path: Path) -> dict[str, tuple[float, float, float]]:
    """Per stage name (STAGE_OF's keys): the shares (%) scored over all the take's frames, fitted
    or bridged: (the frames capture fitted; the frames on which the body is turned more than 90
    degrees from the truth's, metrics.body_turn: upside down where the truth is upright, facing
    away where it faces the camera; of the frames whose true torso points down in the image, neck
    below the pelvis with camera y down, the share on which the stage's does too, NaN for a take
    never upside down). The motion, truth and stage joints are read once."""
    from challencap_blender.core.io.motion import Motion
    from challencap_blender.core.io.truth import load_truth
    from challencap_blender.core.model.metrics import body_turn
    from challencap_blender.core.model.skeleton import JOINT_INDEX
    from scripts.bench.score_capture import stage_motions

    truth = load_truth(take / "truth.npz")["joints3d_cam"]
    motion = Motion.load(motion_path)
    fitted = 100 * float(np.mean(motion.extras["fitted"]))
    frames = np.asarray(motion.frame_indices)
    keep = frames < len(truth)
    ref = truth[frames[keep]]
    down = lambda j: j[:, JOINT_INDEX["neck"], 1] > j[:, JOINT_INDEX["pelvis"], 1]  # noqa: E731
    inverted = down(ref)
    stages = stage_motions(motion)
    out = {}
    for name, stage in STAGE_OF.items():
        joints = stages[stage][keep]
        turned = 100 * float(np.mean(body_turn(joints, ref) > np.pi / 2))
        upside_down = 100 * float(down(joints)[inverted].mean()) if inverted.any() else float("nan")
        out[name] = (fitted, turned, upside_down)
    return out


def main() -> None:
    from challencap_blender.training.dataset import take_specs
    from challencap_blender.training.train import DEFAULT_CONFIG, load_config

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "held_out", help="takes and captures")
    parser.add_argument("--baseline", help="a commit to capture the same takes with (today's code)")
    parser.add_argument("--every", type=int, default=1, help="every k-th held-out take only")
    args = parser.parse_args()
    results = Results("held_out", args)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
    sources = {"ours": baseline_tree(head.stdout.strip(), args.out)}
    if args.baseline:
        sources[f"today ({args.baseline[:7]})"] = baseline_tree(args.baseline, args.out)
    specs = take_specs("test", load_config(DEFAULT_CONFIG).data)[:: args.every]
    takes = [film_take(s, b, args.out / "takes" / f"{s.clip}-{i:02d}") for i, (s, b) in enumerate(specs)]
    columns = [*COLUMNS, "frames fitted (%)", "body turned > 90° (%)", "upside down where the truth is (%)"]
    per_take = results.table("held-out rendered takes, each", ["take", "code", "weights", "method", *columns])
    means: dict[tuple[str, str], list[list[float]]] = {}
    captured = {}
    for code, tree in sources.items():
        for take in takes:
            try:
                folder = args.out / "captures" / f"{tree.name}-performer" / take.name
                captured[code, take] = capture(take, folder, performer(take) + weights_for(tree)[0], tree)
            except subprocess.CalledProcessError as exc:  # capture said why in one line (no person seen...)
                reason = exc.stderr.decode(errors="replace").strip().splitlines()[-1]
                results.note(f"{take.name} ({code}): {reason}")
    scored = [t for t in takes if all((code, t) in captured for code in sources)]
    for code, tree in sources.items():
        weights = weights_for(tree)[1]
        for take in scored:
            motion = captured[code, take]
            shares = all_frame_shares(take, motion)
            clip = take.name.rsplit("-", 1)[0]
            for stage, row in take_rows(take, motion, peer=code == "ours").items():
                method = "mediapipe world landmarks" if stage == "mediapipe" else stage
                fitted = shares["final"][0]  # the same frames for every stage, the peer's too
                _, turned, inverted = shares.get(stage, (fitted, float("nan"), float("nan")))
                who = "-" if stage == "mediapipe" else code
                cells = [*row, fitted, turned, inverted]
                per_take.add(take.name, who, "-" if stage == "mediapipe" else weights, method, *cells)
                for group in ("all", clip):
                    key = (group, who, "-" if stage == "mediapipe" else weights, method)
                    means.setdefault(key, []).append(cells)
    title = f"held-out rendered takes (mean over the {len(scored)} of {len(takes)} takes every code captured)"
    mean = results.table(title, ["code", "weights", "method", *columns])
    by_clip = results.table("held-out rendered takes, mean per clip", ["clip", "code", "weights", "method", *columns])
    for (group, code, weights, method), rows in means.items():
        if group == "all":
            mean.add(code, weights, method, *column_means(rows))
        else:
            by_clip.add(group, code, weights, method, *column_means(rows))
    mean.print()
    by_clip.print()
    per_take.print()
    results.write()


if __name__ == "__main__":
    main()
