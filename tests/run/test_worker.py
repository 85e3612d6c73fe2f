"""The add-on's child-process worker (challencap_blender/worker.py): progress comes back, the
result or the child's own exception comes back, a cancel stops the child at its next check,
and a child that dies is an error that says so, never a hang."""

import os
import time

import pytest

from challencap_blender.core.util.progress import CancelledError, check_cancel
from challencap_blender.worker import child_python, run_in_subprocess


def add_up(n, progress=None, cancel=None):
    """A job for the child: reports each step, checks cancel, returns the sum and its pid."""
    total = 0
    for i in range(n):
        check_cancel(cancel)
        total += i
        progress("add", i + 1, n)
        time.sleep(0.02)
    return total, os.getpid()


def fails(message, progress=None, cancel=None):
    raise ValueError(message)


def dies(progress=None, cancel=None):
    progress("die", 0, 1)
    os._exit(3)


def test_the_child_reports_progress_and_returns_its_result():
    assert child_python() is not None
    seen = []
    total, pid = run_in_subprocess(add_up, {"n": 20}, lambda *a: seen.append(a), lambda: False)
    assert total == sum(range(20)) and pid != os.getpid()
    assert seen[0] == ("add", 1, 20) and seen[-1] == ("add", 20, 20) and len(seen) == 20


def test_the_childs_exception_is_raised_as_itself():
    with pytest.raises(ValueError, match="the video has no frames"):
        run_in_subprocess(fails, {"message": "the video has no frames"}, lambda *a: None, lambda: False)


def test_a_cancel_stops_the_child_at_its_next_check():
    seen = []
    with pytest.raises(CancelledError):
        run_in_subprocess(add_up, {"n": 10_000}, lambda *a: seen.append(a), lambda: len(seen) >= 3)
    assert len(seen) < 100  # it stopped within a few steps (0.1 s polls), not after 10,000


def test_a_child_that_dies_is_an_error_naming_its_exit_code():
    with pytest.raises(RuntimeError, match="exit code 3"):
        run_in_subprocess(dies, {}, lambda *a: None, lambda: False)


@pytest.fixture
def engine():
    from challencap_blender.worker import Engine

    warm = Engine()
    yield warm
    warm.stop()


def test_the_warm_engine_runs_job_after_job_in_one_process(engine):
    assert engine.start() and engine.alive()
    seen = []
    (first, pid), (second, again) = (
        engine.run(add_up, {"n": n}, lambda *a: seen.append(a), lambda: False) for n in (5, 8)
    )
    assert (first, second) == (sum(range(5)), sum(range(8))) and pid == again != os.getpid()
    assert seen[-1] == ("add", 8, 8)
    with pytest.raises(ValueError, match="the video has no frames"):
        engine.run(fails, {"message": "the video has no frames"}, lambda *a: None, lambda: False)
    with pytest.raises(CancelledError):
        engine.run(add_up, {"n": 10_000}, lambda *a: seen.append(a), lambda: len(seen) >= 20)
    assert engine.run(add_up, {"n": 2}, lambda *a: None, lambda: False)[1] == pid  # still the same, warm
    engine.stop()
    assert not engine.alive()


def test_an_engine_that_dies_is_an_error_and_the_next_job_starts_a_new_one(engine):
    with pytest.raises(RuntimeError, match="exit code 3"):
        engine.run(dies, {}, lambda *a: None, lambda: False)
    total, pid = engine.run(add_up, {"n": 3}, lambda *a: None, lambda: False)
    assert total == 3 and engine.alive()
