"""The add-on's capture work, and a child process to run it in, so Blender's UI thread never
waits for the GIL (no bpy here: the child is plain Python).

``capture_work`` is what the panel's Capture job does (rig a scan, resolve the body, capture
with checkpoints, save the state Refine Again needs); the add-on runs it in a thread in
background mode and tests, and through ``run_in_subprocess`` in the UI:

- the child is ``sys.executable -m challencap_blender.worker JOB_DIR`` with the parent's
  ``sys.path`` as its PYTHONPATH, so it imports exactly the packages Blender's Python does;
- JOB_DIR/job.pkl holds the call; progress comes back as marked lines on the child's stdout
  (anything else a library prints there is ignored); its stderr goes to JOB_DIR/stderr.txt;
- the child runs at a lower priority (nice 10), so Blender's drawing never waits for it;
- cancel: the parent creates JOB_DIR/cancel, which the child's ``cancel()`` sees at its next
  check (and a child whose parent has died stops the same way);
- the result (or the exception, re-raised in the parent as itself) comes back in
  JOB_DIR/result.pkl, written atomically; the folder is removed afterwards.
"""

from __future__ import annotations

import atexit
import os
import pickle
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .core.util.files import atomic_write
from .core.util.progress import CancelledError

#: the prefix of the child's progress lines on its stdout
MARK = "\x1echallencap-progress "
#: the warm engine's lines on its stdout: ready after its warm-up, and each job's end
READY = "\x1echallencap-ready"
DONE = "\x1echallencap-done "


def resume_dir(video: str | Path) -> Path:
    """Where the panel keeps a capture's stage checkpoints until it completes (one folder per
    video; core/io/checkpoints.py's keys tell other options or another body apart)."""
    from .core.util.digest import digest
    from .core.util.paths import cache_root

    return cache_root() / "resume" / digest(str(Path(video).resolve()))[:16]


def save_capture_state(result, folder: Path) -> None:
    """The capture's motion.npz and detections.npz in ``folder`` (Refine Again reads them)."""
    from .core.io.detections import REFINE_INPUTS

    if result.refine_inputs is not None:
        result.refine_inputs.save(folder / REFINE_INPUTS)
    result.motion.save(folder / "motion.npz")


@dataclass
class CaptureWork:
    """The panel's capture as it crosses into the worker: the ``video`` and its ``options``; the
    body: ``scan`` (a rigging.scan.Scan) rigged first under ``template_name``, or ``template``
    (a core.model.body.Template), or the one ``options`` names; ``state_dir`` where Refine
    Again's state goes; the ``scan_readers`` (Blender's importers, in-process only); ``threads``:
    its thread budget (core/util/threads.py; 0: this machine's cores); ``lean``: drop what the
    scene does not need from the result (silhouettes, the optimization's inputs: they are in
    state_dir), for a result sent across processes."""

    video: str
    options: Any
    template: Any = None
    scan: Any = None
    template_name: str = "template"
    state_dir: Path | None = None
    scan_readers: dict | None = None
    threads: int = 0
    lean: bool = False


def capture_work(work: CaptureWork, progress=None, cancel=None):
    """The panel's capture (CaptureWork), with checkpoints (Capture again after an Esc or a
    crash continues from the finished stages). Returns the CaptureResult."""
    from .core.io.checkpoints import Checkpoints
    from .core.pipeline.capture import capture
    from .core.util.threads import set_thread_budget
    from .templates import template_resolver

    set_thread_budget(work.threads or None)  # the engine's whole share; its detection splits it (detect_video)
    body = work.template
    if work.scan is not None:
        from .rigging.rig import rig_scan

        body = rig_scan(work.scan, progress=progress, cancel=cancel).template(name=work.template_name)
    resolver = template_resolver(
        work.options.body.phenotype(), work.scan_readers or {}, progress, cancel, work.options.template_height
    )
    checkpoints = Checkpoints(resume_dir(work.video), resume=True)
    try:
        result = capture(
            work.video, work.options, progress=progress, cancel=cancel, template=body or resolver,
            checkpoints=checkpoints,
        )  # fmt: skip
    except (ValueError, FileNotFoundError):  # a bad input: nothing of it is kept
        checkpoints.clear()
        raise
    if work.state_dir is not None:
        save_capture_state(result, work.state_dir)
    checkpoints.clear()
    if work.lean:
        result.silhouettes, result.refine_inputs = None, None
    return result


def child_python() -> str | None:
    """The Python interpreter a child can run (Blender's own, or the venv's), or None where
    ``sys.executable`` is not one (some Blender builds name the blender binary)."""
    exe = sys.executable
    return exe if exe and "python" in Path(exe).name.lower() and Path(exe).exists() else None


def child_environment() -> dict[str, str]:
    """The child's environment: this one, with this Python's ``sys.path`` as PYTHONPATH. Build
    it on the main thread (Blender 3.4 once crashed reading os.environ in a job's thread)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p and Path(p).exists())
    env.setdefault("GLOG_minloglevel", "2")
    return env


def run_in_subprocess(
    function: Callable,
    kwargs: dict[str, Any],
    progress: Callable,
    cancel: Callable[[], bool],
    env: dict[str, str] | None = None,
) -> Any:
    """``function(**kwargs, progress=..., cancel=...)`` in a child process (module docstring):
    its progress reaches ``progress(stage, done, total)``; ``cancel()`` is polled every 0.1 s
    and stops the child at its next check (CancelledError here); the child's exception is raised
    here as itself. ``function`` must be importable by its module and name; ``env`` the
    child's environment (default: child_environment())."""
    python = child_python()
    if python is None:
        raise RuntimeError("no Python interpreter to run the capture in (sys.executable is not one)")
    job = Path(tempfile.mkdtemp(prefix="challencap-job-"))
    try:
        with open(job / "job.pkl", "wb") as f:
            pickle.dump((function.__module__, function.__qualname__, kwargs), f)
        env = env if env is not None else child_environment()
        with open(job / "stderr.txt", "wb") as err:
            proc = subprocess.Popen(
                [python, "-m", "challencap_blender.worker", str(job)], stdout=subprocess.PIPE, stderr=err,
                stdin=subprocess.DEVNULL, env=env, text=True, errors="replace",
            )  # fmt: skip
            lines: queue.Queue = queue.Queue()
            reader = threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True)
            reader.start()
            cancelled = False
            while proc.poll() is None or not lines.empty() or reader.is_alive():
                try:
                    line = lines.get(timeout=0.1)
                except queue.Empty:
                    line = None
                if line is not None:
                    _report(line, progress)
                if not cancelled and cancel():
                    (job / "cancel").touch()
                    cancelled = True
                if proc.poll() is not None and lines.empty() and not reader.is_alive():
                    break
            proc.wait()
        return _job_result(job, proc.returncode, job / "stderr.txt")
    finally:
        shutil.rmtree(job, ignore_errors=True)


class Engine:
    """One warm worker process for the session (``--serve``): started ahead of the first job
    (``start``, which returns at once), reused by every job after it, started again when it has
    died, stopped with Blender (``stop``, and it ends by itself when its stdin closes). ``run``
    is run_in_subprocess's call on it: progress, cancel and the result cross the same way."""

    def __init__(self):
        self._proc = None
        self._lines: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._log = Path(tempfile.gettempdir()) / f"challencap-engine-{os.getpid()}.txt"

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self, env: dict[str, str] | None = None) -> bool:
        """Start the process if none runs (no wait for its warm-up); False where no Python can run it."""
        python = child_python()
        if python is None:
            return False
        if self.alive():
            return True
        self._lines = queue.Queue()
        with open(self._log, "wb") as err:
            self._proc = subprocess.Popen(
                [python, "-m", "challencap_blender.worker", "--serve"], stdout=subprocess.PIPE, stdin=subprocess.PIPE,
                stderr=err, env=env if env is not None else child_environment(), text=True, errors="replace",
            )  # fmt: skip
        proc, lines = self._proc, self._lines
        threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
        return True

    def stop(self) -> None:
        if self.alive():
            self._proc.stdin.close()
            try:
                self._proc.wait(5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
        self._proc = None

    def run(self, function: Callable, kwargs: dict[str, Any], progress: Callable, cancel: Callable[[], bool],
            env: dict[str, str] | None = None) -> Any:  # fmt: skip
        """``function(**kwargs, progress=..., cancel=...)`` on the engine (started if need be)."""
        with self._lock:  # one job at a time
            if not self.start(env):
                raise RuntimeError("no Python interpreter to run the capture in (sys.executable is not one)")
            job = Path(tempfile.mkdtemp(prefix="challencap-job-"))
            try:
                with open(job / "job.pkl", "wb") as f:
                    pickle.dump((function.__module__, function.__qualname__, kwargs), f)
                self._proc.stdin.write(f"{job}\n")
                self._proc.stdin.flush()
                self._pump(job, progress, cancel)
                return _job_result(job, self._proc.returncode, self._log)
            finally:
                shutil.rmtree(job, ignore_errors=True)

    def _pump(self, job: Path, progress: Callable, cancel: Callable[[], bool]) -> None:
        cancelled = False
        while True:
            try:
                line = self._lines.get(timeout=0.1)
            except queue.Empty:
                line = None
                if not self.alive():  # it died in the job: the next job starts a new one
                    self._proc.wait()
                    return
            if line is not None and line.rstrip("\n") == f"{DONE}{job}":  # (strip() would eat the \x1e)
                return
            if line is not None:
                _report(line, progress)
            if not cancelled and cancel():
                (job / "cancel").touch()
                cancelled = True


def _report(line: str, progress: Callable) -> None:
    """A child's MARK line as ``progress(stage, done, total)``; any other line is a library's and ignored."""
    if line.startswith(MARK):
        stage, done, total = line[len(MARK) :].rsplit(" ", 2)
        progress(stage, int(done), int(total))


def _job_result(job: Path, returncode, log: Path) -> Any:
    """A job folder's result.pkl: its value, or its exception raised here."""
    result_file = job / "result.pkl"
    if not result_file.is_file():
        tail = log.read_text(errors="replace").strip().splitlines()[-5:] if log.is_file() else []
        raise RuntimeError(f"the capture process stopped (exit code {returncode}): " + " | ".join(tail))
    with open(result_file, "rb") as f:
        ok, value = pickle.load(f)
    if not ok:
        raise value
    return value


#: the session's warm engine (the panel starts it; atexit stops it)
ENGINE = Engine()
atexit.register(ENGINE.stop)


def _child(job: Path) -> int:
    """The child's side: run job.pkl's call, write result.pkl."""
    if hasattr(os, "nice"):  # the UI first: Blender draws (in software, even) while this works
        os.nice(10)
    return _run_job(job, os.getppid())


def warm_up() -> None:
    """What every capture loads first, done ahead of it: the pipeline's imports (torch, OpenCV,
    SciPy), the pose networks, and the anny model every default body is made from (importing
    anny alone takes ~2 s: it pulls in torch's compiler)."""
    import torch  # noqa: F401

    from .core.detect.keypoints import PoseDetector
    from .core.model.body import anny_model
    from .core.pipeline import capture, refine_again  # noqa: F401

    with PoseDetector(segmentation=True):
        pass
    anny_model()


def _serve() -> int:
    """The warm engine's side (``-m challencap_blender.worker --serve``): warm up, say READY,
    then run each job folder named on a line of stdin, one at a time, saying DONE after each;
    it ends when stdin closes (its parent, Blender, has gone)."""
    if hasattr(os, "nice"):
        os.nice(10)
    parent = os.getppid()
    warm_up()
    print(READY, flush=True)
    while line := sys.stdin.readline():  # (not ``for line in sys.stdin``: it reads ahead, waiting for more)
        if line.strip():
            _run_job(Path(line.strip()), parent)
            print(f"{DONE}{line.strip()}", flush=True)
    return 0


def _run_job(job: Path, parent: int) -> int:
    """Run job.pkl's call, its progress as MARK lines on stdout, and write result.pkl."""
    import importlib

    with open(job / "job.pkl", "rb") as f:
        module, name, kwargs = pickle.load(f)
    function = importlib.import_module(module)
    for part in name.split("."):
        function = getattr(function, part)

    def progress(stage: str, done: int, total: int) -> None:
        print(f"{MARK}{stage} {int(done)} {int(total)}", flush=True)

    def cancel() -> bool:
        return (job / "cancel").exists() or os.getppid() != parent

    try:
        outcome = (True, function(**kwargs, progress=progress, cancel=cancel))
    except (CancelledError, KeyboardInterrupt):
        outcome = (False, CancelledError())
    except Exception as exc:  # re-raised in the parent as itself
        outcome = (False, exc)
    with atomic_write(job / "result.pkl") as tmp, open(tmp, "wb") as f:
        try:
            pickle.dump(outcome, f)
        except Exception as exc:  # an exception that cannot be pickled: its message
            f.seek(0)
            f.truncate()
            pickle.dump((False, RuntimeError(f"{type(outcome[1]).__name__}: {outcome[1]} ({exc})")), f)
    return 0


if __name__ == "__main__":
    sys.exit(_serve() if sys.argv[1:] == ["--serve"] else _child(Path(sys.argv[1])))
