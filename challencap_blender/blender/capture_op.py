"""The Capture operator: the pure pipeline in a worker thread, polled by a modal timer.

``CaptureJob`` runs ``core.pipeline.capture`` on plain Python/numpy inputs and never touches
bpy; ``apply_capture`` bakes a finished job into the scene (a new armature, mesh, action and
camera) and removes whatever it created if baking fails, so an error, like a cancel, leaves the
scene as it was. Under ``blender -b`` (no timers while a script runs) ``execute`` runs the same
job synchronously."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import bpy


@dataclass
class CaptureJob:
    """One capture running in a thread. ``stage``/``done``/``total`` report progress, ``fps`` the
    current stage's frames per second; ``result`` or ``error`` once ``finished``."""

    video: str
    options: object  # core.pipeline.CaptureOptions
    template: object = None  # core.body.Template, or None: options.template is loaded
    name: str = "capture"
    stage: str = "starting"
    done: int = 0
    total: int = 1
    fps: float = 0.0
    result: object = None
    error: BaseException | None = None
    cancel_event: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _stage_start: float = 0.0

    def start(self) -> "CaptureJob":
        self._thread = threading.Thread(target=self.run, name="challencap-capture", daemon=True)
        self._thread.start()
        return self

    def run(self) -> None:
        from ..core.pipeline import capture

        try:
            self.result = capture(self.video, self.options, progress=self._progress,
                                  cancel=self.cancel_event.is_set, template=self.template)
        except BaseException as exc:  # reported on the main thread
            self.error = exc

    def _progress(self, stage: str, done: int, total: int) -> None:
        now = time.perf_counter()
        if stage != self.stage:
            self.stage, self._stage_start = stage, now
        self.done, self.total = done, total
        self.fps = done / max(now - self._stage_start, 1e-6) if done else 0.0

    def cancel(self) -> None:
        self.cancel_event.set()

    @property
    def finished(self) -> bool:
        return self._thread is not None and not self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def status(self) -> str:
        rate = f", {self.fps:.0f}/s" if self.fps else ""
        return f"ChallenCap: {self.stage} {self.done}/{self.total}{rate} - Esc to cancel"


#: the datablock kinds a capture creates (build_capture_scene): what a failed bake removes
CREATED_KINDS = ("objects", "actions", "armatures", "meshes", "cameras", "images", "movieclips", "materials")


def _datablocks() -> dict[str, set]:
    return {kind: set(getattr(bpy.data, kind)) for kind in CREATED_KINDS}


def _remove_new(before: dict[str, set]) -> None:
    for kind in CREATED_KINDS:
        data = getattr(bpy.data, kind)
        for block in set(data) - before[kind]:
            data.remove(block)


def apply_capture(context, job: CaptureJob) -> tuple[set, str]:
    """Bake a finished job into the scene: ({'FINISHED'}, message), or ({'CANCELLED'}, why)
    with the scene unchanged (cancelled, failed, or failed while baking)."""
    from ..core.pipeline import CaptureCancelled
    from .capture_scene import build_capture_scene

    if job.error is not None:
        if isinstance(job.error, CaptureCancelled):
            return {"CANCELLED"}, "Capture cancelled; the scene is unchanged"
        return {"CANCELLED"}, f"Capture failed: {job.error}"
    if job.result is None:
        return {"CANCELLED"}, "Capture did not finish"
    scene = context.scene
    before = _datablocks()
    timing = (scene.render.fps, scene.render.fps_base, scene.frame_start, scene.frame_end)
    try:
        arm, mesh, cam, action = build_capture_scene(job.result, name=job.name, scene=scene)
    except Exception as exc:
        _remove_new(before)
        scene.render.fps, scene.render.fps_base, scene.frame_start, scene.frame_end = timing
        return {"CANCELLED"}, f"Capture could not be baked: {exc}"
    T = len(job.result.motion)
    return {"FINISHED"}, f"Captured {T} frames of {Path(job.video).name} onto {arm.name} (action {action.name})"


def _job_from_settings(context) -> CaptureJob:
    """A job for the scene's settings (raises ValueError with what to fix)."""
    from .props import capture_options, phenotype, preferences

    settings = context.scene.challencap
    if not settings.video:
        raise ValueError("choose a video first")
    video = bpy.path.abspath(settings.video)
    if not Path(video).is_file():
        raise ValueError(f"the video {video} does not exist")
    prefs = preferences(context)
    options = capture_options(settings, prefs)
    template = None
    if settings.template_source == "ANNY":
        from ..core.body import load_template

        template = load_template("anny", **phenotype(settings))
    elif settings.template_source == "OBJECT":
        obj = settings.template_object
        if obj is None:
            raise ValueError("choose the template mesh")
        from ..rigging.rig import rig_scan
        from .operators import _scan_from_object

        template = rig_scan(_scan_from_object(obj)).template(name=obj.name)
    if prefs is not None and prefs.threads:
        import torch

        torch.set_num_threads(prefs.threads)
    return CaptureJob(video, options, template, name=Path(video).stem)


class CHALLENCAP_OT_capture(bpy.types.Operator):
    """Capture the video's motion onto the template as a new action (runs in the background; Esc cancels)"""

    bl_idname = "challencap.capture"
    bl_label = "Capture"
    bl_options = {"REGISTER", "UNDO"}

    _job: CaptureJob | None = None
    _timer = None

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT" and hasattr(context.scene, "challencap")

    def _start(self, context) -> CaptureJob | None:
        try:
            return _job_from_settings(context)
        except (ValueError, FileNotFoundError) as exc:
            self.report({"ERROR"}, str(exc))
            return None

    def execute(self, context):
        job = self._start(context)
        if job is None:
            return {"CANCELLED"}
        job.run()  # synchronous: background mode and scripts
        status, message = apply_capture(context, job)
        self.report({"INFO"} if "FINISHED" in status else {"ERROR"}, message)
        return status

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        job = self._start(context)
        if job is None:
            return {"CANCELLED"}
        self._job = job.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _end(self, context) -> None:
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        context.scene.challencap.status = ""

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()
        if event.type != "TIMER":
            return {"RUNNING_MODAL"} if event.type == "ESC" else {"PASS_THROUGH"}
        if not job.finished:
            context.window_manager.progress_update(int(100 * job.done / max(job.total, 1)))
            context.workspace.status_text_set(job.status())
            context.scene.challencap.status = job.status()
            for area in context.screen.areas:
                if area.type == "VIEW_3D":
                    area.tag_redraw()
            return {"RUNNING_MODAL"}
        self._end(context)
        status, message = apply_capture(context, job)
        self.report({"INFO"} if "FINISHED" in status else {"WARNING"} if job.cancel_event.is_set() else {"ERROR"},
                    message)
        return status


class CHALLENCAP_OT_export(bpy.types.Operator):
    """Export the active captured armature and its mesh to FBX, glTF and BVH"""

    bl_idname = "challencap.export"
    bl_label = "Export"
    bl_options = {"REGISTER"}

    fbx_preset: bpy.props.EnumProperty(name="FBX", default="unity",
                                       items=[("unity", "Unity", "Y up, -Z forward"), ("unreal", "Unreal", "Z up, X forward")])

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and context.mode == "OBJECT"

    def execute(self, context):
        from .export import export_bvh, export_fbx, export_gltf

        arm = context.active_object
        meshes = [c for c in arm.children if c.type == "MESH"]
        if not meshes:
            self.report({"ERROR"}, f"{arm.name} has no skinned mesh to export")
            return {"CANCELLED"}
        out = Path(bpy.path.abspath(context.scene.challencap.output_dir))
        out.mkdir(parents=True, exist_ok=True)
        scene = context.scene
        paths = [export_fbx(out / f"{arm.name}.fbx", arm, meshes[0], self.fbx_preset),
                 export_gltf(out / f"{arm.name}.glb", arm, meshes[0]),
                 export_bvh(out / f"{arm.name}.bvh", arm, scene.frame_start, scene.frame_end)]
        self.report({"INFO"}, "Exported " + ", ".join(p.name for p in paths) + f" to {out}")
        return {"FINISHED"}


classes = (CHALLENCAP_OT_capture, CHALLENCAP_OT_export)
