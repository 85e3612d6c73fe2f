#!/usr/bin/env python
"""The whole pipeline against its baselines and ablations on the held-out synthetic takes
(the kind of comparison of the paper's Tab. 3; the second table is our per-term ablation, not
the paper's Tab. 2), written to out/benchmark/accuracy.md (+ a plot per clip).

    .venv/bin/python -m scripts.bench.accuracy
        [--config challencap_blender/training/configs/hybridnet_error_model.toml]
        [--weights challencap_blender/weights/hybridnet_error_model.pt] [--ablations out/ablations] [--retrain]
        [--jobs 2] [--skip-ablations] [--skip-detector] [--only-detector]
        [--detector-config challencap_blender/training/configs/hybridnet.toml]
        [--detector-weights challencap_blender/weights/hybridnet.pt]
        [--detector-visibility-weights out/ablations/detector-visibility.pt]
        [--out out/benchmark]

Held out: whole clips (backflip, cartwheel, roll, spinkick) on body shapes never seen in
training (training/dataset.py). Rows: the initial monocular fit; the same + One-Euro smoothing
(its two parameters chosen by grid search on training takes, the best a VIBE/ROMP user could
tune); an encoder-decoder without attention pooling; HybridNet trained with L_sv only, with
L_adv only, and with both (``--weights``: the error-model model, the default until issue 13),
all with the symmetry ensemble (core/hybridnet.correct_motion), and that model in a single
pass. These two tables are on error-model takes (the takes that model and its ablations were
trained on; the shipped default is in the third table). The ablations train with ``--config``
(only the ablated setting changed) and are cached under --ablations. The 4-view fit that
supervises L_sv is listed as the reference it learns from. Metrics on root-aligned joints of
the true skeleton: MPJPE and PA-MPJPE (mm), PCK@0.5 / PCK@0.3 (% of joints within that share
of the torso length). Also prints the detector error model next to the real residuals.

Second table, the robust optimization (core/optimize/refine.py) on HybridNet's output with the main
view's keypoints and silhouettes (perfect masks: the true body rasterized, so E_S is an upper
bound here), with each energy term switched off in turn, and without HybridNet. Metrics there
also need the global position: absolute MPJPE (no alignment), acceleration error (mm/frame^2),
foot sliding (mm/frame on frames where the true ankle moves under 0.5 cm/frame) and silhouette
IoU against the true mask.

Third table, the same held-out takes with their main view rendered and seen by the real
detector (synthetic_takes.detect_rendered: mediapipe, the label-flip fix, the calibrated
confidence of core/detect/confidence.py): the initial fit with mediapipe's visibility or the
calibrated confidence as C; HybridNet trained on the error model's takes (``--weights``, fed
visibility as it was trained), on detector takes with visibility as C
(``--detector-visibility-weights``, if present: the detector config with ``confidence =
"visibility"``), and on detector takes with the calibrated C (``--detector-weights``: the
shipped default); the paper's Tab. 3 ablations (no attention pooling, L_sv only, L_adv only)
trained on the detector takes (cached under --ablations/detector); and the robust
optimization after each (true silhouettes, mediapipe's world joints, the feet's contacts from
its landmarks), as the paper runs its ablations, plus the shipped pipeline without E_C. Foot
sliding (mm/frame where the true ankle moves under 5 mm/frame) and foot float (the heels'
median distance from the capture's own ground plane in those frames, mm) show the feet.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from challencap_blender.core.detect.contacts import HEELS
from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.detect.silhouette import Silhouettes
from challencap_blender.core.hybridnet.network import SHIPPED_WEIGHTS, correct_motion, load_generator, take_world_map
from challencap_blender.core.model.body import anny_template
from challencap_blender.core.model.filters import one_euro_quats
from challencap_blender.core.model.metrics import (
    acceleration_error,
    foot_sliding,
    mask_iou,
    mpjpe,
    pa_mpjpe,
    pck,
    still_ankles,
)
from challencap_blender.core.model.skeleton import JOINT_NAMES, Skeleton
from challencap_blender.core.optimize.ground import foot_offsets, motion_foot_positions
from challencap_blender.core.optimize.options import RefineOptions
from challencap_blender.core.optimize.refine import refine_motion
from challencap_blender.core.pipeline.stages import take_contacts
from challencap_blender.core.render.masks import render_masks
from challencap_blender.references.synthetic_takes import DETECTOR_MODEL, FPS, load_detector_model
from challencap_blender.training.dataset import PHENOTYPE_ORDER, DataConfig, load_or_build, load_or_build_video_takes
from challencap_blender.training.train import DEFAULT_CONFIG, TrainRun, load_config, train
from scripts.bench.harness import add_out, recorded, refine_take

ROOT = Path(__file__).resolve().parents[2]
ABLATIONS = {
    "enc-dec w/o attention pooling": {"model": {"attention_pooling": False}},
    "HybridNet, L_sv only": {"train": {"use_adv": False}},
    "HybridNet, L_adv only": {"train": {"use_sv": False}},
}
OPTIMIZATION_ROWS = {
    "HybridNet + robust optimization (full pipeline)": ("hybrid", {}),
    "  without E_2D": ("hybrid", {"terms": ("3d", "temporal", "silhouette")}),
    "  without E_T": ("hybrid", {"terms": ("3d", "2d", "silhouette")}),
    "  without E_S": ("hybrid", {"terms": ("3d", "2d", "temporal")}),
    "  without E_3D": ("hybrid", {"terms": ("2d", "temporal", "silhouette")}),
    "initial fit + robust optimization (no HybridNet)": ("init", {}),
}
EULER_GRID = [(c, b) for c in (0.25, 0.5, 1.0, 2.0, 4.0) for b in (0.0, 0.05, 0.3, 1.0)]


def joints(take: dict, quats: np.ndarray) -> np.ndarray:
    return Skeleton(take["rest_joints"]).joints_from_quats(quats, np.zeros((len(quats), 3)))


def scores(takes: list[dict], preds: list[np.ndarray]) -> dict[str, float]:
    """Metrics pooled over every frame of every take."""
    p = np.concatenate([joints(t, q) for t, q in zip(takes, preds, strict=False)])
    g = np.concatenate([joints(t, t["quats_gt"]) for t in takes])
    return {
        "MPJPE": 1000 * mpjpe(p, g),
        "PA-MPJPE": 1000 * pa_mpjpe(p, g),
        "PCK@0.5": pck(p, g, 0.5),
        "PCK@0.3": pck(p, g, 0.3),
    }


def _template_of(take: dict, cache: dict):
    key = tuple(np.asarray(take["phenotype"]).tolist())
    if key not in cache:
        cache[key] = anny_template(**dict(zip(PHENOTYPE_ORDER, key, strict=False)))
    return cache[key]


def full_scores(
    takes: list[dict], templates: dict, motions: list[tuple[np.ndarray, np.ndarray]], iou: bool, feet: bool = False
) -> dict[str, float]:
    """Metrics that need the global position too, pooled over the takes' frames; with ``feet``
    also the foot float: the median distance (mm) of the heels from the motion's own ground
    plane (capture's, from the take's contacts) in the frames where the true ankle is still."""
    abs_err, acc, slide, ious, n, float_mm = [], [], [], [], [], []
    for take, (q, t) in zip(takes, motions, strict=False):
        tpl = _template_of(take, templates)
        sk = tpl.skeleton
        pred, gt = sk.joints_from_quats(q, t), sk.joints_from_quats(take["quats_gt"], take["root_t_gt"])
        abs_err.append(np.linalg.norm(pred - gt, axis=-1).mean())
        rel = lambda x: x - x[:, :1]  # noqa: E731
        acc.append(acceleration_error(rel(pred), rel(gt)))
        contact = still_ankles(gt)
        slide.append(foot_sliding(pred, contact) if contact[1:].any() else np.nan)
        if feet:
            contacts, plane = take_contacts(
                tpl, q, t, take["landmarks"], take["landmarks_world"], take["keypoints"], FPS
            )
            heels = motion_foot_positions(sk, q, t, foot_offsets(tpl))[:, HEELS]
            float_mm.append(np.abs(heels @ plane[:3] + plane[3])[contact])
        if iou:
            masks = render_masks(tpl.skin(q, t), tpl.faces, take["K"], tuple(take["image_size"]))
            ious.append(mask_iou(masks.masks, take["masks"]))
        n.append(len(gt))
    w = np.array(n, float)
    avg = lambda v: float(np.nansum(np.array(v) * w) / w[np.isfinite(v)].sum())  # noqa: E731
    out = {"abs MPJPE": 1000 * avg(abs_err), "accel": 1000 * avg(acc), "foot sliding": 1000 * avg(slide)}
    if feet:
        out["foot float"] = 1000 * float(np.median(np.concatenate(float_mm)))
    if iou:
        out["IoU"] = avg(ious)
    return out


def optimization_table(video_takes: list[dict], hybrid: list[np.ndarray]) -> tuple[str, dict]:
    """The robust optimization's table (module docstring) and each row's motions."""
    templates: dict = {}
    rows: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {
        "initial fit": [(t["quats_init"], t["root_t_init"]) for t in video_takes],
        "HybridNet (error-model takes)": [(q, t["root_t_init"]) for t, q in zip(video_takes, hybrid, strict=False)],
    }
    timing = {}
    for name, (start, overrides) in OPTIMIZATION_ROWS.items():
        options = RefineOptions(**overrides)
        motions = []
        tick, frames = time.perf_counter(), 0
        for take, q_h in zip(video_takes, hybrid, strict=False):
            tpl = _template_of(take, templates)
            sil = Silhouettes(take["masks"], float(take["mask_scale"]), tuple(int(v) for v in take["image_size"]))
            q0 = q_h if start == "hybrid" else take["quats_init"]
            r = refine_motion(
                tpl,
                take["K"],
                q0,
                take["root_t_init"],
                Observations(take["keypoints"], take["conf"], silhouettes=sil),
                options=options,
            )
            motions.append((r.quats, r.root_t))
            frames += len(q0)
        timing[name] = (time.perf_counter() - tick) / frames
        rows[name] = motions
        print(f"optimization row '{name.strip()}' done", file=sys.stderr)
    base = None
    lines = [
        "| method | MPJPE (mm) | vs initial | PA-MPJPE (mm) | PCK@0.5 (%) | absolute MPJPE (mm) | "
        "accel error (mm/frame^2) | foot sliding (mm/frame) | silhouette IoU (%) | refine ms/frame |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    with_iou = (
        "initial fit",
        "HybridNet (error-model takes)",
        "HybridNet + robust optimization (full pipeline)",
        "  without E_S",
    )
    for name, motions in rows.items():
        s = scores(video_takes, [q for q, _ in motions])
        f = full_scores(video_takes, templates, motions, iou=name in with_iou)
        base = base or s["MPJPE"]
        cells = [
            f"{s['MPJPE']:.1f}",
            f"{100 * (s['MPJPE'] / base - 1):+.0f}%",
            f"{s['PA-MPJPE']:.1f}",
            f"{s['PCK@0.5']:.1f}",
            f"{f['abs MPJPE']:.1f}",
            f"{f['accel']:.1f}",
            f"{f['foot sliding']:.1f}",
            f"{f['IoU']:.1f}" if "IoU" in f else "-",
            f"{1000 * timing[name]:.1f}" if name in timing else "-",
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines), rows


def plot_clips(takes: list[dict], rows: dict, path: Path) -> None:
    """Per-clip MPJPE bars of the main rows (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clips = sorted({str(t["clip"]) for t in takes})
    names = list(rows)
    fig, ax = plt.subplots(figsize=(8, 4.2))
    width = 0.8 / len(names)
    for k, name in enumerate(names):
        vals = []
        for clip in clips:
            idx = [i for i, t in enumerate(takes) if str(t["clip"]) == clip]
            vals.append(scores([takes[i] for i in idx], [rows[name][i] for i in idx])["MPJPE"])
        ax.bar(np.arange(len(clips)) + k * width, vals, width, label=name)
    ax.set_xticks(np.arange(len(clips)) + 0.4 - width / 2, clips)
    ax.set_ylabel("MPJPE (mm, root-aligned)")
    ax.set_title("held-out clips and bodies")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def tune_one_euro(train_takes: list[dict]) -> tuple[float, float]:
    best = min(
        EULER_GRID,
        key=lambda cb: scores(train_takes, [one_euro_quats(t["quats_init"], FPS, *cb) for t in train_takes])["MPJPE"],
    )
    return best


def _same_run(a: dict, b: dict) -> bool:
    """Configs equal up to settings that only change speed (CPU threads); weights saved before
    the data's ``detector`` and ``confidence`` existed were error-model takes."""

    def strip(c):
        data = {"detector": "model", **c["data"]}
        if data["detector"] == "model":
            data.pop("confidence", None)
        return {**c, "data": data, "train": {k: v for k, v in c["train"].items() if k != "threads"}}

    return strip(a) == strip(b)


def _train_ablation(job) -> Path:
    config, path = job
    import torch

    torch.set_num_threads(config.train.threads or torch.get_num_threads())
    return train(config, path, run=TrainRun(progress=False), log=lambda m: print(f"{path.stem}: {m}", file=sys.stderr))


def ablation_weights(config_path: Path, folder: Path, retrain: bool, jobs: int) -> dict[str, Path]:
    """The ablations' weights, trained (``jobs`` at a time) where missing or stale."""
    out, todo = {}, []
    for name, overrides in ABLATIONS.items():
        config = load_config(config_path, **overrides)
        slug = name.split(",")[-1].strip().replace(" ", "-").replace("/", "")
        path = folder / f"{slug}.pt"
        if retrain or not path.exists() or not _same_run(load_generator(path)[1]["config"], config.to_dict()):
            if jobs > 1:
                config.train.threads = 1
            todo.append((config, path))
            print(f"training the ablation '{name}' -> {path}", file=sys.stderr)
        out[name] = path
    if jobs > 1 and len(todo) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
            list(pool.map(_train_ablation, todo))
    else:
        for job in todo:
            _train_ablation(job)
    return out


def detector_table() -> str:
    model = load_detector_model()
    real = json.loads(DETECTOR_MODEL.read_text()).get("real_residuals")
    rows = [
        "| joint | real residual median / p90 (torso) | fitted noise std (torso) | outliers (%) | "
        "outlier scale (torso) |",
        "|---|---:|---:|---:|---:|",
    ]
    for j, name in enumerate(JOINT_NAMES):
        r = f"{real['median'][j]:.3f} / {real['p90'][j]:.3f}" if real and real["median"][j] is not None else "-"
        rows.append(
            f"| {name} | {r} | {model.noise_std[j]:.4f} | {100 * model.outlier_rate[j]:.1f} | "
            f"{model.outlier_scale[j]:.3f} |"
        )
    rows.append("")
    rows.append(
        "left/right swaps: "
        + ", ".join(f"{k} {100 * v:.2f}%" for k, v in model.swap_rate.items())
        + f"; fitted on {model.samples} real detections (scripts/models/detector_error_model.py)"
    )
    return "\n".join(rows)


def _refined(take: dict, quats, root_t, conf, templates: dict, options: RefineOptions | None = None):
    """The robust optimization of (quats (T, 15, 4), root_t (T, 3)) on a video take's keypoints
    with confidence ``conf`` (T, 15), its true silhouettes, mediapipe's world joints and the
    feet's contacts from its landmarks (as capture makes them): (quats, root_t)."""
    r = refine_take(take, _template_of(take, templates), (quats, root_t), conf, options)
    return r.quats, r.root_t


def detector_section(args, emit) -> None:
    """The third table (module docstring)."""
    calibrated_config = load_config(args.detector_config).data
    visibility_config = DataConfig(**{**calibrated_config.__dict__, "confidence": "visibility"})
    cal = load_or_build("test", calibrated_config, workers=args.workers)
    vis = load_or_build("test", visibility_config, workers=args.workers)
    cal_takes = [cal.take(i) for i in range(len(cal))]
    # the same takes with visibility as C (a take the fit could not use with one C is skipped with
    # it, so match them by their true path)
    by_truth = {vis.take(i)["root_t_gt"].tobytes(): vis.take(i) for i in range(len(vis))}
    cal_takes = [t for t in cal_takes if t["root_t_gt"].tobytes() in by_truth]
    vis_takes = [by_truth[t["root_t_gt"].tobytes()] for t in cal_takes]
    video = load_or_build_video_takes("test", calibrated_config, workers=args.workers)
    kept = {t["root_t_gt"].tobytes() for t in cal_takes}
    video = [v for v in video if v["root_t_gt"].tobytes() in kept]
    if len(video) != len(cal_takes) or not all(
        np.array_equal(a["quats_init"], b["quats_init"]) for a, b in zip(cal_takes, video, strict=False)
    ):
        raise RuntimeError("the rendered held-out takes with keypoints and masks differ from the cached set")
    for take, v in zip(cal_takes, video, strict=False):
        v["clip"] = take["clip"]
    rows = {
        "initial fit, C = mediapipe visibility": ([t["quats_init"] for t in vis_takes], None),
        "initial fit, C = calibrated": ([t["quats_init"] for t in cal_takes], None),
    }
    nets = [("HybridNet trained on error-model takes", args.weights, cal_takes, "visibility", "conf")]
    if args.detector_visibility_weights.exists():
        nets.append(("HybridNet trained on detector takes, C = visibility", args.detector_visibility_weights,
                     vis_takes, "conf", "visibility"))  # fmt: skip
    nets.append(
        ("HybridNet trained on detector takes, C = calibrated", args.detector_weights, cal_takes, "conf", "conf")
    )
    if not args.skip_ablations:  # paper Tab. 3's ablations, trained on the detector takes, through the optimization
        for name, path in ablation_weights(
            args.detector_config, args.ablations / "detector", args.retrain, args.jobs
        ).items():
            nets.append((f"{name} (detector takes)", path, cal_takes, "conf", "conf"))
    templates: dict = {}
    for name, path, takes, c_net, c_2d in nets:
        G, _ = load_generator(path)
        preds = [correct_motion(t["quats_init"], t[c_net], G, world=take_world_map(t)) for t in takes]
        rows[name] = (preds, None)
        refined = [
            _refined(v, q, t["root_t_init"], v[c_2d], templates) for v, q, t in zip(video, preds, takes, strict=False)
        ]
        c_name = "calibrated" if c_2d == "conf" else "visibility"
        rows[f"{name} + robust optimization (E_2D with C = {c_name})"] = ([q for q, _ in refined], refined)
        if path == args.detector_weights and not args.skip_ablations:  # the shipped pipeline, new terms off in turn
            for term in ("contact",):
                off = RefineOptions(terms=tuple(k for k in RefineOptions().terms if k != term))
                refined = [
                    _refined(v, q, t["root_t_init"], v[c_2d], templates, off)
                    for v, q, t in zip(video, preds, takes, strict=False)
                ]
                rows[f"  ... without E_{term[0].upper()}"] = ([q for q, _ in refined], refined)
        print(f"detector rows of '{name}' done", file=sys.stderr)
    base = scores(cal_takes, rows["initial fit, C = mediapipe visibility"][0])["MPJPE"]
    frames = sum(len(t["quats_gt"]) for t in cal_takes)
    emit(f"Held-out takes seen by the real detector ({len(cal_takes)} takes, {frames} frames; main view "
         "rendered, mediapipe, label-flip fix; true silhouettes for E_S):")  # fmt: skip
    emit()
    emit(
        "| method | MPJPE (mm) | vs initial | PA-MPJPE (mm) | PCK@0.5 (%) | absolute MPJPE (mm) | accel (mm/frame^2) "
        "| foot sliding (mm/frame) | foot float (mm) |"
    )
    emit("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, (preds, motions) in rows.items():
        s = scores(cal_takes, preds)
        f = full_scores(video, templates, motions, iou=False, feet=True) if motions else {}
        cell = lambda k, f=f: f"{f[k]:.1f}" if f else "-"  # noqa: E731
        change = 100 * (s["MPJPE"] / base - 1)
        emit(f"| {name} | {s['MPJPE']:.1f} | {change:+.0f}% | {s['PA-MPJPE']:.1f} | {s['PCK@0.5']:.1f} | "
             f"{cell('abs MPJPE')} | {cell('accel')} | {cell('foot sliding')} | {cell('foot float')} |")  # fmt: skip
    emit()


def _motion_rows(args, takes, tuning, test) -> tuple[dict, dict]:
    """Each method's motions on the held-out takes (the initial fit, One-Euro, the ablations,
    the shipped error-model HybridNet, one pass and ensembled, the 4-view reference) and
    HybridNet's seconds per frame."""
    cutoff, beta = tune_one_euro(tuning)
    rows = {
        "initial fit (monocular)": [t["quats_init"] for t in takes],
        f"initial fit + One-Euro (min cutoff {cutoff} Hz, beta {beta})": [
            one_euro_quats(t["quats_init"], FPS, cutoff, beta) for t in takes
        ],
    }
    models = {} if args.skip_ablations else ablation_weights(args.config, args.ablations, args.retrain, args.jobs)
    models["HybridNet, L_sv + L_adv (error-model takes)"] = args.weights
    timing = {}
    for name, path in models.items():
        G, _ = load_generator(path)
        start = time.perf_counter()
        rows[name] = [correct_motion(t["quats_init"], t["conf"], G) for t in takes]
        timing[name] = (time.perf_counter() - start) / test.offsets[-1]
        if path == args.weights:
            rows["HybridNet (error-model takes), one pass: no symmetry ensemble"] = [
                correct_motion(t["quats_init"], t["conf"], G, ensemble=False) for t in takes
            ]
    rows["(reference: 4-view fit, the L_sv supervision)"] = [t["quats_sv"] for t in takes]
    return rows, timing


def _per_clip(emit, takes, rows: dict, show: list[str], clips: list[str]) -> None:
    """The MPJPE of the ``show`` methods on each held-out clip."""
    emit("Per held-out clip, MPJPE (mm):")
    emit("| clip | frames | " + " | ".join(show) + " |")
    emit("|---|---:|" + "---:|" * len(show))
    for clip in clips:
        idx = [i for i, t in enumerate(takes) if t["clip"] == clip]
        sub = [takes[i] for i in idx]
        vals = [scores(sub, [rows[k][i] for i in idx])["MPJPE"] for k in show]
        emit(f"| {clip} | {sum(len(t['quats_gt']) for t in sub)} | " + " | ".join(f"{v:.1f}" for v in vals) + " |")


def _in_distribution(emit, weights, tuning) -> None:
    """The error-model HybridNet on training takes (every 8th), one pass and ensembled."""
    G, _ = load_generator(weights)
    seen = {
        "initial fit": [t["quats_init"] for t in tuning],
        "one pass": [correct_motion(t["quats_init"], t["conf"], G, ensemble=False) for t in tuning],
        "ensemble": [correct_motion(t["quats_init"], t["conf"], G) for t in tuning],
    }
    seen_mpjpe = {k: scores(tuning, v)["MPJPE"] for k, v in seen.items()}
    emit(
        f"In distribution, on {len(tuning)} training takes (every 8th): MPJPE initial fit "
        f"{seen_mpjpe['initial fit']:.1f} mm, error-model HybridNet one pass {seen_mpjpe['one pass']:.1f} "
        f"({100 * (seen_mpjpe['one pass'] / seen_mpjpe['initial fit'] - 1):+.0f}%), ensemble "
        f"{seen_mpjpe['ensemble']:.1f} ({100 * (seen_mpjpe['ensemble'] / seen_mpjpe['initial fit'] - 1):+.0f}%)"
    )


def _arguments() -> argparse.Namespace:
    """The command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    package = ROOT / "challencap_blender"
    parser.add_argument("--config", type=Path, default=package / "training" / "configs" / "hybridnet_error_model.toml")
    parser.add_argument("--weights", type=Path, default=package / "weights" / "hybridnet_error_model.pt")
    parser.add_argument("--ablations", type=Path, default=ROOT / "out" / "ablations")
    parser.add_argument("--retrain", action="store_true", help="retrain the ablations even if cached")
    parser.add_argument(
        "--skip-ablations",
        action="store_true",
        help="leave out the rows of the trained ablations (no training: a quick rerun)",
    )
    parser.add_argument("--skip-detector", action="store_true", help="leave out the detector takes' table")
    parser.add_argument("--only-detector", action="store_true", help="only the detector takes' table")
    parser.add_argument("--detector-config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--detector-weights", type=Path, default=SHIPPED_WEIGHTS)
    parser.add_argument(
        "--detector-visibility-weights", type=Path, default=ROOT / "out" / "ablations" / "detector-visibility.pt"
    )
    parser.add_argument("--workers", type=int, default=2, help="processes building takes if not cached")
    parser.add_argument("--jobs", type=int, default=1, help="ablations trained at once (1 CPU thread each)")
    add_out(parser, ROOT / "out" / "benchmark", "where accuracy.md and plots go")
    return parser.parse_args()


def main() -> None:
    args = _arguments()
    report: list[str] = []

    def emit(line: str = "") -> None:
        print(line)
        report.append(line)

    if args.only_detector:
        detector_section(args, emit)
        return
    config = load_config(args.config)
    tick = time.perf_counter()
    test = load_or_build("test", config.data, workers=args.workers)
    train_set = load_or_build("train", config.data, workers=args.workers)
    takes = [test.take(i) for i in range(len(test))]
    tuning = [train_set.take(i) for i in range(0, len(train_set), 8)]
    print(
        f"{len(takes)} held-out takes ({test.offsets[-1]} frames, clips {', '.join(sorted(set(test.clips)))}); "
        f"data ready in {time.perf_counter() - tick:.0f} s",
        file=sys.stderr,
    )

    rows, timing = _motion_rows(args, takes, tuning, test)
    base = scores(takes, rows["initial fit (monocular)"])["MPJPE"]
    emit("| method | MPJPE (mm) | vs initial | PA-MPJPE (mm) | PCK@0.5 (%) | PCK@0.3 (%) |")
    emit("|---|---:|---:|---:|---:|---:|")
    for name, preds in rows.items():
        s = scores(takes, preds)
        emit(
            f"| {name} | {s['MPJPE']:.1f} | {100 * (s['MPJPE'] / base - 1):+.0f}% | {s['PA-MPJPE']:.1f} | "
            f"{s['PCK@0.5']:.1f} | {s['PCK@0.3']:.1f} |"
        )
    emit()
    video_takes = load_or_build_video_takes("test", config.data, workers=args.workers)
    if not all(np.array_equal(a["quats_init"], b["quats_init"]) for a, b in zip(takes, video_takes, strict=False)):
        raise RuntimeError("the held-out takes with keypoints and masks differ from the cached set: clear the cache")
    for take, video in zip(takes, video_takes, strict=False):
        video["clip"] = take["clip"]
    shipped = "HybridNet, L_sv + L_adv (error-model takes)"
    table, opt_rows = optimization_table(video_takes, rows[shipped])
    emit("Robust optimization on the held-out takes (main view's keypoints + true silhouettes):")
    emit()
    emit(table)
    emit()
    full = "HybridNet + robust optimization (full pipeline)"
    rows[full] = [q for q, _ in opt_rows[full]]
    show = ["initial fit (monocular)", next(k for k in rows if "One-Euro" in k), shipped, full]
    _per_clip(emit, takes, rows, show, sorted(set(test.clips)))
    emit()
    args.out.mkdir(parents=True, exist_ok=True)
    plot_clips(takes, {k: rows[k] for k in show}, args.out / "accuracy_per_clip.png")
    emit(f"(plot: {args.out / 'accuracy_per_clip.png'})")
    emit()
    _in_distribution(emit, args.weights, tuning)
    emit()
    if not args.skip_detector:
        detector_section(args, emit)
    emit(f"HybridNet inference: {1000 * timing[shipped]:.2f} ms/frame on this CPU")
    emit()
    emit("Detector error model (mediapipe on the 4 real pose2sim views):")
    emit(detector_table())
    (args.out / "accuracy.md").write_text("\n".join(report) + "\n")
    print(f"wrote {args.out / 'accuracy.md'}", file=sys.stderr)


if __name__ == "__main__":
    with recorded("accuracy"):
        main()
