#!/usr/bin/env python
"""The paper's references from the user, measured as the paper measures them (issue 36): the
same performer and motion type, takes never trained on.

    .venv/bin/python -m scripts.bench.references_synth [--classes backflip,...] [--arms views,mocap,both]
        [--sessions 6] [--epochs 15] [--out out/references_synth]

For each held-out motion class (training/dataset.HELD_OUT_CLIPS, none of them in the shipped
prior's training), with the first test body as the performer:

- ``--sessions`` reference sessions are rendered, each a new performance of the class (its own
  speed, time-warp, mirror, heading and perturbation) filmed by the rig's three reference
  cameras (synthetic_takes.camera_rig, 720 px, each its random look) and written as a user's
  session folder (view1-3.mp4 and calibration.toml);
- a folder of mocap of the class (``--mocap`` BVH files, other performances, retargeted onto the
  default body: another person's library) is written with references.bvh.save_bvh;
- each arm is built and fine-tuned as a user runs it: ``references build`` (``--synchronized``:
  the renders start together; ``--min-seconds 1``: the DeepMimic clips last 1.3-4 s) and
  ``train --finetune weights/hybridnet.pt`` on the views' sessions (views), the mocap alone
  (mocap), or both;
- the performer's held-out takes of the class (scripts/bench/held_out.py's renders, and
  ``--extra-takes`` more drawn like the sessions: other cameras, speeds, time-warps,
  perturbations; a take where capture sees nobody is noted and left out) are captured
  monocularly, ``capture --weights``, with the shipped prior and with each arm's weights, and
  scored against the truth (root-aligned MPJPE and PA-MPJPE of the final result and of the
  HybridNet stage, mm).

Writes results/references_synth.json. Everything is cached under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from scripts.bench.harness import Results, column_means, commit
from scripts.bench.held_out import film_take
from scripts.bench.world import ROOT, capture

ARMS = ("views", "mocap", "both")
VIEWS = (1, 2, 3)  # the rig's reference cameras (0 is the main camera, in front)


def session_specs(clip: str, body: dict, count: int, config, stream: int = 0) -> list:
    """``count`` new performances of ``clip`` by ``body`` (their own seeds, as the test takes
    are drawn): ``stream`` 0 the sessions', 1 the extra held-out takes' (each the same whatever
    the count)."""
    from challencap_blender.training.dataset import CLIPS, _spec

    rng = np.random.default_rng([config.seed, 36, CLIPS.index(clip), stream])
    return [_spec(clip, body, rng, config, False) for _ in range(count)]


def film_session(spec, body: dict, folder: Path) -> Path:
    """One performance filmed by the reference cameras into a session folder (cached)."""
    import cv2

    from challencap_blender.core.model.body import anny_template
    from challencap_blender.core.model.camera import Camera
    from challencap_blender.core.render.overlay import VideoWriter
    from challencap_blender.references.calibration import save_calibration
    from challencap_blender.references.synthetic_takes import FPS, RenderedView, _to_main, relative_to, take_performance

    if (folder / "calibration.toml").is_file():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    template = anny_template(**body)
    quats, root_t, cams, _ = take_performance(spec, template)
    local = relative_to(cams, cams[0])  # the cameras in the main camera's frame, the performance's
    cameras = {}
    for k in VIEWS:
        q, t = _to_main(quats, root_t, local[k])
        view = RenderedView(template, q, t, local[k], spec.seed + k)
        writer = VideoWriter(folder / f"view{k}.mp4", FPS, view.size)
        for image, _ in view:
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        writer.close(keep=True)
        cameras[f"view{k}"] = Camera(K=view.K, width=view.size[0], height=view.size[1], R=local[k].R, t=local[k].t,
                                     name=f"view{k}")  # fmt: skip
    save_calibration(cameras, folder / "calibration.toml")
    return folder


def write_mocap(clip: str, count: int, folder: Path) -> Path:
    """``count`` BVH files of ``clip`` (other speeds, mirrors, headings) on the default body."""
    from challencap_blender.core.model.body import anny_template
    from challencap_blender.references.bvh import save_bvh
    from challencap_blender.references.retarget import retarget
    from challencap_blender.references.synthetic_takes import FPS, source_joints
    from challencap_blender.training.dataset import CLIPS

    folder.mkdir(parents=True, exist_ok=True)
    skeleton = anny_template().skeleton
    rng = np.random.default_rng([37, CLIPS.index(clip)])
    for i in range(count):
        path = folder / f"{clip}-{i}.bvh"
        src = source_joints(clip, rng.uniform(0.8, 1.2), 0.3, bool(rng.random() < 0.5), rng.uniform(0, 2 * np.pi), rng)
        if not path.is_file():
            motion = retarget(src, skeleton, FPS, name=clip)
            save_bvh(path, skeleton, motion.quats, motion.root_t, FPS)
    return folder


def _cli(*args: str, quiet_errors: bool = False) -> None:
    command = [sys.executable, "-m", "challencap_blender", *args, "--quiet"]
    subprocess.run(command, check=True, cwd=ROOT, stderr=subprocess.PIPE if quiet_errors else None)


def build(session: Path, refs: Path, synchronized: bool, results: Results) -> Path | None:
    """``references build`` (cached); None (noted) where it fails, as a user would record again."""
    if not (refs / "takes.npz").is_file():
        try:
            _cli("references", "build", str(session), "--out", str(refs), "--min-seconds", "1",
                 *(["--synchronized"] if synchronized else []), quiet_errors=True)  # fmt: skip
        except subprocess.CalledProcessError as exc:
            said = exc.stderr.decode(errors="replace").strip().splitlines()[-1]
            results.note(f"{session.name}: not built ({said})")
            return None
    return refs


def finetune(refs: list[Path], weights: Path, epochs: int, train_args: list[str]) -> dict:
    """``train --finetune`` (cached); the weights' fine-tune record and the seconds it took."""
    timing = weights.with_suffix(".seconds")
    if not weights.is_file():
        started = time.perf_counter()
        _cli("train", "--finetune", str(ROOT / "challencap_blender" / "weights" / "hybridnet.pt"), "--references",
             *map(str, refs), "--out", str(weights), "--epochs", str(epochs), *train_args)  # fmt: skip
        timing.write_text(f"{time.perf_counter() - started:.1f}\n")
    seconds = float(timing.read_text()) if timing.is_file() else float("nan")
    from challencap_blender.core.hybridnet.network import load_generator

    record = load_generator(weights)[1]["finetune"]
    return {**record, "seconds": seconds}


def scores(take: Path, motion_path: Path) -> list[float]:
    """[final MPJPE, final PA-MPJPE, HybridNet MPJPE, HybridNet PA-MPJPE] (mm) on the fitted frames."""
    from challencap_blender.core.model.metrics import mpjpe, pa_mpjpe
    from scripts.bench.twins import fitted_stages

    stages, fitted, ref = fitted_stages(take, motion_path)
    out = []
    for stage in ("+ robust optimization (final)", "+ HybridNet"):
        pred = stages[stage][fitted]
        out += [1000 * mpjpe(pred, ref), 1000 * pa_mpjpe(pred, ref)]
    return out


def main() -> None:
    from challencap_blender.training.dataset import HELD_OUT_CLIPS, TEST_BODIES, take_specs
    from challencap_blender.training.train import DEFAULT_CONFIG, load_config

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "references_synth")
    parser.add_argument("--takes", type=Path, default=ROOT / "out" / "held_out" / "takes", help="held-out renders")
    parser.add_argument("--classes", default=",".join(HELD_OUT_CLIPS))
    parser.add_argument("--arms", default=",".join(ARMS))
    parser.add_argument("--sessions", type=int, default=6, help="reference sessions per class")
    parser.add_argument("--mocap", type=int, default=3, help="BVH files per class")
    parser.add_argument("--extra-takes", type=int, default=2, help="more held-out takes of the performer per class")
    parser.add_argument("--epochs", type=int, default=15)
    parser.add_argument("--unsynchronized", action="store_true", help="search the views' offsets as for phones")
    parser.add_argument("--train-args", default="", help="more train --finetune flags for every arm ('--lr 1e-3')")
    parser.add_argument("--tag", default="", help="names this variant's weights, captures and results file")
    args = parser.parse_args()
    results = Results("references_synth" + (f"_{args.tag}" if args.tag else ""), args)
    config = load_config(DEFAULT_CONFIG).data
    performer = TEST_BODIES[0]
    specs = take_specs("test", config)
    arms = [a for a in args.arms.split(",") if a]
    columns = ["final MPJPE (mm)", "final PA-MPJPE (mm)", "HybridNet MPJPE (mm)", "HybridNet PA-MPJPE (mm)"]
    per_take = results.table("each held-out take of the performer", ["take", "weights", *columns])
    per_class = results.table("each class: mean over the performer's held-out takes",
                              ["class", "weights", *columns, "final change (%)", "held-out L_sv before",
                               "held-out L_sv after", "fine-tune (s)"])  # fmt: skip
    for clip in args.classes.split(","):
        sessions = [film_session(s, performer, args.out / f"session-{clip}-{i}")
                    for i, s in enumerate(session_specs(clip, performer, args.sessions, config))]  # fmt: skip
        built = [(s, build(s, args.out / f"refs-{s.name}", not args.unsynchronized, results)) for s in sessions]
        sessions = [s for s, r in built if r is not None]
        refs = {"views": [r for _, r in built if r is not None]}
        library = write_mocap(clip, args.mocap, args.out / f"mocap-{clip}")
        refs["mocap"] = [build(library, args.out / f"refs-mocap-{clip}", True, results)]
        refs["both"] = refs["views"] + refs["mocap"]
        weights = {"shipped": (None, {})}
        for arm in arms:
            name = f"{arm}-{args.tag}" if args.tag else arm
            path = args.out / f"finetuned-{clip}-{name}.pt"
            weights[name] = (path, finetune(refs[arm], path, args.epochs, args.train_args.split()))
        takes = [film_take(s, b, args.takes / f"{s.clip}-{i:02d}") for i, (s, b) in enumerate(specs)
                 if s.clip == clip and b == performer]  # fmt: skip
        more = session_specs(clip, performer, args.extra_takes, config, stream=1)
        takes += [film_take(s, performer, args.out / "takes" / f"{clip}-new{i}") for i, s in enumerate(more)]
        shipped = None
        for name, (path, record) in weights.items():
            rows = []
            for take in takes:
                extra = ["--weights", str(path)] if path else []
                try:
                    folder = args.out / f"captures-{commit()}" / f"capture-{take.name}-{name}"  # per commit
                    motion = capture(take, folder, extra)
                except subprocess.CalledProcessError as exc:  # capture said why in one line (no person seen...)
                    said = exc.stderr.decode(errors="replace").strip().splitlines()[-1]
                    results.note(f"{take.name} ({name}): {said}")
                    continue
                rows.append(scores(take, motion))
                per_take.add(take.name, name, *rows[-1])
            mean = column_means(rows)
            shipped = mean if name == "shipped" else shipped
            change = 100 * (mean[0] / shipped[0] - 1)
            per_class.add(clip, name, *mean, change, record.get("held_out_L_sv_before", np.nan),
                          record.get("held_out_L_sv", np.nan), record.get("seconds", np.nan))  # fmt: skip
        per_class.print()
        report = {s.name: json.loads((args.out / f"refs-{s.name}" / "session.json").read_text()) for s in sessions}
        lines = (f"{k} {v['seconds']:.1f} s, reprojection {v['reprojection_error_px']:.1f} px"
                 for k, v in report.items())  # fmt: skip
        results.note(f"{clip}: sessions " + "; ".join(lines))
    per_take.print()
    results.write()


if __name__ == "__main__":
    main()
