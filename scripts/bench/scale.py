#!/usr/bin/env python
"""Scale on this machine: the batch's takes per hour on 1 and 2 workers (the local process pool
and Ray), and HybridNet training's throughput in 1 and 2 DistributedDataParallel processes.

    .venv/bin/python -m scripts.bench.scale [--takes 4] [--frames 60] [--iterations 20]

Batch: ``--takes`` slices of ``--frames`` frames of the demo clip, every stage and every output
(.blend/.fbx/.glb/.bvh included), as ``bake`` runs them: once with ``--workers 1``, once with
``--workers 2``, once with ``--engine ray`` on a local cluster of 2 CPUs; each run in a fresh
folder, timed from the call to its return (process starts, model loading, Ray's start
included). Training: the shipped configuration's model, batch and window, on random motion
maps (the speed does not depend on their content), ``--iterations`` steps after one epoch of
warm-up, in 1 and in 2 gloo processes (the cores shared out). Prints markdown tables.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from scripts.bench.harness import add_frames, recorded

ROOT = Path(__file__).resolve().parents[2]


def batch_rates(takes: int, frames: int) -> list[tuple[str, int, float]]:
    """(engine, workers, seconds) of one batch of ``takes`` demo slices on each engine."""
    from challencap_blender.batch import load_jobs, run_batch
    from challencap_blender.core.pipeline.demo import demo_clip

    video, _ = demo_clip()
    out = []
    for engine, workers in (("local", 1), ("local", 2), ("ray", 2)):
        with tempfile.TemporaryDirectory() as tmp:
            jobs = Path(tmp) / "jobs.toml"
            body = 'out = "captures"\n[defaults]\nfov = 35.0\n'
            for i in range(takes):
                start = (i * frames) % 40  # the demo has 100 frames: overlapping slices, each its own take
                body += f'[[take]]\nvideo = "{video}"\nname = "t{i}"\nframes = "{start}:{start + frames}"\n'
            jobs.write_text(body)
            if engine == "ray":
                import ray

                ray.init(num_cpus=workers, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
            tick = time.perf_counter()
            rows = run_batch(load_jobs(jobs), workers=workers, engine=engine, log=lambda m: None)
            seconds = time.perf_counter() - tick
            if engine == "ray":
                ray.shutdown()
            failed = [r["error"] for r in rows if r["status"] != "done"]
            if failed:
                raise SystemExit(f"{engine} x{workers}: {failed}")
        out.append((engine, workers, seconds))
    return out


def training_rates(iterations: int) -> list[tuple[int, float]]:
    """(processes, seconds per step, global batch) of the shipped configuration's training on
    random maps."""
    from challencap_blender.core.model.body import anny_template
    from challencap_blender.training.dataset import TakeSet
    from challencap_blender.training.train import load_config, train

    rng = np.random.default_rng(0)
    n, T = 8, 400

    def quats(*shape):
        q = rng.normal(size=(*shape, 4))
        return q / np.linalg.norm(q, axis=-1, keepdims=True)

    arrays = {
        "quats_init": quats(n * T, 15), "quats_sv": quats(n * T, 15), "quats_gt": quats(n * T, 15),
        "conf": rng.uniform(size=(n * T, 15)), "visible": np.ones((n * T, 15)),
        "root_t_init": rng.normal(size=(n * T, 3)), "root_t_sv": rng.normal(size=(n * T, 3)),
        "root_t_gt": rng.normal(size=(n * T, 3)), "world": rng.normal(scale=0.3, size=(n * T, 15, 3)),
    }  # fmt: skip
    rest = np.repeat(anny_template().skeleton.rest_joints[None], n, axis=0)
    data = TakeSet(
        arrays, np.arange(n + 1) * T, [f"random{i}" for i in range(n)], rest, quats(2000, 15), np.array([0, 2000])
    )
    out = []
    for processes in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            seconds = []
            for epochs in (1, 2):  # the second run's extra epoch, less the first's: one epoch's steps, warm
                config = load_config(train={"epochs": epochs, "iterations_per_epoch": iterations, "init_fit": "stored"})
                tick = time.perf_counter()
                train(config, Path(tmp) / f"g{epochs}.pt", data=data, progress=False, log=lambda m: None, ddp=processes)
                seconds.append(time.perf_counter() - tick)
        out.append((processes, (seconds[1] - seconds[0]) / iterations, load_config().train.batch))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--takes", type=int, default=4)
    add_frames(parser, 60)
    parser.add_argument("--iterations", type=int, default=20)
    args = parser.parse_args()
    print(f"Batch: {args.takes} takes of {args.frames} frames, every stage and output\n")
    print("| engine | workers | seconds | takes per hour | speed-up |")
    print("|---|---:|---:|---:|---:|")
    rates = batch_rates(args.takes, args.frames)
    for engine, workers, seconds in rates:
        per_hour, speed_up = 3600 * args.takes / seconds, rates[0][2] / seconds
        print(f"| {engine} | {workers} | {seconds:.1f} | {per_hour:.0f} | {speed_up:.2f} |", flush=True)
    print("\nTraining: the shipped configuration, one step = one global batch\n")
    print("| processes | s per step | windows per second | speed-up |")
    print("|---:|---:|---:|---:|")
    steps = training_rates(args.iterations)
    for processes, per_step, batch in steps:
        print(f"| {processes} | {per_step:.3f} | {batch / per_step:.0f} | {steps[0][1] / per_step:.2f} |", flush=True)


if __name__ == "__main__":
    with recorded("scale"):
        main()
