"""The Capture and Export operators. Capture runs the pure pipeline as a BackgroundJob
(blender/jobs.py): rigging a selected mesh, detection, initial fit, HybridNet and the robust
optimization all run in the worker and honour Esc; ``apply_capture`` bakes a finished job into
the scene (a new armature, mesh, action and camera) and removes whatever it created if baking
fails, so an error, like a cancel, leaves the scene as it was."""

from __future__ import annotations

from pathlib import Path

import bpy

from ..core.pipeline.options import DEFAULT_FBX_PRESET, FBX_PRESETS
from .jobs import BackgroundJob, JobOperator, datablocks, remove_new, unsuccessful

#: the armature's custom properties naming its capture's saved state (Refine Again) and camera
CAPTURE_DIR_PROP = "challencap_capture"
CAMERA_PROP = "challencap_camera"


def capture_state_dir(name: str) -> Path:
    """Where a panel capture keeps what Refine Again needs (its motion.npz and detections.npz):
    beside the saved .blend (//challencap/NAME-TIME), else under ~/.cache/challencap/captures."""
    import time

    stamp = time.strftime("%Y%m%d-%H%M%S")
    if bpy.data.filepath:
        return Path(bpy.path.abspath("//")) / "challencap" / f"{name}-{stamp}"
    from ..core.util.paths import cache_root

    return cache_root() / "captures" / f"{name}-{stamp}"


def capture_job(task, name: str = "capture", in_subprocess: bool = False) -> BackgroundJob:
    """A job doing ``task`` (worker.CaptureWork: the video, its options, the body); the result is
    a core.pipeline.capture.CaptureResult. With ``task.state_dir`` the job also saves what Refine
    Again needs there (``job.state_dir``). ``in_subprocess``: the work runs in the session's warm
    child Python process (worker.ENGINE), so the UI never waits for the GIL and no capture waits
    for the imports again, where one can be started and no Blender importer is needed (an FBX
    template file); otherwise in the job's thread."""
    from dataclasses import replace

    from ..worker import ENGINE, capture_work, child_environment, child_python
    from .scan_import import scan_readers

    readers = scan_readers()
    needs_blender = Path(str(task.options.template)).suffix.lower() in readers
    child = in_subprocess and not needs_blender and child_python() is not None
    env = child_environment() if child else None  # here, on the main thread

    def work(progress, cancel):
        if child:  # on the session's warm engine (worker.ENGINE), started now if it is not running
            return ENGINE.run(capture_work, {"work": replace(task, lean=True)}, progress, cancel, env)
        return capture_work(replace(task, scan_readers=readers), progress=progress, cancel=cancel)

    job = BackgroundJob(work, "ChallenCap", name)
    job.state_dir = task.state_dir
    job.in_subprocess = child
    return job


def apply_capture(context, job: BackgroundJob) -> tuple[set, str]:
    """Bake a finished job into the scene: ({'FINISHED'}, message), or ({'CANCELLED'}, why)
    with the scene unchanged (cancelled, failed, or failed while baking)."""
    from .capture_scene import build_capture_scene

    outcome = unsuccessful(job, "Capture")
    if outcome is not None:
        return outcome
    scene = context.scene
    before = datablocks()
    timing = (scene.render.fps, scene.render.fps_base, scene.frame_start, scene.frame_end)
    target = getattr(scene.challencap, "target_armature", None)
    try:
        if target is not None:
            from .retarget import build_target_scene

            arm, _, cam, action = build_target_scene(job.result, target, scene.challencap.bone_map, job.name, scene)
        else:
            arm, mesh, cam, action = build_capture_scene(job.result, name=job.name, scene=scene)
    except Exception as exc:
        remove_new(before)
        scene.render.fps, scene.render.fps_base, scene.frame_start, scene.frame_end = timing
        return {"CANCELLED"}, f"Capture could not be baked: {exc}"
    state_dir = getattr(job, "state_dir", None)
    if state_dir is not None:
        arm[CAPTURE_DIR_PROP] = str(state_dir)
        arm[CAMERA_PROP] = cam.name
        if target is not None:  # Pin maps the rig's pose back through the same map
            from .review import BONE_MAP_PROPERTY

            arm[BONE_MAP_PROPERTY] = str(scene.challencap.bone_map)
    show_capture(context, arm, cam)
    T = len(job.result.motion)
    message = f"Captured {T} frames of {job.result.video.path.name} onto {arm.name} (action {action.name})"
    if "template_phenotype" in job.result.motion.extras:
        from ..core.fit.shape import body_summary

        message += "; " + body_summary(str(job.result.motion.extras["template_phenotype"]))
    for warning in job.result.warnings:
        message += f"; warning: {warning}"
    return {"FINISHED"}, message


def _is_startup_cube(obj) -> bool:
    """The factory startup file's cube, untouched (a user's own cube is left alone)."""
    return (obj.name == "Cube" and obj.type == "MESH" and len(obj.data.vertices) == 8
            and tuple(obj.location) == (0.0, 0.0, 0.0) and tuple(obj.scale) == (1.0, 1.0, 1.0))  # fmt: skip


def show_capture(context, arm, cam) -> None:
    """The result ready to play: the capture camera active and every 3D view looking through it
    (the video as its background), the armature selected and active, the startup cube hidden,
    the timeline at the clip's first frame, playback dropping frames to keep the clip's speed."""
    scene = context.scene
    scene.camera = cam
    for obj in context.view_layer.objects:
        obj.select_set(obj == arm)
        if _is_startup_cube(obj):
            obj.hide_set(True)
    context.view_layer.objects.active = arm
    scene.frame_set(scene.frame_start)
    scene.sync_mode = "FRAME_DROP"
    screen = getattr(context, "screen", None)
    for area in screen.areas if screen is not None else ():
        if area.type == "VIEW_3D":
            area.spaces.active.region_3d.view_perspective = "CAMERA"


def _job_from_settings(context) -> BackgroundJob:
    """A job for the scene's settings (raises ValueError with what to fix)."""
    from ..worker import CaptureWork
    from .operators import scan_from_object
    from .props import capture_options, preferences

    settings = context.scene.challencap
    if not settings.video:
        raise ValueError("choose a video first")
    video = bpy.path.abspath(settings.video)
    if not Path(video).is_file():
        raise ValueError(f"the video {video} does not exist")
    prefs = preferences(context)
    options = capture_options(settings, prefs)
    scan, name = None, "template"
    if settings.template_source == "OBJECT":
        obj = settings.template_object
        if obj is None:
            raise ValueError("choose the template mesh")
        scan, name = scan_from_object(obj, settings.template_height), obj.name  # read here: bpy on the main thread
    threads = prefs.threads if prefs is not None and prefs.threads else 0
    stem = Path(video).stem
    task = CaptureWork(
        video, options, scan=scan, template_name=name, state_dir=capture_state_dir(stem), threads=threads
    )
    return capture_job(task, name=stem, in_subprocess=not bpy.app.background)


class CHALLENCAP_OT_capture(JobOperator, bpy.types.Operator):
    """Capture the video's motion onto the template as a new action (runs in the background; Esc cancels)"""

    bl_idname = "challencap.capture"
    bl_label = "Capture"
    bl_options = {"REGISTER", "UNDO"}
    job_label = "Capture"

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT" and hasattr(context.scene, "challencap")

    def make_job(self, context) -> BackgroundJob:
        return _job_from_settings(context)

    def apply(self, context, job: BackgroundJob) -> tuple[set, str]:
        return apply_capture(context, job)


def refine_again_job(arm_obj, settings, prefs) -> BackgroundJob:
    """A job running the robust optimization of ``arm_obj``'s capture again with the panel's
    optimization settings (core.pipeline.refine_again); the new motion replaces the saved one."""
    from ..core.pipeline.refine_again import refine_again
    from ..core.util import schema
    from .props import capture_options

    folder = arm_obj.get(CAPTURE_DIR_PROP)
    if not folder:
        raise ValueError(f"{arm_obj.name} was not captured by this panel (no saved capture to refine again)")
    folder = Path(folder)
    # everything the panel says, but the scene's and the machine's settings, which are not the
    # capture's: refine_again says which of the rest would need a new capture
    scene_keys = {"target", "bone_map", "blender", "fbx_preset", "device", "weights", "template"}
    flat = schema.flatten(capture_options(settings, prefs))
    overrides = {k: v for k, v in flat.items() if k not in scene_keys}

    def work(progress, cancel):
        result = refine_again(folder, overrides, progress=progress, cancel=cancel)
        result.motion.save(folder / "motion.npz")
        return result

    return BackgroundJob(work, "ChallenCap", arm_obj.name)


def apply_refine_again(context, job: BackgroundJob, arm_obj, bone_map: str) -> tuple[set, str]:
    """The refined motion onto ``arm_obj`` as a new action (the previous one stashed): baked
    on our own capture armature, retargeted onto an animator's; the capture camera follows the
    new ground plane."""
    from ..core.model.blender_space import motion_camera_matrix, template_foot_height
    from .bake import BONES, bake_motion

    result = job.result
    name = f"{arm_obj.name}_refined"
    if all(b in arm_obj.data.bones for b in BONES) and "challencap_rest_to_scan_quats" not in arm_obj:
        camera_matrix = motion_camera_matrix(result.motion, template_foot_height(result.template))
        action = bake_motion(arm_obj, result.motion, camera_matrix, name=name, scene=context.scene)
    else:
        from .retarget import retarget_motion, target_camera_matrix

        action, keys, _ = retarget_motion(arm_obj, result.motion, bone_map, name=name, scene=context.scene)
        camera_matrix = target_camera_matrix(arm_obj, keys)
    cam = bpy.data.objects.get(arm_obj.get(CAMERA_PROP, ""))
    if cam is not None and cam.type == "CAMERA":
        from mathutils import Matrix

        cam.matrix_world = Matrix(camera_matrix.tolist())
    seconds = result.timings.get("refine", 0.0)
    return {"FINISHED"}, f"Refined {len(result.motion)} frames again in {seconds:.1f} s: action {action.name}"


class CHALLENCAP_OT_refine_again(JobOperator, bpy.types.Operator):
    """Rerun only the optimization of the active armature's capture with the panel's weights (a new action)"""

    bl_idname = "challencap.refine_again"
    bl_label = "Refine Again"
    bl_options = {"REGISTER", "UNDO"}
    job_label = "Refine Again"

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return context.mode == "OBJECT" and obj is not None and obj.type == "ARMATURE" and CAPTURE_DIR_PROP in obj

    def make_job(self, context) -> BackgroundJob:
        from .props import preferences

        self._arm_name = context.active_object.name
        return refine_again_job(context.active_object, context.scene.challencap, preferences(context))

    def apply(self, context, job: BackgroundJob) -> tuple[set, str]:
        arm = bpy.data.objects.get(self._arm_name)
        if arm is None:
            return {"CANCELLED"}, f"the armature {self._arm_name} is gone"
        return apply_refine_again(context, job, arm, context.scene.challencap.bone_map)


#: the image the panel shows the first second's people in
PEOPLE_IMAGE = "ChallenCap People"


def people_preview(video: str, frames: range, fps: float, people, chosen: int, path: Path) -> Path:
    """The first scanned frame of ``video`` with each person's box drawn and numbered as
    --person counts them (1 = leftmost; the current choice in green), as a PNG at ``path``."""
    import cv2

    from ..core.detect.video import iter_frames

    _, frame = next(iter_frames(video, range(frames.start, frames.start + 1), rgb=False))
    for k, person in enumerate(people):
        colour = (80, 220, 80) if k == chosen else (60, 160, 255)
        x0, y0, x1, y1 = person.box.astype(int)
        thick = max(2, frame.shape[0] // 300)
        cv2.rectangle(frame, (x0, y0), (x1, y1), colour, thick)
        cv2.putText(frame, str(k + 1), (x0 + 4, y0 + 12 * thick), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * thick, colour, thick)
    scale = 512 / max(frame.shape[:2])
    small = cv2.resize(frame, (int(frame.shape[1] * scale), int(frame.shape[0] * scale)))
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), small)
    return path


class CHALLENCAP_OT_find_people(bpy.types.Operator):
    """Find the people in the video's first second and show them numbered; pick one with the buttons below"""

    bl_idname = "challencap.find_people"
    bl_label = "Find People"

    def execute(self, context):
        import tempfile

        from ..core.detect.video import parse_frame_range, probe
        from ..core.pipeline.capture import find_subject
        from .props import capture_options

        settings = context.scene.challencap
        try:
            if not settings.video or not Path(bpy.path.abspath(settings.video)).is_file():
                raise ValueError("choose a video first")
            video = bpy.path.abspath(settings.video)
            options = capture_options(settings)
            info = probe(video)
            frames = parse_frame_range(options.frames, info.frame_count)
            people, chosen = find_subject(Path(video), frames, info, options.person, tiles=True)
            if not people:
                raise ValueError(f"nobody in the first second of {Path(video).name} (start the range where they are)")
        except (ValueError, FileNotFoundError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        path = people_preview(
            video, frames, info.fps, people, chosen, Path(tempfile.gettempdir()) / "challencap_people.png"
        )
        image = bpy.data.images.get(PEOPLE_IMAGE)
        if image is None:
            image = bpy.data.images.load(str(path))
            image.name = PEOPLE_IMAGE
        else:
            image.filepath = str(path)
            image.reload()
        image.preview_ensure()
        settings.people_found = len(people)
        self.report(
            {"INFO"}, f"{len(people)} people in the first second; --person {options.person} is number {chosen + 1}"
        )
        return {"FINISHED"}


class CHALLENCAP_OT_pick_person(bpy.types.Operator):
    """Follow this person (numbered from the left in the picture above)"""

    bl_idname = "challencap.pick_person"
    bl_label = "Pick Person"

    index: bpy.props.IntProperty(name="Person", min=1, default=1)

    def execute(self, context):
        context.scene.challencap.person = str(self.index)
        return bpy.ops.challencap.find_people()


class CHALLENCAP_OT_export(bpy.types.Operator):
    """Export the active captured armature and its mesh to FBX, glTF and BVH"""

    bl_idname = "challencap.export"
    bl_label = "Export"
    bl_options = {"REGISTER"}

    fbx_preset: bpy.props.EnumProperty(
        name="FBX",
        default=DEFAULT_FBX_PRESET,
        items=[(name, label, axes) for name, (label, axes) in FBX_PRESETS.items()],
        description="axes and scale of the FBX (default: the panel's FBX Preset)",
    )

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and context.mode == "OBJECT"

    def execute(self, context):
        from .export import export_bvh, export_fbx, export_gltf, skinned_meshes

        arm = context.active_object
        meshes = skinned_meshes(arm) or [c for c in arm.children if c.type == "MESH"]
        if not meshes:
            self.report({"ERROR"}, f"{arm.name} has no skinned mesh to export")
            return {"CANCELLED"}
        settings = context.scene.challencap
        preset = self.fbx_preset if self.properties.is_property_set("fbx_preset") else settings.fbx_preset
        out = Path(bpy.path.abspath(settings.output_dir))
        out.mkdir(parents=True, exist_ok=True)
        scene = context.scene
        paths = [
            export_fbx(out / f"{arm.name}.fbx", arm, meshes, preset),
            export_gltf(out / f"{arm.name}.glb", arm, meshes),
            export_bvh(out / f"{arm.name}.bvh", arm, scene.frame_start, scene.frame_end),
        ]
        self.report({"INFO"}, "Exported " + ", ".join(p.name for p in paths) + f" to {out}")
        return {"FINISHED"}


class CHALLENCAP_OT_retarget(bpy.types.Operator):
    """Bake a capture's motion.npz onto the active armature as a new action (the old one is stashed)"""

    bl_idname = "challencap.retarget"
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}

    filepath: bpy.props.StringProperty(name="Motion", subtype="FILE_PATH", description="a capture's motion.npz")
    filter_glob: bpy.props.StringProperty(default="*.npz", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and context.mode in ("OBJECT", "POSE")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        from ..core.io.motion import Motion
        from .retarget import retarget_motion

        arm = context.active_object
        try:
            motion = Motion.load(bpy.path.abspath(self.filepath))
            action, keys, used = retarget_motion(
                arm, motion, context.scene.challencap.bone_map, name=Path(self.filepath).parent.name or "capture"
            )
        except (OSError, ValueError) as exc:
            self.report({"ERROR"}, f"Retarget: {exc}")
            return {"CANCELLED"}
        self.report(
            {"INFO"},
            f"Baked {len(motion)} frames onto {arm.name} ({used.name} map, {len(keys.bones)} bones) "
            f"as action {action.name}",
        )
        return {"FINISHED"}


classes = (
    CHALLENCAP_OT_capture,
    CHALLENCAP_OT_refine_again,
    CHALLENCAP_OT_find_people,
    CHALLENCAP_OT_pick_person,
    CHALLENCAP_OT_export,
    CHALLENCAP_OT_retarget,
)
