"""One thread budget per process: its share of the cores (the cores divided by the processes
working at once), set in one place for torch, OpenCV and BLAS, and handed to every worker (the
detection's chunk processes, the batch pool, Ray tasks, the panel's engine).

Why one place: each library sizes its pool to every core by default, so two processes on two
cores ran four compute threads and the chunked detection ran 4x slower than one stream. And
why it is recorded: a network's float sums depend on how many threads share a convolution, so
the thread count is part of what made a detection (its checkpoint key, a capture's provenance).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

#: the environment a child process's BLAS and OpenMP read when they load (they cannot be
#: resized afterwards without a helper library); torch also takes OMP_NUM_THREADS
ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: where a parent hands a child process its budget (read by thread_budget where none was set)
BUDGET_ENV = "CHALLENCAP_THREADS"
#: the most threads a process's networks use: past this BlazePose's small convolutions gain nothing
MAX_THREADS = 8

_budget: int | None = None
#: the budget this process's parent handed it (read once: set_thread_budget rewrites the variable for children)
_HANDED = os.environ.get(BUDGET_ENV, "")


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system says, else all)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def share(processes: int, cores: int | None = None) -> int:
    """Threads for each of ``processes`` processes working at once on ``cores`` (default: this
    process's own budget, so a worker's workers split its share): at least 1."""
    cores = thread_budget() if cores is None else cores
    return max(1, int(cores) // max(1, int(processes)))


def default_budget() -> int:
    """What this process's parent handed it (CHALLENCAP_THREADS when it started), else its cores
    (at most MAX_THREADS)."""
    if _HANDED.isdigit() and int(_HANDED) > 0:
        return int(_HANDED)
    return min(available_cores(), MAX_THREADS)


def thread_budget() -> int:
    """This process's thread budget: what set_thread_budget set, else default_budget()."""
    return _budget if _budget is not None else default_budget()


def set_thread_budget(threads: int | None) -> int:
    """Make ``threads`` (None or 0: default_budget()) this process's budget: torch's and
    OpenCV's pools are resized now, and the environment says it to BLAS and OpenMP in the
    processes it starts. Returns the budget."""
    global _budget
    threads = int(threads or 0) or default_budget()
    if threads < 1:
        raise ValueError(f"thread budget {threads}: give at least 1")
    _budget = threads
    os.environ.update(child_environment(threads))
    _apply(threads)
    return threads


def child_environment(threads: int) -> dict[str, str]:
    """The environment entries that hand a child process a budget of ``threads``."""
    return {BUDGET_ENV: str(int(threads))} | dict.fromkeys(ENV_VARS, str(int(threads)))


@contextlib.contextmanager
def children_budget(threads: int) -> Iterator[None]:
    """Processes started inside this block (a spawned pool's workers) begin with a budget of
    ``threads``, BLAS included; this process's own environment is restored after."""
    before = {k: os.environ.get(k) for k in child_environment(threads)}
    os.environ.update(child_environment(threads))
    try:
        yield
    finally:
        for key, value in before.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _apply(threads: int) -> None:
    """Resize the pools of the libraries already loaded (a library not loaded yet reads the
    environment when it is)."""
    import sys

    if "torch" in sys.modules:
        import torch

        if torch.get_num_threads() != threads:
            torch.set_num_threads(threads)
    if "cv2" in sys.modules:
        import cv2

        cv2.setNumThreads(threads)


@contextlib.contextmanager
def scoped_budget(threads: int) -> Iterator[int]:
    """This process's budget is ``threads`` inside the block (a chunk of a chunked pass run
    here, at the thread count its siblings run at elsewhere); the budget and the environment
    before it are back after it (a user's own OMP_NUM_THREADS included)."""
    global _budget
    before = _budget
    with children_budget(threads):
        try:
            yield set_thread_budget(threads)
        finally:
            _budget = before
            _apply(thread_budget())
