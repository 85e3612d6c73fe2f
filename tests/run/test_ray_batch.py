"""The batch on Ray (``bake --engine ray``), on a local Ray cluster of 2 workers that the tests
start: two takes done, a take whose worker is killed mid-run retried to completion, a rerun
that skips finished takes, and the same motion as the local engine's."""

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # end to end on the real demo video

ray = pytest.importorskip("ray")
pytest.importorskip("bpy")

from challencap_blender.batch import load_jobs, run_batch  # noqa: E402
from challencap_blender.cli import main  # noqa: E402
from challencap_blender.core.pipeline.demo import demo_clip  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    """A local Ray cluster with 2 CPUs: two takes at once (each declares one)."""
    ray.init(
        num_cpus=2, include_dashboard=False, object_store_memory=200 * 1024**2, logging_level="WARNING",
        log_to_driver=False,
    )  # fmt: skip
    yield
    ray.shutdown()


def _jobs(folder: Path, out: str, takes: dict[str, str]) -> Path:
    video, _ = demo_clip()
    body = f'out = "{out}"\n[defaults]\nfov = 35.0\nstages = "init"\nblender = false\n'
    for name, frames in takes.items():
        body += f'[[take]]\nvideo = "{video}"\nname = "{name}"\nframes = "{frames}"\n'
    path = folder / f"{out}.toml"
    path.write_text(body)
    return path


def test_two_takes_on_ray_then_a_rerun_skips_them_and_the_local_engine_agrees(cluster, tmp_path):
    takes = {"first": "40:60", "second": "60:80"}
    rows = run_batch(load_jobs(_jobs(tmp_path, "on_ray", takes)), engine="ray", log=lambda m: None)
    assert [(r["status"], r["engine"]) for r in rows] == [("done", "ray")] * 2, [r["error"] for r in rows]
    summary = json.loads((tmp_path / "on_ray" / "summary.json").read_text())
    assert [r["engine"] for r in summary] == ["ray", "ray"]
    assert "engine" in (tmp_path / "on_ray" / "summary.csv").read_text().splitlines()[0]
    assert main(["bake", "--jobs", str(_jobs(tmp_path, "on_ray", takes)), "--engine", "ray"]) == 0  # the CLI's way
    again = json.loads((tmp_path / "on_ray" / "summary.json").read_text())
    assert [(r["status"], r["engine"]) for r in again] == [("skipped (done before)", "ray")] * 2
    local = run_batch(load_jobs(_jobs(tmp_path, "local", takes)), workers=2, log=lambda m: None)
    assert [(r["status"], r["engine"]) for r in local] == [("done", "local")] * 2
    for name in takes:
        with (
            np.load(tmp_path / "on_ray" / name / "motion.npz") as a,
            np.load(tmp_path / "local" / name / "motion.npz") as b,
        ):
            for key in ("quats", "root_t", "keypoints2d"):
                # the same up to float rounding: Ray runs a task's BLAS on its declared CPU, in another
                # order (a micrometre, a millionth of a radian's quaternion, a millionth of a pixel)
                np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-6)


def _ray_take_workers() -> list[int]:
    """PIDs of the Ray worker processes running a take now (their title names the task)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                title = (entry / "cmdline").read_bytes().replace(b"\0", b" ")
            except OSError:
                continue
            if title.startswith(b"ray::_ray_take"):
                pids.append(int(entry.name))
    return pids


def test_a_take_whose_worker_is_killed_mid_run_is_retried_and_completes(cluster, tmp_path):
    jobs = _jobs(tmp_path, "killed", {"long": "0:100"})
    rows: list = []
    run = threading.Thread(target=lambda: rows.extend(run_batch(load_jobs(jobs), engine="ray", log=lambda m: None)))
    run.start()
    checkpoints = tmp_path / "killed" / "long" / ".challencap-resume"
    killed = None
    deadline = time.monotonic() + 300
    while killed is None and run.is_alive() and time.monotonic() < deadline:
        workers = _ray_take_workers()
        if workers and checkpoints.is_dir() and any(p.name.startswith("detect-") for p in checkpoints.iterdir()):
            killed = workers[0]  # detection done and checkpointed; the fit and the outputs not yet
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.02)
    run.join(timeout=300)
    assert killed is not None, "the take finished before its worker could be killed"
    assert [(r["status"], r["engine"]) for r in rows] == [("done", "ray")], rows
    assert (tmp_path / "killed" / "long" / "take.json").is_file()
    assert killed not in _ray_take_workers()


def test_a_long_takes_detection_chunks_run_as_ray_tasks_and_match_one_stream(cluster, tmp_path, monkeypatch):
    """The chunks of the detection pass go to Ray tasks (batch.ray_runner) and are stitched
    here before the take's one optimization: the same keypoints as one stream, within the
    detector's noise (as tests/core/detect/test_chunked_detection.py holds the process pool to)."""
    from support.looped_demo import assert_like_one_stream

    from challencap_blender.batch import ray_runner
    from challencap_blender.core.detect import detection
    from challencap_blender.core.pipeline.demo import looped_demo_clip

    monkeypatch.setattr(detection, "PARALLEL_MIN_FRAMES", 10)  # here, where the chunks are planned
    monkeypatch.setattr(detection, "WARMUP_FRAMES", 15)
    path = looped_demo_clip(tmp_path / "looped.mp4", 120)
    ran = []

    def runner(fn, jobs):
        for job, result in ray_runner(fn, jobs):
            ran.append(job[0])
            yield job, result

    from challencap_blender.core.util.threads import scoped_budget

    with scoped_budget(2):  # each chunk's task on 1 thread of 2: the one stream too (the float sums depend on it)
        with scoped_budget(detection.chunk_threads(2)):
            one = detection.detect_video(path, range(120), detection.DetectOptions(workers=1))
        two = detection.detect_video(path, range(120), detection.DetectOptions(workers=2), runner=runner)
    assert sorted(ran) == [0, 1] and two.timings["chunks"] == 2
    assert_like_one_stream(one, two, first_chunk=60)
