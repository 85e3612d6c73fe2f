"""Headless batch capture: a jobs file -> per take motion.npz, .blend, .fbx, .glb, .bvh.

    python -m challencap_blender bake --jobs jobs.toml [--workers N] [--limit N] [--force]
        [--engine local|ray] [--address ADDR]
    blender -b -P scripts/batch_bake.py -- --jobs jobs.toml

The jobs file (TOML; paths relative to it)::

    out = "captures"            # one folder per take under it
    workers = 2                 # takes captured at once, each in its own process (default 1)
    [defaults]                  # any capture option by its key (core/pipeline/options.py; the same names as
    fov_deg = 60                #   the CLI flags with '_' for '-'), flat or as a group table
    lambda_t = 10.0             #   such as [defaults.optimization]
    [[take]]
    video = "clips/kick.mp4"
    name = "kick"               # default: the video's name
    frames = "0:300"
    [[folder]]                  # every video of a folder, with the defaults
    path = "clips/more"
    pattern = "*.mp4"

Resumable: a take whose folder holds ``take.json`` (written last) is skipped, every output is
written under a temporary name and renamed, and an interrupted take continues from the stages
it finished (their checkpoints, core/io/checkpoints.py). With several takes at a time, each take's
detection runs in one stream (``detect_workers = 1``) unless its job sets it. The run
ends with ``summary.json`` and ``summary.csv`` in ``out``: status, seconds, frames and fit
quality (median reprojection error of the final motion, px) of every take. Each take.json also
keeps the capture's provenance (``options``: resolved options, version, HybridNet weights hash).

Engines: ``local`` (the default) captures ``workers`` takes at once in a process pool on this
machine. ``ray`` makes each take a Ray task (``--address``: a running cluster's, e.g.
``ray://head:10001`` or ``auto``; none: a local cluster of this machine's cores), declared
with TAKE_CPUS CPUs, TAKE_MEMORY bytes and a GPU where its HybridNet runs on one
(``device = "cuda"``); Ray schedules them on whichever node has those free and retries a take
whose worker died (MAX_RETRIES times; it resumes from the stages it checkpointed). ``out``
must then be storage every node sees (NFS, a mounted bucket): each node writes its takes'
outputs there, atomically. The summary is the same, with each row's ``engine``.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .core.util.console import terminal

#: options that are paths: relative to the jobs file
PATH_OPTIONS = ("template", "keypoints_dir", "weights")
SUMMARY_FIELDS = (
    "take", "video", "status", "frames", "seconds", "median_reprojection_px", "stages", "engine", "error",
)  # fmt: skip
ENGINES = ("local", "ray")
#: what a take declares to Ray: its detection runs in one stream (mediapipe's own threads, then
#: the optimization's), and the solving stages peak under 2 GB even on hour-long takes
TAKE_CPUS = 1
TAKE_MEMORY = 3 * 1024**3
#: a take whose worker died (a node lost, the OOM killer) is run again this often
MAX_RETRIES = 3
VIDEO_SUFFIXES = {".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm"}


@dataclass
class TakeJob:
    """One take of a batch: the video to capture, its output folder name and its capture options
    (CaptureOptions keys, as written in the jobs file, with paths resolved)."""

    video: Path
    name: str
    options: dict = field(default_factory=dict)


@dataclass
class Batch:
    out: Path
    takes: list[TakeJob]
    workers: int = 1


def summary_row(
    take: TakeJob,
    status: str,
    frames: int = 0,
    seconds: float = 0.0,
    median_reprojection_px: float | None = None,
    stages: str = "",
    error: str = "",
    engine: str = "local",
) -> dict:
    """One row of summary.json/.csv (SUMMARY_FIELDS), for any outcome of a take."""
    return {
        "take": take.name,
        "video": str(take.video),
        "status": status,
        "frames": frames,
        "seconds": seconds,
        "median_reprojection_px": median_reprojection_px,
        "stages": stages,
        "engine": engine,
        "error": error,
    }


def _check_options(where: str, options: dict, base: Path) -> dict:
    """The entry's options, checked against the schema (a clear error names the entry and the
    bad key), with path options made absolute relative to the jobs file."""
    from .core.pipeline.options import CaptureOptions

    options = dict(options)
    for key in PATH_OPTIONS:
        if isinstance(options.get(key), str) and options[key] and options[key] != "anny":
            options[key] = str((base / options[key]).resolve())
    try:
        CaptureOptions.from_dict(options)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    return options


def capture_options(take: TakeJob):
    """The take's resolved CaptureOptions."""
    from .core.pipeline.options import CaptureOptions

    return CaptureOptions.from_dict(take.options)


def load_jobs(path: str | Path) -> Batch:
    """Read and validate a jobs file (module docstring); clear errors name the bad entry."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"jobs file {path} does not exist")
    with path.open("rb") as f:
        try:
            data = tomllib.load(f)
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: not valid TOML: {exc}") from None
    base = path.parent
    unknown = set(data) - {"out", "workers", "defaults", "take", "folder"}
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}")
    defaults = _check_options(f"{path} [defaults]", dict(data.get("defaults", {})), base)
    takes: list[TakeJob] = []
    for i, entry in enumerate(data.get("take", [])):
        entry = dict(entry)
        if "video" not in entry:
            raise ValueError(f"{path}: take {i + 1} has no video")
        video = (base / entry.pop("video")).resolve()
        name = entry.pop("name", video.stem)
        takes.append(TakeJob(video, name, _check_options(f"{path} take {name!r}", {**defaults, **entry}, base)))
    for entry in data.get("folder", []):
        folder = (base / entry["path"]).resolve()
        if not folder.is_dir():
            raise FileNotFoundError(f"{path}: folder {folder} does not exist")
        pattern = entry.get("pattern")
        videos = (
            sorted(folder.glob(pattern))
            if pattern
            else sorted(p for p in folder.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES)
        )
        extra = {k: v for k, v in entry.items() if k not in ("path", "pattern")}
        options = _check_options(f"{path} folder {folder}", {**defaults, **extra}, base)
        takes.extend(TakeJob(v, v.stem, options) for v in videos)
    if not takes:
        raise ValueError(f"{path}: no takes (add [[take]] or [[folder]] entries)")
    names = [t.name for t in takes]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"{path}: several takes are named {', '.join(duplicates)}: give them distinct names")
    for t in takes:
        if not t.video.is_file():
            raise FileNotFoundError(f"{path}: take {t.name!r}: video {t.video} does not exist")
    return Batch((base / data.get("out", "captures")).resolve(), takes, int(data.get("workers", 1)))


def run_take(take: TakeJob, out: Path, engine: str = "local") -> dict:
    """Capture one take into ``out / take.name`` (motion.npz, overlay, .blend/.fbx/.glb/.bvh);
    returns its summary row (run by ``engine``). Runs in a worker process: everything it needs
    is in its arguments."""
    import numpy as np

    from .blender.capture_scene import write_blender_outputs
    from .blender.scan_import import scan_readers
    from .core.io.checkpoints import Checkpoints
    from .core.model.camera import project_points
    from .core.pipeline.capture import capture
    from .core.pipeline.outputs import write_outputs
    from .core.util.files import atomic_write_text
    from .templates import template_resolver

    folder = out / take.name
    options = capture_options(take)
    start = time.perf_counter()
    # a take interrupted before (a crash, Ctrl-C) continues from the stages it finished
    checkpoints = Checkpoints.in_output(folder, resume=True)
    try:
        result = capture(
            take.video, options, checkpoints=checkpoints, detect_runner=ray_runner if engine == "ray" else None,
            template=template_resolver(options.body.phenotype(), scan_readers(), height=options.template_height),
        )  # fmt: skip
    except (ValueError, FileNotFoundError):  # a bad input: nothing of it is kept
        checkpoints.clear()
        raise
    write_outputs(result, folder)
    if options.export.blender:
        write_blender_outputs(
            result, folder, fbx_preset=options.export.fbx_preset, target=options.export.target,
            bone_map=options.export.bone_map,
        )  # fmt: skip
    motion = result.motion
    ok = motion.keypoints_conf > 0.5
    err = np.linalg.norm(project_points(motion.joints3d(), motion.K, motion.dist) - motion.keypoints2d, axis=-1)
    row = summary_row(
        take,
        "done",
        len(motion),
        round(time.perf_counter() - start, 2),
        round(float(np.median(err[ok])), 2) if ok.any() else None,
        ",".join(options.stages),
        engine=engine,
    )
    # last: a take.json means a complete take; it keeps the provenance beside the summary row
    record = {**row, "warnings": result.warnings, "options": result.provenance}
    atomic_write_text(folder / "take.json", json.dumps(record, indent=2))
    checkpoints.clear()
    return row


def _run_take_safe(args) -> dict:
    take, out, engine = args
    try:
        return run_take(take, out, engine)
    except Exception as exc:  # one bad take never stops the batch
        return summary_row(take, "failed", error=f"{type(exc).__name__}: {exc}", engine=engine)


def _ray_take(take: TakeJob, out: Path) -> dict:
    """One take as a Ray task (in a Ray worker process), on the TAKE_CPUS threads it declared."""
    _worker_init(TAKE_CPUS)
    return _run_take_safe((take, out, "ray"))


def _call(fn, job):
    from .core.util.threads import set_thread_budget

    set_thread_budget(1)  # the one CPU ray_runner's tasks declare (a chunk sets its own networks' count)
    return fn(job)


def ray_runner(fn, jobs: list):
    """Run ``fn(job)`` for each job as a Ray task (1 CPU, retried where its worker dies) on the
    cluster this process is connected to; yields (job, result) as each finishes. Waiting in
    ray.wait lends the caller's own CPU back to the cluster meanwhile."""
    import ray

    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_call)
    refs = {task.remote(fn, job): job for job in jobs}
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield refs[ready[0]], ray.get(ready[0])
    finally:
        for ref in pending:  # cancelled or failed: the other chunks are not needed
            ray.cancel(ref)


def take_resources(take: TakeJob) -> dict:
    """The resources a take declares to Ray: CPUs, memory (bytes) and a GPU where its HybridNet
    runs on one."""
    gpu = capture_options(take).hybridnet.device == "cuda"
    return {"num_cpus": TAKE_CPUS, "memory": TAKE_MEMORY, "num_gpus": 1 if gpu else 0}


def _on_ray(todo: list[TakeJob], out: Path, address: str | None, log):
    """Each take of ``todo`` as a Ray task on the cluster at ``address`` (None: a local one);
    yields their summary rows as they finish."""
    try:
        import ray
    except ImportError:
        raise ValueError("--engine ray needs Ray: scripts/setup.sh installs it (pip install ray)") from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    try:
        log(f"ray: {ray.cluster_resources().get('CPU', 0):.0f} CPUs in the cluster")
        task = ray.remote(max_retries=MAX_RETRIES, retry_exceptions=False)(_ray_take)
        refs = {task.options(**take_resources(t)).remote(t, out): t for t in todo}
        pending = list(refs)
        while pending:  # whatever finished within a second, at most 256 (one wait per take is quadratic)
            ready, pending = ray.wait(pending, num_returns=min(len(pending), 256), timeout=1.0)
            for ref in ready:
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayError as exc:  # its retries spent, or the cluster gone
                    error = f"{type(exc).__name__}: {exc}".splitlines()[0]
                    yield summary_row(refs[ref], "failed", error=error, engine="ray")
    finally:
        if started:
            ray.shutdown()


def _worker_init(threads: int | None = None) -> None:
    """A worker's start: its share of the cores as its thread budget (core/util/threads.py;
    None: what its parent handed it, else all), and its sys.path without pip bpy's scripts: a
    spawned worker inherits the parent's, and once the parent has imported pip's bpy, that holds
    Blender's scripts/modules, whose pure-Python ``bpy`` shadows the real one."""
    from .core.util.threads import set_thread_budget

    sys.path[:] = [p for p in sys.path if f"{os.sep}bpy{os.sep}" not in p]
    set_thread_budget(threads)


def run_batch(
    batch: Batch,
    workers: int | None = None,
    limit: int | None = None,
    force: bool = False,
    log=print,
    engine: str = "local",
    address: str | None = None,
) -> list[dict]:
    """Capture every take not yet done (``force``: redo all), at most ``limit`` of them this
    run, on ``engine`` (module docstring: 'local', ``workers`` at a time, or 'ray', on the
    cluster at ``address``); write summary.json/.csv; return the summary rows."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}: one of {', '.join(ENGINES)}")
    batch.out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    todo = []
    for take in batch.takes:
        marker = batch.out / take.name / "take.json"
        if marker.is_file() and not force:
            done = json.loads(marker.read_text())
            row = {k: done.get(k) for k in SUMMARY_FIELDS} | {"engine": done.get("engine") or "local"}
            rows[take.name] = {**row, "status": "skipped (done before)"}
        else:
            todo.append(take)
    if limit is not None:
        todo = todo[:limit]
    workers = max(1, workers or batch.workers)
    at_once = "as the cluster fits them" if engine == "ray" else f"{workers} at a time"
    log(f"{len(batch.takes)} takes: {len(rows)} done before, {len(todo)} to capture, {at_once}")
    import dataclasses

    def record(row: dict) -> None:
        rows[row["take"]] = row
        log(f"{row['take']}: {row['status']} {row['error']}".rstrip())

    if engine == "ray" and todo:  # a long take's detection chunks are tasks of their own (ray_runner)
        for row in _on_ray(todo, batch.out, address, log):
            record(row)
    elif workers > 1 and len(todo) > 1:
        import multiprocessing as mp

        # the takes share the cores: each detects in one stream unless its job says otherwise
        todo = [dataclasses.replace(t, options={"detect_workers": 1} | t.options) for t in todo]
        from concurrent.futures import ProcessPoolExecutor

        from .core.util.threads import children_budget, share

        threads = share(min(workers, len(todo)))  # the takes at once split the cores
        with (
            children_budget(threads),  # the pool's processes start inside map: their BLAS reads it
            ProcessPoolExecutor(
                max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init, initargs=(threads,)
            ) as pool,
        ):
            for row in pool.map(_run_take_safe, [(t, batch.out, "local") for t in todo]):
                record(row)
    else:
        for take in todo:
            record(_run_take_safe((take, batch.out, "local")))
    ordered = [rows[t.name] for t in batch.takes if t.name in rows]
    for t in batch.takes:
        if t.name not in rows:
            ordered.append(summary_row(t, "pending"))
    _write_summary(batch.out, ordered)
    return ordered


def _write_summary(out: Path, rows: list[dict]) -> None:
    from .core.util.files import atomic_write, atomic_write_text

    atomic_write_text(out / "summary.json", json.dumps(rows, indent=2))
    with atomic_write(out / "summary.csv") as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def add_engine_arguments(parser) -> None:
    """``--engine`` and ``--address`` of ``bake`` (this module's parser and the CLI's)."""
    parser.add_argument(
        "--engine", choices=ENGINES, default="local",
        help="local: a process pool on this machine (default); ray: each take a Ray task",
    )  # fmt: skip
    parser.add_argument(
        "--address", default=None,
        help="--engine ray: the cluster to run on (ray://HOST:10001, auto); default: a local one",
    )  # fmt: skip


def add_bake_arguments(parser) -> None:
    """``bake``'s arguments: this module's own parser (scripts/batch_bake.py) and the CLI's."""
    parser.add_argument("--jobs", type=Path, required=True, help="the jobs file (TOML)")
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="takes at once, each in its own process (default: the jobs file's, or 1)",
    )
    parser.add_argument("--limit", type=int, default=None, help="capture at most N takes this run")
    parser.add_argument("--force", action="store_true", help="redo takes that are already done")
    add_engine_arguments(parser)


def run_bake(args) -> int:
    """The batch for parsed ``bake`` arguments; its exit code (1 if a take failed, 2: a bad jobs file)."""
    try:
        batch = load_jobs(args.jobs)
        rows = run_batch(
            batch, args.workers, args.limit, args.force, log=lambda m: print(m, file=terminal()),
            engine=args.engine, address=args.address,
        )  # fmt: skip
    except (FileNotFoundError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=terminal())
        return 2
    failed = [r for r in rows if r["status"] == "failed"]
    print(
        f"summary: {batch.out / 'summary.csv'} ({len(rows) - len(failed)} ok, {len(failed)} failed)",
        file=terminal(False),
    )
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    """`bake` from the command line (also what scripts/batch_bake.py calls inside Blender)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m challencap_blender bake", description=__doc__.splitlines()[0])
    add_bake_arguments(parser)
    return run_bake(parser.parse_args(argv))


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
