"""One background job and one modal operator mixin for every long operator (Capture, Rig
Template): the pure work runs in a worker thread on plain Python/numpy inputs and never touches
bpy; a modal timer polls it, shows progress in the status bar and the panel, and Esc sets its
cancel flag (every stage checks it at least once a second and raises core.util.progress.CancelledError).
Only a finished job's result is applied to the scene, and an apply that fails removes whatever
it created, so a cancel or an error leaves the scene as it was. Under ``blender -b`` (no timers
while a script runs) ``execute`` runs the same job synchronously."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import bpy

from ..core.util.progress import CancelledError, ProgressState

#: the running job's status line, which the panel shows: kept here, not in a scene property,
#: because writing one redraws the whole window and updates the scene five times a second
#: (where Blender draws in software, that took both cores from the capture)
_STATUS = {"text": ""}


def current_status() -> str:
    """The running job's status line ('' when none runs)."""
    return _STATUS["text"]


#: the datablock kinds a job's apply may create: what a failed apply removes
CREATED_KINDS = ("objects", "actions", "armatures", "meshes", "cameras", "images", "movieclips", "materials")


class BackgroundJob:
    """``work(progress, cancel) -> result`` in a daemon thread. ``progress`` (a ProgressState)
    holds the latest stage report; ``result`` or ``error`` once ``finished``."""

    def __init__(self, work: Callable[[Callable, Callable], Any], title: str = "ChallenCap", name: str = "job"):
        self.work, self.name = work, name
        self.progress = ProgressState(title)
        self.cancel_event = threading.Event()
        self.result: Any = None
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> BackgroundJob:
        self._thread = threading.Thread(target=self.run, name=f"challencap-{self.name}", daemon=True)
        self._thread.start()
        return self

    def run(self) -> None:
        """Run the work here (synchronously); errors are kept for the main thread."""
        try:
            self.result = self.work(self.progress, self.cancel_event.is_set)
        except BaseException as exc:  # reported on the main thread
            self.error = exc

    def cancel(self) -> None:
        self.cancel_event.set()

    @property
    def cancelled(self) -> bool:
        return isinstance(self.error, (CancelledError, KeyboardInterrupt))

    @property
    def finished(self) -> bool:
        return self._thread is not None and not self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    # the latest report, for the status bar and tests
    @property
    def stage(self) -> str:
        return self.progress.stage

    @property
    def done(self) -> int:
        return self.progress.done

    @property
    def total(self) -> int:
        return self.progress.total

    @property
    def fps(self) -> float:
        return self.progress.per_second

    def status(self) -> str:
        return self.progress.status()


def datablocks() -> dict[str, set]:
    """The datablocks of every kind a job may create, by kind."""
    return {kind: set(getattr(bpy.data, kind)) for kind in CREATED_KINDS}


def remove_new(before: dict[str, set]) -> None:
    """Remove every datablock created since ``before = datablocks()``."""
    for kind in CREATED_KINDS:
        data = getattr(bpy.data, kind)
        for block in set(data) - before[kind]:
            data.remove(block)


def unsuccessful(job: BackgroundJob, label: str) -> tuple[set, str] | None:
    """({'CANCELLED'}, why) for a job that was cancelled, failed or never finished; None for one
    with a result to apply."""
    if job.cancelled:
        return {"CANCELLED"}, f"{label} cancelled; the scene is unchanged"
    if job.error is not None:
        return {"CANCELLED"}, f"{label} failed: {job.error}"
    if job.result is None:
        return {"CANCELLED"}, f"{label} did not finish"
    return None


class JobOperator:
    """Mixin for a modal operator that runs a BackgroundJob. Subclasses define
    ``make_job(context)`` (ValueError/FileNotFoundError: a message for the user) and
    ``apply(context, job) -> (status set, message)`` for a finished, successful job; the mixin
    reports a cancel or an error itself, with the scene unchanged."""

    job_label = "Job"
    _job: BackgroundJob | None = None
    _timer = None

    def make_job(self, context) -> BackgroundJob:
        raise NotImplementedError

    def apply(self, context, job: BackgroundJob) -> tuple[set, str]:
        raise NotImplementedError

    def _prepare(self, context) -> BackgroundJob | None:
        try:
            return self.make_job(context)
        except (ValueError, FileNotFoundError) as exc:
            self.report({"ERROR"}, str(exc))
            return None

    def finish(self, context, job: BackgroundJob) -> tuple[set, str]:
        """The outcome of a job that has stopped: cancelled, failed, or applied; an apply that
        raises has what it created removed, so the scene is as it was."""
        outcome = unsuccessful(job, self.job_label)
        if outcome is not None:
            return outcome
        before = datablocks()
        try:
            return self.apply(context, job)
        except Exception as exc:
            remove_new(before)
            return {"CANCELLED"}, f"{self.job_label} could not be applied: {exc}"

    def _report(self, job: BackgroundJob, status: set, message: str) -> set:
        level = "INFO" if "FINISHED" in status else "WARNING" if job.cancelled else "ERROR"
        self.report({level}, message)
        return status

    def execute(self, context):
        job = self._prepare(context)
        if job is None:
            return {"CANCELLED"}
        job.run()  # synchronous: background mode and scripts
        return self._report(job, *self.finish(context, job))

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        job = self._prepare(context)
        if job is None:
            return {"CANCELLED"}
        self._job = job.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.5, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _end(self, context) -> None:
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        _STATUS["text"] = ""

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()  # the job stops at its next check; the timer below then ends the operator
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if not job.finished:
            context.window_manager.progress_update(int(100 * job.progress.fraction))
            text = job.status() if not job.cancel_event.is_set() else f"{self.job_label}: cancelling..."
            context.workspace.status_text_set(text)
            _STATUS["text"] = text
            # only the sidebars showing the panel: a whole 3D view redrawn five times a second
            # costs the UI most of its time where it draws in software (a VM, Xvfb)
            for area in context.screen.areas:
                if area.type == "VIEW_3D":
                    for region in area.regions:
                        if region.type == "UI":
                            region.tag_redraw()
            return {"RUNNING_MODAL"}
        self._end(context)
        return self._report(job, *self.finish(context, job))
