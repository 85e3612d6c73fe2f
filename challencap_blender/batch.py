"""Headless batch capture: a jobs file -> per take motion.npz, .blend, .fbx, .glb, .bvh.

    python -m challencap_blender bake --jobs jobs.toml [--workers N] [--limit N] [--force]
    blender -b -P scripts/batch_bake.py -- --jobs jobs.toml

The jobs file (TOML; paths relative to it)::

    out = "captures"            # one folder per take under it
    workers = 2                 # takes captured at once, each in its own process (default 1)
    [defaults]                  # any capture option: template, fov, focal_mm, sensor_mm,
    fov = 60                    #   intrinsics, frames, stages, silhouettes, weights, device, fbx_preset
    [[take]]
    video = "clips/kick.mp4"
    name = "kick"               # default: the video's name
    frames = "0:300"
    [[folder]]                  # every video of a folder, with the defaults
    path = "clips/more"
    pattern = "*.mp4"

Resumable: a take whose folder holds ``take.json`` (written last) is skipped, every output is
written under a temporary name and renamed, so an interrupted take is simply redone. The run
ends with ``summary.json`` and ``summary.csv`` in ``out``: status, seconds, frames and fit
quality (median reprojection error of the final motion, px) of every take.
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

OPTION_KEYS = {"template", "fov", "focal_mm", "sensor_mm", "intrinsics", "frames", "stages", "silhouettes",
               "weights", "device", "fbx_preset"}
VIDEO_SUFFIXES = {".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm"}


@dataclass
class Take:
    """One video to capture, its output folder name and its capture options."""

    video: Path
    name: str
    options: dict = field(default_factory=dict)


@dataclass
class Batch:
    out: Path
    takes: list[Take]
    workers: int = 1


def _check_options(where: str, options: dict) -> dict:
    unknown = set(options) - OPTION_KEYS
    if unknown:
        raise ValueError(f"{where}: unknown option(s) {', '.join(sorted(unknown))}; "
                         f"known: {', '.join(sorted(OPTION_KEYS))}")
    return options


def load_jobs(path: str | Path) -> Batch:
    """Read and validate a jobs file (module docstring); clear errors name the bad entry."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"jobs file {path} does not exist")
    with path.open("rb") as f:
        try:
            data = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: not valid TOML: {exc}") from None
    base = path.parent
    unknown = set(data) - {"out", "workers", "defaults", "take", "folder"}
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}")
    defaults = _check_options(f"{path} [defaults]", dict(data.get("defaults", {})))
    takes: list[Take] = []
    for i, entry in enumerate(data.get("take", [])):
        entry = dict(entry)
        if "video" not in entry:
            raise ValueError(f"{path}: take {i + 1} has no video")
        video = (base / entry.pop("video")).resolve()
        name = entry.pop("name", video.stem)
        takes.append(Take(video, name, {**defaults, **_check_options(f"{path} take {name!r}", entry)}))
    for entry in data.get("folder", []):
        folder = (base / entry["path"]).resolve()
        if not folder.is_dir():
            raise FileNotFoundError(f"{path}: folder {folder} does not exist")
        pattern = entry.get("pattern")
        videos = sorted(folder.glob(pattern)) if pattern else sorted(p for p in folder.iterdir()
                                                                      if p.suffix.lower() in VIDEO_SUFFIXES)
        extra = _check_options(f"{path} folder {folder}", {k: v for k, v in entry.items() if k not in ("path", "pattern")})
        takes.extend(Take(v, v.stem, {**defaults, **extra}) for v in videos)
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


def run_take(take: Take, out: Path, base_weights: str | None = None) -> dict:
    """Capture one take into ``out / take.name`` (motion.npz, overlay, .blend/.fbx/.glb/.bvh);
    returns its summary row. Runs in a worker process: everything it needs is in its arguments."""
    import numpy as np

    from .blender.capture_scene import write_blender_outputs
    from .core.camera import project_points
    from .core.pipeline import CaptureOptions, capture, write_outputs

    folder = out / take.name
    opts = dict(take.options)
    preset = opts.pop("fbx_preset", "unity")
    names = {"fov": "fov_deg"}
    options = CaptureOptions(**{names.get(k, k): v for k, v in opts.items()})
    if options.focal_mm is not None and options.sensor_mm is None:
        options.sensor_mm = 36.0
    start = time.perf_counter()
    result = capture(take.video, options)
    write_outputs(result, folder)
    write_blender_outputs(result, folder, fbx_preset=preset)
    motion = result.motion
    ok = motion.keypoints_conf > 0.5
    err = np.linalg.norm(project_points(motion.joints3d(), motion.K, motion.dist) - motion.keypoints2d, axis=-1)
    row = {"take": take.name, "video": str(take.video), "status": "done", "frames": len(motion),
           "seconds": round(time.perf_counter() - start, 2),
           "median_reprojection_px": round(float(np.median(err[ok])), 2) if ok.any() else None,
           "stages": ",".join(options.stages), "error": ""}
    tmp = folder / "take.part.json"
    tmp.write_text(json.dumps(row, indent=2))
    tmp.replace(folder / "take.json")  # last: a take.json means a complete take
    return row


def _run_take_safe(args) -> dict:
    take, out = args
    try:
        return run_take(take, out)
    except Exception as exc:  # one bad take never stops the batch
        return {"take": take.name, "video": str(take.video), "status": "failed", "frames": 0, "seconds": 0.0,
                "median_reprojection_px": None, "stages": "", "error": f"{type(exc).__name__}: {exc}"}


def _worker_init() -> None:
    """A spawned worker inherits the parent's sys.path; once the parent has imported pip's bpy,
    that holds Blender's scripts/modules, whose pure-Python ``bpy`` shadows the real one."""
    sys.path[:] = [p for p in sys.path if f"{os.sep}bpy{os.sep}" not in p]


def run_batch(batch: Batch, workers: int | None = None, limit: int | None = None, force: bool = False,
              log=print) -> list[dict]:
    """Capture every take not yet done (``force``: redo all), ``workers`` at a time, at most
    ``limit`` of them this run; write summary.json/.csv; return the summary rows."""
    batch.out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    todo = []
    for take in batch.takes:
        marker = batch.out / take.name / "take.json"
        if marker.is_file() and not force:
            rows[take.name] = {**json.loads(marker.read_text()), "status": "skipped (done before)"}
        else:
            todo.append(take)
    if limit is not None:
        todo = todo[:limit]
    workers = max(1, workers or batch.workers)
    log(f"{len(batch.takes)} takes: {len(rows)} done before, {len(todo)} to capture, {workers} at a time")
    if workers > 1 and len(todo) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                 initializer=_worker_init) as pool:
            for row in pool.map(_run_take_safe, [(t, batch.out) for t in todo]):
                rows[row["take"]] = row
                log(f"{row['take']}: {row['status']} {row['error']}".rstrip())
    else:
        for take in todo:
            row = _run_take_safe((take, batch.out))
            rows[row["take"]] = row
            log(f"{row['take']}: {row['status']} {row['error']}".rstrip())
    ordered = [rows[t.name] for t in batch.takes if t.name in rows]
    for t in batch.takes:
        if t.name not in rows:
            ordered.append({"take": t.name, "video": str(t.video), "status": "pending", "frames": 0, "seconds": 0.0,
                            "median_reprojection_px": None, "stages": "", "error": ""})
    _write_summary(batch.out, ordered)
    return ordered


def _write_summary(out: Path, rows: list[dict]) -> None:
    fields = ["take", "video", "status", "frames", "seconds", "median_reprojection_px", "stages", "error"]
    tmp = out / "summary.part.json"
    tmp.write_text(json.dumps(rows, indent=2))
    tmp.replace(out / "summary.json")
    tmp = out / "summary.part.csv"
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(out / "summary.csv")


def main(argv: list[str] | None = None) -> int:
    """`bake` from the command line (also what scripts/batch_bake.py calls inside Blender)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m challencap_blender bake", description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=Path, required=True, help="the jobs file (TOML)")
    parser.add_argument("--workers", type=int, default=None, help="takes at once (default: the jobs file's, or 1)")
    parser.add_argument("--limit", type=int, default=None, help="capture at most N takes this run")
    parser.add_argument("--force", action="store_true", help="redo takes that are already done")
    args = parser.parse_args(argv)
    try:
        batch = load_jobs(args.jobs)
        rows = run_batch(batch, args.workers, args.limit, args.force, log=lambda m: print(m, file=sys.stderr))
    except (FileNotFoundError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    failed = [r for r in rows if r["status"] == "failed"]
    print(f"summary: {batch.out / 'summary.csv'} ({len(rows) - len(failed)} ok, {len(failed)} failed)")
    return 1 if failed else 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
