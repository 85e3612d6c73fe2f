"""The spawned processes a chunked detection pass runs in (core/detect/detection.py's
detect_video): each on its share of the thread budget, with shared progress counters and a
cancel flag, startable ahead so they load the networks while the capture does its first steps."""

from __future__ import annotations

from ..util.progress import CancelledError, check_cancel
from ..util.threads import children_budget, set_thread_budget, thread_budget
from .blazepose.models import DEFAULT_POSE_MODEL
from .detection import DetectOptions, auto_workers, chunk_threads, detect_chunk, plan_chunks

shared: dict = {}  # in a worker process: its progress counters and the cancel flag


def _init_worker(counts, cancelled, threads: int, pose_model: str = DEFAULT_POSE_MODEL) -> None:
    from .blazepose.models import pose_networks

    shared["counts"], shared["cancelled"] = counts, cancelled
    set_thread_budget(threads)  # its BLAS already has it from the environment (children_budget)
    pose_networks(pose_model)  # loaded now: a pool started ahead has them ready for its first chunk


class WorkerPool:
    """The spawned processes a chunked pass runs in, with their shared progress counters and
    cancel flag. The processes start at once, each on its share of the budget, importing the
    runtime and loading the networks; started ahead (``start``, as soon as a capture knows it
    will chunk) they do that during the capture's other first steps (the person scan), so the
    pass finds them ready; ``close`` ends them."""

    def __init__(self, n_chunks: int, n_workers: int, threads: int, pose_model: str = DEFAULT_POSE_MODEL):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("spawn")  # torch's threads do not survive fork
        self.n_chunks, self.n_workers, self.threads = n_chunks, n_workers, threads
        self.counts = ctx.Array("l", n_chunks, lock=False)
        self.cancelled = ctx.Event()
        initargs = (self.counts, self.cancelled, threads, pose_model)
        self.executor = ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker, initargs=initargs)
        with children_budget(threads):  # a process starts inside submit: its BLAS reads this
            for _ in range(n_workers):
                self.executor.submit(int)  # each process starts now, loading its networks

    @classmethod
    def start(cls, count: int, settings: DetectOptions) -> WorkerPool | None:
        """The pool detect_video will want for ``count`` frames with ``settings``, its processes
        starting now; None where the pass runs in this process."""
        n_workers = auto_workers(count, settings.workers)
        if n_workers <= 1:
            return None
        return cls(len(plan_chunks(count, n_workers)), n_workers, chunk_threads(n_workers), settings.pose_model)

    def fits(self, n_chunks: int, n_workers: int, threads: int) -> bool:
        return (self.n_chunks, self.n_workers, self.threads) == (n_chunks, n_workers, threads)

    def close(self) -> None:
        self.executor.shutdown(wait=True, cancel_futures=True)


def detect_in_processes(jobs, n_chunks, n_workers, report, done_before, total, finished, pool=None) -> None:
    """Run the chunks' ``jobs`` (detect_chunk's) in ``n_workers`` spawned processes (``pool``'s,
    where one was started for them), reporting their summed progress and checking ``cancel``
    every 0.2 s (a cancel stops every process: CancelledError); ``finished(index, detections)``
    as each chunk ends; ``report``: (progress, cancel)."""
    from concurrent.futures import FIRST_COMPLETED, wait

    progress, cancel = report
    threads = thread_budget()  # detect_video's share for each process (chunk_threads)
    own = pool is None or not pool.fits(n_chunks, n_workers, threads)
    if own:
        pool = WorkerPool(n_chunks, n_workers, threads)
    try:
        pending = {pool.executor.submit(detect_chunk, job): job[0] for job in jobs}
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            for future in done:
                finished(pending.pop(future), future.result())
            progress("detect", done_before + sum(pool.counts[job[0]] for job in jobs), total)
            try:
                check_cancel(cancel)
            except CancelledError:
                pool.cancelled.set()
                raise
    finally:
        if own:
            pool.close()
