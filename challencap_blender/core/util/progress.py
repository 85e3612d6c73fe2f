"""Progress and cancel, shared by every long stage and every front end.

A stage reports ``progress(stage, done, total)`` and calls ``check_cancel(cancel)`` between
units of work (a frame, an LM iteration, a HybridNet pass, a body-fit step); ``cancel()``
returns True once the user pressed Esc (Blender) and the stage raises ``CancelledError``. Ctrl-C
arrives as KeyboardInterrupt on the command line. ``ProgressState`` keeps the latest report
and formats it for Blender's status bar; ``TerminalProgress`` draws it as a bar on stderr.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from .console import terminal

ProgressFn = Callable[[str, int, int], None]
CancelFn = Callable[[], bool]

#: the unit each stage counts in, for bars and status text
STAGE_UNITS = {
    "detect": "frame",
    "fit": "block",
    "hybrid": "pass",
    "shape": "step",
    "refine": "iteration",
    "silhouettes": "frame",
    "overlay": "frame",
    "blender": "file",
    "fit body": "step",
    "transfer weights": "step",
    "takes": "take",
    "rig": "step",
}


class CancelledError(Exception):
    """The user cancelled (Esc in Blender, or a cancel callback); nothing new was kept."""


def check_cancel(cancel: CancelFn | None) -> None:
    """Raise CancelledError if ``cancel`` says so (None: never)."""
    if cancel is not None and cancel():
        raise CancelledError("cancelled")


@contextmanager
def timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    """Add the wall-clock seconds the block takes to ``timings[stage]``."""
    tick = time.perf_counter()
    try:
        yield
    finally:
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - tick


def no_progress(stage: str, done: int, total: int) -> None:
    """A progress callback that ignores every report."""


def stage_progress(
    progress: ProgressFn | None, stage: str, cancel: CancelFn | None = None
) -> Callable[[int, int], None]:
    """A ``(done, total)`` callback for a function that knows no stage names: reports under
    ``stage`` and checks ``cancel`` on every call."""
    progress = progress or no_progress

    def report(done: int, total: int) -> None:
        check_cancel(cancel)
        progress(stage, done, total)

    return report


class ProgressState:
    """The latest report: ``stage``, ``done``, ``total`` and the stage's rate ``per_second``.
    Callable as a ProgressFn (thread-safe enough for one writer and one reader: plain attributes)."""

    def __init__(self, title: str = "ChallenCap"):
        self.title = title
        self.stage, self.done, self.total, self.per_second = "starting", 0, 1, 0.0
        self._stage_start = time.perf_counter()

    def __call__(self, stage: str, done: int, total: int) -> None:
        now = time.perf_counter()
        if stage != self.stage:
            self.stage, self._stage_start = stage, now
        self.done, self.total = done, total
        self.per_second = done / max(now - self._stage_start, 1e-6) if done else 0.0

    @property
    def fraction(self) -> float:
        """Share of the current stage done, 0-1."""
        return min(max(self.done / max(self.total, 1), 0.0), 1.0)

    def status(self, hint: str = "Esc to cancel") -> str:
        """'ChallenCap: detect 40/100, 17 frame/s - Esc to cancel'."""
        rate = f", {self.per_second:.0f} {STAGE_UNITS.get(self.stage, 'it')}/s" if self.per_second else ""
        return f"{self.title}: {self.stage} {self.done}/{self.total}{rate}" + (f" - {hint}" if hint else "")


class TerminalProgress:
    """A tqdm bar per stage on the terminal's stderr (core.util.console.terminal): stage name,
    done / total, rate; ``enabled=False`` draws nothing. Also usable as a ``(done, total)``
    callback through ``stage(name)``."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self._bar = None
        self._stage = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        if stage != self._stage:
            self.close()
            self._stage = stage
            self._bar = tqdm(
                total=total,
                desc=f"{stage:>8}",
                unit=STAGE_UNITS.get(stage, "it"),
                file=terminal(),
                dynamic_ncols=True,
                leave=True,
            )
        self._bar.total = total
        self._bar.n = done
        self._bar.refresh()

    def stage(self, name: str) -> Callable[[int, int], None]:
        """A ``(done, total)`` callback drawing under ``name``."""
        return lambda done, total: self(name, done, total)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
            self._stage = None
