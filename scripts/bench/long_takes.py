#!/usr/bin/env python
"""Long takes: peak memory and time of capture's solving stages against the take's length.

    .venv/bin/python -m scripts.bench.long_takes [--frames 1000,10000,36000,108000] [--source DIR]
        [--silhouettes] [--options JSON] [--capture [--scale S] [--workers N] [--log FILE]]

The demo clip's detections (a capture folder's ``detections.npz`` and ``motion.npz``; by default
a fresh ``capture --demo --no-blender`` into a temporary folder) are looped back and forth to
each length, then every stage after detection runs on them as capture runs it (with
``--silhouettes`` the demo's masks, looped alike, feed E_S; otherwise it is off): the initial
fit, HybridNet, the wrists and ankles, the robust optimization with world landmarks and
contacts, the ground plane and flat feet. Each length runs in a fresh process, so its peak RSS
(``ru_maxrss``) is its own. Detection is not part of this table. Prints a markdown table:
frames, peak RSS (MB), seconds, ms per frame, and the seconds of the fit, HybridNet, the body
fit and the optimization.

``--capture`` measures the whole ``capture`` instead: the demo video looped to each length
(``--scale``: its frames resized, so an hour of it detects in less time), detection in the
capture's own process (``--workers 1``, so its memory is counted) or in ``--workers``
processes (their largest peak is its own column), every stage and every output (motion.npz,
detections.npz, the overlay video, the contact sheet). ``--log FILE`` gets the capture's and
its workers' resident memory every 30 s.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from scripts.bench.harness import add_frames, recorded

ROOT = Path(__file__).resolve().parents[2]


def run_one(source: Path, frames: int, silhouettes: bool, overrides: dict) -> dict:
    """The solving stages on ``frames`` looped frames (in this process), with the demo's masks
    looped alike where ``silhouettes``; ``overrides``: further options (CaptureOptions.from_dict)."""
    import resource

    import numpy as np

    from challencap_blender.core.detect.observations import Observations
    from challencap_blender.core.io.detections import RefineInputs
    from challencap_blender.core.pipeline.options import CaptureOptions
    from challencap_blender.core.pipeline.stages import solve_stages

    inputs = RefineInputs.load(source / "detections.npz")
    seen = inputs.observations
    T0 = len(seen)
    order = np.concatenate([np.arange(T0), np.arange(T0)[::-1]])
    idx = np.resize(order, frames)

    def loop(a):
        return None if a is None else np.asarray(a)[idx]

    options = CaptureOptions.from_dict({"silhouettes": silhouettes} | overrides)
    looped = Observations(
        loop(seen.keypoints), loop(seen.confidence), world=loop(seen.world), contacts=loop(seen.contacts),
        landmarks=loop(seen.landmarks), landmarks_world=loop(seen.landmarks_world), distortion=seen.distortion,
        silhouettes=seen.silhouettes.subset(idx) if silhouettes and seen.silhouettes is not None else None,
    )  # fmt: skip
    tick = time.perf_counter()
    stages = solve_stages(inputs.template, inputs.camera, looped, options)
    seconds = time.perf_counter() - tick
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: kB
    return {"frames": frames, "peak_mb": peak_mb, "seconds": seconds, "timings": stages.timings}


def rss_mb(pid: int | str = "self") -> float:
    """A process's resident memory now (MB; 0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def children_mb() -> list[float]:
    """The resident memory (MB) of each of this process's children (the detection workers)."""
    pids = []
    for task in Path("/proc/self/task").iterdir():
        with contextlib.suppress(OSError):
            pids += (task / "children").read_text().split()
    return [rss_mb(pid) for pid in pids]


def log_memory(log: Path, every: float, stop: threading.Event) -> None:
    """Append ``seconds, this process's RSS, each child's RSS`` (MB) to ``log`` every ``every`` s."""
    tick = time.perf_counter()
    with open(log, "a") as out:
        while not stop.wait(every):
            kids = " ".join(f"{mb:.0f}" for mb in children_mb())
            out.write(f"{time.perf_counter() - tick:.0f} s: {rss_mb():.0f} MB; workers {kids or '-'}\n")
            out.flush()


def capture_one(frames: int, overrides: dict, scale: float = 1.0, workers: int = 1, log: Path | None = None) -> dict:
    """The whole ``capture`` (every stage, every output) of the demo clip looped forth and back
    to ``frames`` frames (in this process), its frames resized by ``scale``, with ``workers``
    detection processes (1: detection in this process, so its memory is counted here). ``log``:
    a file that gets this process's and the workers' RSS every 30 s."""
    import resource

    from challencap_blender.cli import main as cli
    from challencap_blender.core.pipeline.demo import demo_clip, looped_demo_clip

    stop = threading.Event()
    if log is not None:
        threading.Thread(target=log_memory, args=(log, 30.0, stop), daemon=True).start()
    with tempfile.TemporaryDirectory() as tmp:
        video = looped_demo_clip(Path(tmp) / "looped.mp4", frames, scale)
        K = demo_clip()[1].K * [[scale], [scale], [1]]
        argv = ["capture", str(video), "--out", str(Path(tmp) / "out"), "--quiet", "--no-blender", "--detect-workers",
                str(workers), "--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"]  # fmt: skip
        for key, value in overrides.items():
            argv += ["--" + key.replace("_", "-"), str(value)]
        tick = time.perf_counter()
        code = cli(argv)
        seconds = time.perf_counter() - tick
    stop.set()
    if code != 0:
        raise SystemExit(f"capture failed with exit code {code}")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: kB
    workers_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024 if workers > 1 else 0.0
    return {"frames": frames, "peak_mb": peak_mb, "workers_peak_mb": workers_mb, "seconds": seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_frames(parser, "1000,10000,36000,108000")
    parser.add_argument("--source", type=Path, default=None, help="a capture folder (default: capture the demo)")
    parser.add_argument("--silhouettes", action="store_true", help="with E_S on the demo's masks, looped alike")
    parser.add_argument("--options", default="{}", help="JSON options over the defaults, e.g. refine.window_frames")
    parser.add_argument(
        "--capture", action="store_true",
        help="the whole capture of the looped demo video instead (detection in one process; --options: flat CLI keys)",
    )  # fmt: skip
    parser.add_argument("--scale", type=float, default=1.0, help="--capture: the demo's frames resized by this")
    parser.add_argument("--workers", type=int, default=1, help="--capture: detection processes (1: in the capture's)")
    parser.add_argument("--log", type=Path, default=None, help="--capture: a file that gets the RSS every 30 s")
    parser.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)  # the child process
    args = parser.parse_args()
    if args.one is not None:
        if args.capture:
            print(json.dumps(capture_one(args.one, json.loads(args.options), args.scale, args.workers, args.log)))
        else:
            print(json.dumps(run_one(args.source, args.one, args.silhouettes, json.loads(args.options))))
        return
    if args.capture:
        print(f"frames resized by {args.scale:g}; {args.workers} detection process(es)\n")
        print("| frames | peak RSS (MB) | largest detection worker's peak RSS (MB) | seconds | ms/frame |")
        print("|---:|---:|---:|---:|---:|")
        for n in (int(v) for v in args.frames.split(",")):
            out = subprocess.run(
                [sys.executable, __file__, "--capture", "--one", str(n), "--options", args.options, "--scale",
                 str(args.scale), "--workers", str(args.workers)] + (["--log", str(args.log)] if args.log else []),
                check=True, capture_output=True, text=True,
            )  # fmt: skip
            r = json.loads(out.stdout.strip().splitlines()[-1])
            workers = f"{r['workers_peak_mb']:.0f}" if args.workers > 1 else "-"
            print(f"| {n:,} | {r['peak_mb']:.0f} | {workers} | {r['seconds']:.1f} | {1000 * r['seconds'] / n:.2f} |",
                  flush=True)  # fmt: skip
        return
    with tempfile.TemporaryDirectory() as tmp:
        source = args.source
        if source is None:
            source = Path(tmp) / "demo"
            subprocess.run(
                [sys.executable, "-m", "challencap_blender", "capture", "--demo", "--out", str(source), "--quiet",
                 "--no-blender"], check=True, cwd=ROOT, capture_output=True,
            )  # fmt: skip
        print("| frames | peak RSS (MB) | seconds | ms/frame | fit s | HybridNet s | body s | optimization s |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|")
        for n in (int(v) for v in args.frames.split(",")):
            out = subprocess.run(
                [sys.executable, __file__, "--source", str(source), "--one", str(n), "--options", args.options]
                + ["--silhouettes"] * args.silhouettes,
                check=True, capture_output=True, text=True,
            )  # fmt: skip
            r = json.loads(out.stdout.strip().splitlines()[-1])
            stage = " | ".join(f"{r['timings'].get(k, 0.0):.1f}" for k in ("fit", "hybrid", "shape", "refine"))
            print(
                f"| {n:,} | {r['peak_mb']:.0f} | {r['seconds']:.1f} | {1000 * r['seconds'] / n:.2f} | {stage} |",
                flush=True,
            )


if __name__ == "__main__":
    with recorded("long_takes"):
        main()
