#!/usr/bin/env python
"""HybridNet against its baselines and ablations on the held-out synthetic takes (paper Tab. 3).

    .venv/bin/python scripts/benchmark_accuracy.py [--config challencap_blender/training/configs/hybridnet.toml]
        [--weights challencap_blender/weights/hybridnet.pt] [--ablations out/ablations] [--retrain] [--jobs 2]

Held out: whole clips (backflip, cartwheel, roll, spinkick) on body shapes never seen in
training (training/dataset.py). Rows: the initial monocular fit; the same + One-Euro smoothing
(its two parameters chosen by grid search on training takes, the best a VIBE/ROMP user could
tune); an encoder-decoder without attention pooling; HybridNet trained with L_sv only, with
L_adv only, and with both (the shipped weights), all with the symmetry ensemble
(core/hybridnet.refine), and the shipped weights in a single pass. The ablations train with the shipped config
(only the ablated setting changed) and are cached under --ablations. The 4-view fit that
supervises L_sv is listed as the reference it learns from. Metrics on root-aligned joints of
the true skeleton: MPJPE and PA-MPJPE (mm), PCK@0.5 / PCK@0.3 (% of joints within that share
of the torso length). Also prints the detector error model next to the real residuals.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from challencap_blender.core.filters import one_euro_quats  # noqa: E402
from challencap_blender.core.hybridnet import SHIPPED_WEIGHTS, load_generator, refine  # noqa: E402
from challencap_blender.core.metrics import mpjpe, pa_mpjpe, pck  # noqa: E402
from challencap_blender.core.skeleton import JOINT_NAMES, Skeleton  # noqa: E402
from challencap_blender.training.dataset import load_or_build  # noqa: E402
from challencap_blender.references.takes import DETECTOR_MODEL, FPS, load_detector_model  # noqa: E402
from challencap_blender.training.train import DEFAULT_CONFIG, load_config, train  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ABLATIONS = {
    "enc-dec w/o attention pooling": {"model": {"attention_pooling": False}},
    "HybridNet, L_sv only": {"train": {"use_adv": False}},
    "HybridNet, L_adv only": {"train": {"use_sv": False}},
}
EULER_GRID = [(c, b) for c in (0.25, 0.5, 1.0, 2.0, 4.0) for b in (0.0, 0.05, 0.3, 1.0)]


def joints(take: dict, quats: np.ndarray) -> np.ndarray:
    return Skeleton(take["rest_joints"]).joints_from_quats(quats, np.zeros((len(quats), 3)))


def scores(takes: list[dict], preds: list[np.ndarray]) -> dict[str, float]:
    """Metrics pooled over every frame of every take."""
    p = np.concatenate([joints(t, q) for t, q in zip(takes, preds)])
    g = np.concatenate([joints(t, t["quats_gt"]) for t in takes])
    return {"MPJPE": 1000 * mpjpe(p, g), "PA-MPJPE": 1000 * pa_mpjpe(p, g), "PCK@0.5": pck(p, g, 0.5),
            "PCK@0.3": pck(p, g, 0.3)}


def tune_one_euro(train_takes: list[dict]) -> tuple[float, float]:
    best = min(EULER_GRID, key=lambda cb: scores(train_takes, [one_euro_quats(t["quats_init"], FPS, *cb)
                                                               for t in train_takes])["MPJPE"])
    return best


def _same_run(a: dict, b: dict) -> bool:
    """Configs equal up to settings that only change speed (CPU threads)."""
    strip = lambda c: {**c, "train": {k: v for k, v in c["train"].items() if k != "threads"}}  # noqa: E731
    return strip(a) == strip(b)


def _train_ablation(job) -> Path:
    config, path = job
    import torch

    torch.set_num_threads(config.train.threads or torch.get_num_threads())
    return train(config, path, progress=False, log=lambda m: print(f"{path.stem}: {m}", file=sys.stderr))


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
    rows = ["| joint | real residual median / p90 (torso) | fitted noise std (torso) | outliers (%) | "
            "outlier scale (torso) |", "|---|---:|---:|---:|---:|"]
    for j, name in enumerate(JOINT_NAMES):
        r = f"{real['median'][j]:.3f} / {real['p90'][j]:.3f}" if real and real["median"][j] is not None else "-"
        rows.append(f"| {name} | {r} | {model.noise_std[j]:.4f} | {100 * model.outlier_rate[j]:.1f} | "
                    f"{model.outlier_scale[j]:.3f} |")
    rows.append("")
    rows.append("left/right swaps: " + ", ".join(f"{k} {100 * v:.2f}%" for k, v in model.swap_rate.items())
                + f"; fitted on {model.samples} real detections (scripts/detector_error_model.py)")
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--weights", type=Path, default=SHIPPED_WEIGHTS)
    parser.add_argument("--ablations", type=Path, default=ROOT / "out" / "ablations")
    parser.add_argument("--retrain", action="store_true", help="retrain the ablations even if cached")
    parser.add_argument("--workers", type=int, default=2, help="processes building takes if not cached")
    parser.add_argument("--jobs", type=int, default=1, help="ablations trained at once (1 CPU thread each)")
    args = parser.parse_args()
    config = load_config(args.config)
    tick = time.perf_counter()
    test = load_or_build("test", config.data, workers=args.workers)
    train_set = load_or_build("train", config.data, workers=args.workers)
    takes = [test.take(i) for i in range(len(test))]
    tuning = [train_set.take(i) for i in range(0, len(train_set), 8)]
    print(f"{len(takes)} held-out takes ({test.offsets[-1]} frames, clips {', '.join(sorted(set(test.clips)))}); "
          f"data ready in {time.perf_counter() - tick:.0f} s", file=sys.stderr)

    cutoff, beta = tune_one_euro(tuning)
    rows = {"initial fit (monocular)": [t["quats_init"] for t in takes],
            f"initial fit + One-Euro (min cutoff {cutoff} Hz, beta {beta})":
                [one_euro_quats(t["quats_init"], FPS, cutoff, beta) for t in takes]}
    models = ablation_weights(args.config, args.ablations, args.retrain, args.jobs)
    models["HybridNet, L_sv + L_adv (shipped)"] = args.weights
    timing = {}
    for name, path in models.items():
        G, _ = load_generator(path)
        start = time.perf_counter()
        rows[name] = [refine(t["quats_init"], t["conf"], G) for t in takes]
        timing[name] = (time.perf_counter() - start) / test.offsets[-1]
        if path == args.weights:
            rows["HybridNet (shipped), one pass: no symmetry ensemble"] = [
                refine(t["quats_init"], t["conf"], G, ensemble=False) for t in takes]
    rows["(reference: 4-view fit, the L_sv supervision)"] = [t["quats_sv"] for t in takes]

    base = scores(takes, rows["initial fit (monocular)"])["MPJPE"]
    print("| method | MPJPE (mm) | vs initial | PA-MPJPE (mm) | PCK@0.5 (%) | PCK@0.3 (%) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, preds in rows.items():
        s = scores(takes, preds)
        print(f"| {name} | {s['MPJPE']:.1f} | {100 * (s['MPJPE'] / base - 1):+.0f}% | {s['PA-MPJPE']:.1f} | "
              f"{s['PCK@0.5']:.1f} | {s['PCK@0.3']:.1f} |")
    print()
    print("Per held-out clip, MPJPE (mm):")
    clips = sorted(set(test.clips))
    show = ["initial fit (monocular)", next(k for k in rows if "One-Euro" in k), "HybridNet, L_sv + L_adv (shipped)"]
    print("| clip | frames | " + " | ".join(show) + " |")
    print("|---|---:|" + "---:|" * len(show))
    for clip in clips:
        idx = [i for i, t in enumerate(takes) if t["clip"] == clip]
        sub = [takes[i] for i in idx]
        vals = [scores(sub, [rows[k][i] for i in idx])["MPJPE"] for k in show]
        print(f"| {clip} | {sum(len(t['quats_gt']) for t in sub)} | " + " | ".join(f"{v:.1f}" for v in vals) + " |")
    print()
    shipped = "HybridNet, L_sv + L_adv (shipped)"
    G, _ = load_generator(args.weights)
    seen = {"initial fit": [t["quats_init"] for t in tuning],
            "one pass": [refine(t["quats_init"], t["conf"], G, ensemble=False) for t in tuning],
            "ensemble": [refine(t["quats_init"], t["conf"], G) for t in tuning]}
    seen_mpjpe = {k: scores(tuning, v)["MPJPE"] for k, v in seen.items()}
    print(f"In distribution, on {len(tuning)} training takes (every 8th): MPJPE initial fit "
          f"{seen_mpjpe['initial fit']:.1f} mm, shipped HybridNet one pass {seen_mpjpe['one pass']:.1f} "
          f"({100 * (seen_mpjpe['one pass'] / seen_mpjpe['initial fit'] - 1):+.0f}%), ensemble "
          f"{seen_mpjpe['ensemble']:.1f} ({100 * (seen_mpjpe['ensemble'] / seen_mpjpe['initial fit'] - 1):+.0f}%)")
    print()
    print(f"HybridNet inference: {1000 * timing[shipped]:.2f} ms/frame on this CPU")
    print()
    print("Detector error model (mediapipe on the 4 real pose2sim views):")
    print(detector_table())


if __name__ == "__main__":
    main()
