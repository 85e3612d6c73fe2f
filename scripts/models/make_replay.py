#!/usr/bin/env python
"""The replay set fine-tuning mixes in (train --finetune), so the prior does not forget what it
learned: every Nth take of the shipped weights' own training set (its config, as saved in
weights/hybridnet.pt), rendered and detected exactly as that set was (training/dataset.py), and
its marker references; written as weights/replay.npz (training/dataset.TakeSet, float32).

    .venv/bin/python -m scripts.models.make_replay [--every 30] [--markers-every 4] [--workers 2]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from challencap_blender.core.hybridnet.network import SHIPPED_WEIGHTS, read_weights
from challencap_blender.core.util.paths import WEIGHTS
from challencap_blender.training import dataset
from challencap_blender.training.train import Config

KEEP = ("quats_init", "conf", "root_t_init", "quats_sv", "root_t_sv", "quats_gt", "root_t_gt", "visible", "world")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every", type=int, default=30, help="keep every Nth training take")
    parser.add_argument("--markers-every", type=int, default=4, help="keep every Nth marker reference")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(WEIGHTS / "replay.npz"))
    args = parser.parse_args()
    config = Config.from_dict(read_weights(SHIPPED_WEIGHTS)["config"]).data
    specs = dataset.take_specs("train", config)[:: args.every]
    start = time.perf_counter()
    jobs = [(s, b, config.detector, config.confidence) for s, b in specs]
    context = mp.get_context("spawn")
    with ProcessPoolExecutor(args.workers, mp_context=context, initializer=dataset._init_worker) as pool:
        takes = [t for t in pool.map(dataset._make_take, jobs) if t is not None]
        rng = np.random.default_rng(config.seed + 2)  # build_split's marker draws, in its order
        bodies = dataset.train_bodies(config)
        markers = []
        for clip in dataset.TRAIN_CLIPS:
            for _ in range(config.markers_per_clip):
                body = bodies[int(rng.integers(len(bodies)))]
                markers.append((clip, body, int(rng.integers(2**31)), float(rng.uniform(*config.speed))))
        markers = markers[:: args.markers_every]
        marker_motions = list(pool.map(dataset._make_marker, markers))
    lengths = [len(t["quats_init"]) for t in takes]
    data = dataset.TakeSet(
        {k: np.concatenate([t[k] for t in takes]).astype(np.float32 if k != "visible" else bool) for k in KEEP},
        np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        [str(t["clip"]) for t in takes],
        np.stack([t["rest_joints"] for t in takes]).astype(np.float32),
        np.concatenate(marker_motions).astype(np.float32),
        np.concatenate([[0], np.cumsum([len(m) for m in marker_motions])]).astype(np.int64),
    )
    path = data.save(args.out)
    print(f"{len(takes)} takes ({sum(lengths)} frames), {len(data.markers)} marker frames -> {path} "
          f"({path.stat().st_size / 1e6:.1f} MB, {time.perf_counter() - start:.0f} s)")  # fmt: skip


if __name__ == "__main__":
    main()
