"""The capture pipeline: video -> 2D keypoints + silhouettes -> initial fit -> HybridNet ->
robust optimization -> Motion (+ check outputs).

Every stage is a function of arrays with a ``progress(stage, done, total)`` callback and a
``cancel()`` check (core.util.progress: raise CancelledError); nothing here touches Blender.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..detect.detection import Detections, DetectOptions, detect_video, frame_rate_spread
from ..detect.fingers import finalize_curls, finger_curls
from ..detect.keypoints import PoseDetector
from ..detect.observations import Observations, score_detections
from ..detect.openpose import load_openpose, openpose_people
from ..detect.people import identity_switches
from ..detect.silhouette import Silhouettes, masks_from_background
from ..detect.video import VideoInfo, iter_frames, parse_frame_range, probe
from ..detect.workers import WorkerPool
from ..fit.options import FitResult
from ..io.detections import RefineInputs
from ..io.motion import Motion
from ..model.body import Template, anny_template
from ..model.camera import Camera, intrinsics_from_fov, intrinsics_from_lens, parse_intrinsics
from ..optimize.gravity import background_vertical
from ..optimize.refine import RefineResult
from ..optimize.world import world_warnings
from ..util.digest import digest
from ..util.progress import CancelFn, ProgressFn, check_cancel, no_progress, timed
from .options import BLENDER_SENSOR_MM, CaptureOptions, provenance
from .stages import check_device, solve_stages
from .trust import frame_trust


@dataclass
class CaptureResult:
    motion: Motion
    template: Template
    camera: Camera
    video: VideoInfo
    frames: range
    fit: FitResult
    timings: dict[str, float]  # seconds per stage
    silhouettes: Silhouettes | None = None
    refinement: RefineResult | None = None
    world_landmarks: np.ndarray | None = None  # (T, 15, 3) BlazePose's own 3D joints (peer baseline)
    provenance: dict | None = None  # options.provenance: resolved options, version, weights hash
    refine_inputs: RefineInputs | None = None  # what the optimization started from (detections.npz)
    warnings: list[str] = field(default_factory=list)  # what the user should check (identity switches)


def resolve_camera(info: VideoInfo, options: CaptureOptions, calibrated: Camera | None = None) -> Camera:
    """The capture camera from the options (or a calibrated one), for the video's size."""
    cam = options.camera  # CameraOptions has checked that at most one of these is given
    w, h = info.width, info.height
    if cam.intrinsics is not None:
        K = parse_intrinsics(cam.intrinsics, w, h)
    elif cam.focal_mm is not None:
        K = intrinsics_from_lens(w, h, cam.focal_mm, cam.sensor_mm or BLENDER_SENSOR_MM)
    elif cam.fov_deg is not None:
        K = intrinsics_from_fov(w, h, cam.fov_deg)
    elif calibrated is not None:
        return Camera(K=calibrated.K, width=w, height=h, dist=calibrated.dist, name=calibrated.name)
    else:
        K = intrinsics_from_fov(w, h, None)
    return Camera(K=K, width=w, height=h)


#: the person scans this process has made, newest last (a warm engine captures the same clip again and again)
_SCANS: dict[str, list] = {}
_SCANS_KEPT = 8


def _scan_people(video: Path, frames: range, scan: list[int], tiles: bool) -> list:
    """[(scan position, boxes)] of the people in the scanned frames (the first also in tiles),
    remembered by the video file's fingerprint and the frames, so capturing the same clip again
    in this process does not scan it again."""
    from ..detect.people import people_in_frame
    from ..util.digest import video_fingerprint

    key = digest(video_fingerprint(video), frames.start, frames.step, scan, tiles)
    if key in _SCANS:
        return _SCANS[key]
    wanted = {frames[i]: i for i in scan}
    per_frame: list = []
    with PoseDetector(segmentation=False) as detector:
        gap = max(1, (scan[1] - scan[0]) if len(scan) > 1 else 1) * frames.step  # only the scanned frames
        for number, image in iter_frames(video, range(frames[scan[0]], frames[scan[-1]] + 1, gap)):
            if number in wanted:
                per_frame.append(
                    (wanted[number], people_in_frame(detector.detect_still, image, tiles=tiles and not per_frame))
                )
    _SCANS[key] = per_frame
    while len(_SCANS) > _SCANS_KEPT:
        _SCANS.pop(next(iter(_SCANS)))
    return per_frame


def find_subject(
    video: Path, frames: range, info: VideoInfo, spec: str, keypoints_dir: str | None = None, tiles: bool | None = None
) -> tuple[list, int]:
    """The people of the clip's first second (core/detect/people.py; from BlazePose, or from an OpenPose
    folder's files) and the index of the one ``--person`` ``spec`` picks (-1 where nobody is in
    the first second and ``spec`` is 'largest': whoever comes is followed). ``tiles``: also look
    for small people in tiles of the first frame (default: unless ``spec`` is 'largest', which
    a person too small for the detector's whole-frame view would not be; the panel's Find People
    always looks, so its numbers are the ones N counts)."""
    from ..detect.people import choose_person, match_people, scan_frame_indices

    scan = scan_frame_indices(len(frames), info.fps / frames.step)
    if keypoints_dir:
        per_frame = openpose_people(keypoints_dir, frames, scan)
    else:
        per_frame = _scan_people(video, frames, scan, tiles if tiles is not None else spec.strip().lower() != "largest")
    people = match_people(per_frame)
    if not people:
        if spec.strip().lower() == "largest":  # nobody yet: whoever comes, as BlazePose finds them
            return people, -1
        raise ValueError(
            f"{video}: nobody in the first second of frames {frames.start}:{frames.stop} to pick --person {spec} "
            "from; start the frame range where they are (--frames)"
        )
    return people, choose_person(people, spec, (info.width, info.height))


def preflight(options: CaptureOptions) -> None:
    """Check what would otherwise fail only after detection and the fit: the HybridNet device
    and weights file (when the stage runs) and the keypoint folder (clear errors)."""
    if "hybrid" in options.stages:
        check_device(options.hybridnet.device)
        if options.hybridnet.weights is not None:
            from ..hybridnet.network import read_weights

            read_weights(options.hybridnet.weights)  # data only: a crafted file is refused before it runs
    if options.template != "anny" and not Path(options.template).exists():  # resolved after detection
        raise FileNotFoundError(f"template {options.template!r}: no such file (use 'anny' for the default body)")
    if options.keypoints_dir is not None and not Path(options.keypoints_dir).is_dir():
        raise FileNotFoundError(f"keypoint folder {options.keypoints_dir}: no such folder")
    if options.hands and options.keypoints_dir is not None:
        raise ValueError(
            "--hands runs the hand landmarker in the detection pass; an OpenPose --keypoints folder skips it"
        )


def default_body(options: CaptureOptions):
    """A ``spec -> Template`` resolver that knows only the default body ('anny', shaped by
    ``options.body``); the front ends pass templates.template_resolver for files and scans."""

    def resolve(spec: str) -> Template:
        if spec != "anny":
            raise ValueError(f"template {spec!r}: this caller resolves only 'anny' (pass a template resolver)")
        return anny_template(**options.body.phenotype())

    return resolve


@dataclass
class _Job:
    """One capture's fixed parts, shared by its steps."""

    video: Path
    info: VideoInfo
    options: CaptureOptions
    progress: ProgressFn
    cancel: CancelFn | None
    checkpoints: object | None
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    switches: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # frames where the subject may change


def capture(
    video: str | Path,
    options: CaptureOptions | None = None,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
    calibrated_camera: Camera | None = None,
    template: Template | Callable[[str], Template] | None = None,
    checkpoints=None,
    detect_runner=None,
) -> CaptureResult:
    """Capture a motion from a monocular video: keypoints (BlazePose, or an OpenPose folder) and
    silhouettes, the initial fit, HybridNet, the robust optimization (``options.stages``).
    ``template`` a ready Template, or a ``spec -> Template`` resolver of ``options.template``
    (default: the anny body only; see templates.py). Returns the Motion in the camera frame with
    everything that made it; its extras hold the provenance (resolved options, version, weights
    hash). ``checkpoints`` (core/io/checkpoints.Checkpoints): each stage's result is saved there as
    it finishes, and with ``checkpoints.resume`` the stages saved for the same video, frames and
    options are taken back instead of computed (``capture --resume``). ``detect_runner``: where
    a long clip's detection chunks run (core.detect.detection.detect_video; default: processes
    here)."""
    options = options or CaptureOptions()
    video = Path(video)
    info = probe(video)
    frames = parse_frame_range(options.frames, info.frame_count)
    camera = resolve_camera(info, options, calibrated_camera)
    preflight(options)
    check_cancel(cancel)
    job = _Job(video, info, options, progress or no_progress, cancel, checkpoints)
    video_key = _video_key(video, frames)
    # the body's model loads (anny's import and build: seconds) while the video is detected
    warming = _warm_body() if not isinstance(template, Template) and options.template == "anny" else None
    people, chosen, frames, seen = _observe(job, frames, video_key, detect_runner)
    with timed(job.timings, "template"):
        if warming is not None:
            warming.join()
        if not isinstance(template, Template):
            template = (template or default_body(options))(options.template)
    check_cancel(cancel)
    inputs_key = _inputs_key(video_key, template)  # the solving checkpoints' common part (the body hashed once)
    if options.feet_on_ground and options.world.image_lines:
        with timed(job.timings, "scene lines"):
            seen.image_up = background_vertical(video, frames, camera, seen.keypoints, seen.confidence)
    solved = solve_stages(
        template, camera, seen.undistorted(camera), options, job.progress, cancel, checkpoints,
        digest(inputs_key, seen.keypoints, seen.confidence, camera.K, camera.dist, _solve_options_key(options)),
    )  # fmt: skip
    job.timings.update(solved.timings)
    job.warnings.extend(world_warnings(solved.extras))
    record = provenance(options, video, demo=calibrated_camera is not None)
    record["threads"] = _threads_record(job.timings)
    motion = _motion(job, camera, frames, seen, solved, record, (people, chosen))
    return CaptureResult(
        motion, solved.template, camera, info, frames, solved.fit, job.timings, seen.silhouettes, solved.refinement,
        seen.world, record, solved.inputs, job.warnings,
    )  # fmt: skip


def _observe(job: _Job, frames: range, inputs_key: str, detect_runner) -> tuple[list, int, range, Observations]:
    """The subject found, detected and scored: (the people of the first second, the chosen one's
    index, the frames detected, the Observations in the video's pixels, with the silhouettes
    the optimization uses or None). Warnings for the user go to ``job.warnings``."""
    video, options, cancel = job.video, job.options, job.cancel
    want_masks = options.silhouettes and "refine" in options.stages
    calibrated = options.confidence == "calibrated" and not options.keypoints_dir
    # a long clip's detection processes start now, loading their networks during the person scan
    pool = None if options.keypoints_dir or detect_runner else WorkerPool.start(len(frames), _detect_options(options))
    try:
        with timed(job.timings, "people"):
            job.progress("people", 0, 1)
            people, chosen = find_subject(video, frames, job.info, options.person, options.keypoints_dir)
            job.progress("people", 1, 1)
        check_cancel(cancel)
        found = _detect(job, frames, inputs_key, detect_runner, (people, chosen), pool)
    finally:
        if pool is not None:
            pool.close()
    frames = frames[: len(found.keypoints)]
    check_cancel(cancel)
    if not (found.confidence > 0).any():
        from ..fit.monocular import NobodyToFitError

        raise NobodyToFitError(f"{video}: no person was detected in frames {frames.start}:{frames.stop}")
    _warn_frame_rate(job, frames, found.times)
    tick = time.perf_counter()
    seen = score_detections(
        found, job.info.fps / frames.step, options.fix_label_flips, "calibrated" if calibrated else "visibility"
    )
    if calibrated:
        job.timings["confidence"] = time.perf_counter() - tick
    seen.silhouettes = seen.silhouettes if want_masks else None
    _warn_identity_switches(job, frames, seen)
    if want_masks and seen.silhouettes is None:
        with timed(job.timings, "silhouettes"):
            seen.silhouettes = masks_from_background(
                video, frames, progress=lambda d, n: job.progress("silhouettes", d, n), cancel=cancel
            )
    return people, chosen, frames, seen


def _detect_options(options: CaptureOptions, subject_box: np.ndarray | None = None) -> DetectOptions:
    """The detection pass's settings for a capture's ``options``."""
    want_masks = options.silhouettes and "refine" in options.stages
    calibrated = options.confidence == "calibrated" and not options.keypoints_dir
    return DetectOptions(
        want_masks or calibrated, options.hands, subject_box, options.detect_max_side, options.detect_workers,
        options.pose_model, options.track_turns,
    )  # fmt: skip


def _detect(job: _Job, frames: range, inputs_key: str, detect_runner, subject, pool) -> Detections:
    """The keypoints of ``frames``: from the OpenPose folder, or BlazePose following the person
    ``subject`` = (people, chosen) names, in ``pool``'s processes where it has them."""
    video, options, cancel = job.video, job.options, job.cancel
    people, chosen = subject
    # one person: BlazePose's own whole-frame tracking; several: follow the chosen one's crop
    subject_box = people[chosen].box if people and (len(people) > 1 or options.person != "largest") else None
    if options.keypoints_dir:
        with timed(job.timings, "keypoints"):
            keypoints, visibility = load_openpose(options.keypoints_dir, frames, subject_box)
        return Detections(keypoints, visibility, None, None, {})
    settings = _detect_options(options, subject_box)
    key = digest(inputs_key, settings.segmentation, options.hands, subject_box, options.detect_max_side)
    if options.pose_model != "full":  # keys of Full detections stay those resumable captures have
        key = digest(key, options.pose_model)
    key = digest(key, "turned" if options.track_turns else "as mediapipe")
    found = detect_video(video, frames, settings, job.progress, cancel, job.checkpoints, key, detect_runner, pool)
    job.timings.update(found.timings)
    return found


def _threads_record(timings: dict[str, float]) -> dict[str, int]:
    """The thread counts a capture ran on (core/util/threads.py): its process's budget, and the
    detection's processes and each one's network threads (the landmarks depend on these; absent
    where the detections came from a checkpoint saved before they were recorded, or from files)."""
    from ..util.threads import thread_budget

    out = {"budget": thread_budget()}
    if "threads" in timings:
        processes = int(timings.get("processes", 1))
        out |= {"detect_processes": processes, "detect_network_threads": int(timings["threads"])}
    return out


def _warn_frame_rate(job: _Job, frames: range, times: np.ndarray | None) -> None:
    """A warning where the video's frames are not evenly spaced (its timing would drift)."""
    spread = frame_rate_spread(times)
    if spread is not None:
        step = frames.step
        job.warnings.append(
            f"{job.video.name} has a variable frame rate (frames {1000 * spread[0]:.0f}-{1000 * spread[1]:.0f} ms "
            f"apart): the motion is timed at a constant {job.info.fps / step:g} fps, so its timing drifts; re-encode "
            "the video at a constant rate (e.g. ffmpeg -i IN -fps_mode cfr OUT.mp4) for true timing"
        )


def _warn_identity_switches(job: _Job, frames: range, seen: Observations) -> None:
    """A warning where the tracked torso jumps: on the scored confidence, because where the
    subject is hidden behind someone, BlazePose's visibility stays high on the wrong body and
    the calibrated confidence does not."""
    switches = identity_switches(seen.keypoints, seen.confidence)
    job.switches = switches
    if len(switches):
        shown = ", ".join(str(frames[i]) for i in switches[:10]) + (" ..." if len(switches) > 10 else "")
        job.warnings.append(
            f"the tracked person may have changed at frame{'s' if len(switches) > 1 else ''} {shown} "
            "(a jump of their torso); check the overlay, or pick them with --person"
        )


def _motion(job: _Job, camera: Camera, frames: range, seen: Observations, solved, record: dict, people) -> Motion:
    """motion.npz's Motion: the solved motion with what made it (the detections in the video's
    pixels, the people, the provenance, every stage's extras)."""
    people, chosen = people
    fps = job.info.fps / frames.step
    fingers = {}
    if seen.hands is not None:  # --hands: the sides follow the flip fix
        hands_world, hands_pixels = seen.hands
        fingers = {
            "hands_world": hands_world,
            "hands2d": hands_pixels,
            "finger_curls": finalize_curls(finger_curls(hands_world), fps),
        }
    landmarks = {}
    if seen.landmarks is not None:
        landmarks = {
            "landmarks2d": seen.landmarks[..., :2],
            "landmarks_visibility": seen.landmarks[..., 2],
            "landmarks_world": seen.landmarks_world,
        }
    extras = {
        "fitted": solved.fit.fitted,
        "fit_cost": solved.fit.cost,
        "label_flips": seen.flips,
        "keypoints_visibility": seen.visibility,
        **landmarks,
        "people_boxes": np.array([p.box for p in people]).reshape(-1, 4),
        "people_first_frames": np.array([frames[p.first_frame] for p in people], dtype=int),
        "person_index": np.array(chosen),
        "subject_hidden": ~(seen.visibility > 0).any(axis=1),  # not seen: interpolated by the fit
        "identity_switches": np.array([frames[i] for i in job.switches], dtype=int),
        "source_video": np.array(str(job.video.resolve())),
        **({"frame_times": seen.frame_times} if seen.frame_times is not None else {}),
        "stages": np.array(",".join(job.options.stages)),
        "options": np.array(json.dumps(record)),
        **fingers,
        **solved.extras,
    }
    motion = Motion(
        quats=solved.quats, root_t=solved.root_t, conf=seen.confidence, fps=fps, rest_joints=solved.template.joints,
        K=camera.K, keypoints2d=seen.keypoints, keypoints_conf=seen.confidence, frame_indices=np.array(frames),
        image_size=(job.info.width, job.info.height), dist=camera.dist, extras=extras,
    )  # fmt: skip
    motion.extras["trust"] = frame_trust(motion)
    return motion


def _video_key(video: Path, frames: range) -> str:
    """The checkpoints' digest of what every stage depends on: the video file, the frames and
    the package version (the detection depends on nothing more of the capture's inputs)."""
    from ..._version import __version__
    from ..util.digest import video_fingerprint

    return digest(video_fingerprint(video), [frames.start, frames.stop, frames.step], __version__)


def _inputs_key(video_key: str, template: Template) -> str:
    """What the solving stages depend on: the video's key and the body the capture starts from."""
    return digest(video_key, digest(template.vertices, template.joints, template.name, template.phenotype))


def _warm_body():
    """A started thread that builds the default body's model (anny's import and construction, a
    few seconds on one core that the detection, waiting on its processes or on torch, leaves
    idle); anny_template then finds it built. A failure here is left for the real call to say."""
    import contextlib
    import threading

    from ..model.body import anny_model

    def build():
        with contextlib.suppress(Exception):  # the same call on the main thread reports it
            anny_model()

    thread = threading.Thread(target=build, name="challencap-body", daemon=True)
    thread.start()
    return thread


def _solve_options_key(options: CaptureOptions) -> dict:
    """The options the solving stages' checkpoints depend on: all but the outputs' and the
    detection's processes, with the HybridNet weights' hash."""
    record = provenance(options)
    record["options"] = {k: v for k, v in record["options"].items() if k not in ("export", "detect_workers")}
    return {k: record[k] for k in ("options", "hybridnet_weights", "hybridnet_weights_sha256")}
