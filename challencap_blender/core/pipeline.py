"""The capture pipeline: video -> 2D keypoints + silhouettes -> initial fit -> HybridNet ->
robust optimization -> Motion (+ check outputs).

Every stage is a function of arrays with a ``progress(stage, done, total)`` callback and a
``cancel()`` check (raise CaptureCancelled); nothing here touches Blender.
"""
from __future__ import annotations

import importlib.util
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .body import Template, load_template
from .camera import Camera, intrinsics_from_fov, intrinsics_from_lens, load_qualisys_calibration, parse_intrinsics
from .fit import FitOptions, FitResult, fit_monocular
from .keypoints import MediaPipeDetector, fix_label_flips, load_openpose
from .motion import Motion
from .refine import RefineOptions, RefineResult, refine_motion
from .silhouette import Silhouettes, mask_shape, masks_from_background
from .skeleton import NUM_JOINTS
from .video import VideoInfo, iter_frames, parse_frame_range, probe

ProgressFn = Callable[[str, int, int], None]
CancelFn = Callable[[], bool]


STAGES = ("init", "hybrid", "refine")


class CaptureCancelled(Exception):
    """The user cancelled; nothing was written."""


def parse_stages(text: str | tuple | list) -> tuple[str, ...]:
    """'init,hybrid,refine' (or a sequence) -> the validated stage tuple, in pipeline order.
    The initial fit always runs; 'refine' without 'hybrid' refines the initial fit itself."""
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text) if n.strip()]
    unknown = [n for n in names if n not in STAGES]
    if unknown:
        raise ValueError(f"unknown stage(s) {', '.join(unknown)}: choose from {', '.join(STAGES)}")
    if "init" not in names:
        raise ValueError("the stages must include 'init' (the initial fit every later stage starts from)")
    return tuple(n for n in STAGES if n in names)


@dataclass
class CaptureOptions:
    """What ``capture`` needs besides the video. Camera: at most one of ``fov_deg`` (horizontal
    field of view of the image width), ``focal_mm`` + ``sensor_mm`` (Blender's convention) or
    ``intrinsics`` ('FX,FY,CX,CY' px); none -> DEFAULT_LONG_SIDE_FOV_DEG (camera.py)."""

    template: str = "anny"
    fov_deg: float | None = None
    focal_mm: float | None = None
    sensor_mm: float | None = None
    intrinsics: str | None = None
    frames: str | None = None
    keypoints_dir: str | None = None
    fix_label_flips: bool = True  # undo the detector's whole-body left/right flips (keypoints.py)
    stages: tuple[str, ...] = STAGES  # initial fit, HybridNet, robust optimization (parse_stages)
    weights: str | None = None  # HybridNet weights (.pt); None: the shipped ones
    device: str = "cpu"  # where HybridNet runs: "cpu" or "cuda"
    silhouettes: bool = True  # E_S: masks from mediapipe (or background subtraction for a keypoint folder)
    fit: FitOptions = field(default_factory=FitOptions)
    refinement: RefineOptions = field(default_factory=RefineOptions)

    def __post_init__(self):
        self.stages = parse_stages(self.stages)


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
    world_landmarks: np.ndarray | None = None  # (T, 15, 3) mediapipe's own 3D joints (peer baseline)


def _noop_progress(stage: str, done: int, total: int) -> None:
    pass


def _check(cancel: CancelFn | None) -> None:
    if cancel is not None and cancel():
        raise CaptureCancelled("capture cancelled")


def resolve_camera(info: VideoInfo, options: CaptureOptions, calibrated: Camera | None = None) -> Camera:
    """The capture camera from the options (or a calibrated one), for the video's size."""
    given = [options.fov_deg is not None, options.focal_mm is not None or options.sensor_mm is not None,
             options.intrinsics is not None]
    if sum(given) > 1:
        raise ValueError("give at most one of --fov, --focal-mm/--sensor-mm and --intrinsics")
    w, h = info.width, info.height
    if options.intrinsics is not None:
        K = parse_intrinsics(options.intrinsics, w, h)
    elif options.focal_mm is not None or options.sensor_mm is not None:
        if options.focal_mm is None or options.sensor_mm is None:
            raise ValueError("--focal-mm and --sensor-mm go together")
        K = intrinsics_from_lens(w, h, options.focal_mm, options.sensor_mm)
    elif options.fov_deg is not None:
        K = intrinsics_from_fov(w, h, options.fov_deg)
    elif calibrated is not None:
        return Camera(K=calibrated.K, width=w, height=h, dist=calibrated.dist, name=calibrated.name)
    else:
        K = intrinsics_from_fov(w, h, None)
    return Camera(K=K, width=w, height=h)


def demo_clip() -> tuple[Path, Camera]:
    """The built-in demo: pose2sim's Demo_SinglePerson cam01 (real 1080x1920 60 fps video of a
    person doing lunges and arm swings, a bystander behind) and its calibrated camera."""
    spec = importlib.util.find_spec("Pose2Sim")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the demo needs the pose2sim data package: run scripts/setup.sh")
    root = Path(list(spec.submodule_search_locations)[0]) / "Demo_SinglePerson"
    video = root / "videos" / "cam01.mp4"
    calib = root / "calibration" / "Calib.qca.txt"
    if not video.is_file() or not calib.is_file():
        raise FileNotFoundError(f"pose2sim's demo data is incomplete under {root}")
    return video, load_qualisys_calibration(calib)["cam01"]


@dataclass
class Detections:
    """What the detection pass over a video found: keypoints (T, 15, 2) px, confidence (T, 15),
    silhouettes (None without segmentation), mediapipe's world joints (T, 15, 3) m (NaN where
    nobody), and the seconds spent decoding and detecting."""

    keypoints: np.ndarray
    confidence: np.ndarray
    silhouettes: Silhouettes | None
    world: np.ndarray
    timings: dict[str, float]


def detect_keypoints(video: Path, frames: range, progress: ProgressFn = _noop_progress,
                     cancel: CancelFn | None = None, segmentation: bool = True) -> Detections:
    """mediapipe keypoints (and, with ``segmentation``, the subject's masks) for ``frames`` of ``video``."""
    info = probe(video)
    T = len(frames)
    kp = np.zeros((T, NUM_JOINTS, 2))
    conf = np.zeros((T, NUM_JOINTS))
    world = np.full((T, NUM_JOINTS, 3), np.nan)
    (h, w), scale = mask_shape((info.width, info.height))
    masks = np.zeros((T, h, w), bool) if segmentation else None
    timings = {"decode": 0.0, "detect": 0.0}
    count = 0
    with MediaPipeDetector(segmentation=segmentation) as detector:
        progress("detect", 0, T)
        tick = time.perf_counter()
        for t, (_, frame) in enumerate(iter_frames(video, frames)):
            now = time.perf_counter()
            timings["decode"] += now - tick
            _check(cancel)
            kp[t], conf[t] = detector.detect(frame)
            world[t] = detector.last_world
            if masks is not None and detector.last_mask is not None:
                masks[t] = detector.last_mask
            count = t + 1
            tick = time.perf_counter()
            timings["detect"] += tick - now
            progress("detect", t + 1, T)
    sil = None if masks is None else Silhouettes(masks[:count], scale, (info.width, info.height))
    return Detections(kp[:count], conf[:count], sil, world[:count], timings)


def refine_with_hybridnet(quats_init: np.ndarray, conf: np.ndarray, weights: str | None = None,
                          device: str = "cpu") -> np.ndarray:
    """HybridNet's refined motion map (T, 15, 4) wxyz for an initial fit's (T, 15, 4) and its
    keypoint confidences (T, 15); ``weights`` a .pt file, None for the shipped model; ``device``
    'cpu' or 'cuda' (a clear error where torch sees no GPU)."""
    import torch

    from .hybridnet import SHIPPED_WEIGHTS, load_generator, refine

    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' was asked for, but this torch sees no CUDA GPU (a CPU build, or no driver)")
    model, _ = load_generator(weights or SHIPPED_WEIGHTS)
    return refine(quats_init, conf, model.to(device))


@dataclass
class StageResult:
    """The motion after the chosen stages: quats (T, 15, 4) wxyz and root_t (T, 3) m in the
    camera frame; the initial fit; the refinement (None if not run); per-stage motions in
    ``extras`` (quats_init, root_t_init, quats_hybrid, refine_energies); seconds per stage."""

    quats: np.ndarray
    root_t: np.ndarray
    fit: FitResult
    refinement: RefineResult | None
    extras: dict[str, np.ndarray]
    timings: dict[str, float]


def solve_stages(template: Template, camera: Camera, keypoints: np.ndarray, confidence: np.ndarray,
                 silhouettes: Silhouettes | None, options: CaptureOptions, progress: ProgressFn | None = None,
                 cancel: CancelFn | None = None) -> StageResult:
    """The capture's solving stages on detections: keypoints (T, 15, 2) px, undistorted, with
    confidence (T, 15); silhouettes (in distorted image space, as detected) or None."""
    progress = progress or _noop_progress
    timings: dict[str, float] = {}
    tick = time.perf_counter()
    result = fit_monocular(template.skeleton, camera.K, keypoints, confidence, options.fit,
                           progress=lambda d, n: progress("fit", d, n))
    timings["fit"] = time.perf_counter() - tick
    _check(cancel)
    quats = quats_init = result.quats(template.skeleton)
    root_t = result.root_t
    extras = {"quats_init": quats_init, "root_t_init": result.root_t}
    if "hybrid" in options.stages:
        progress("hybrid", 0, 1)
        tick = time.perf_counter()
        quats = refine_with_hybridnet(quats_init, confidence, options.weights, options.device)
        timings["hybrid"] = time.perf_counter() - tick
        extras["quats_hybrid"] = quats
        progress("hybrid", 1, 1)
        _check(cancel)
    refinement = None
    if "refine" in options.stages:
        if not options.silhouettes:
            silhouettes = None
        if silhouettes is not None and camera.has_distortion:
            silhouettes = silhouettes.undistort(camera.K, camera.dist)  # into the keypoints' pixel space

        def refine_progress(done: int, total: int) -> None:
            _check(cancel)
            progress("refine", done, total)

        tick = time.perf_counter()
        refinement = refine_motion(template.skeleton, camera.K, quats, root_t, keypoints, confidence, silhouettes,
                                   template, options.refinement, progress=refine_progress)
        timings["refine"] = time.perf_counter() - tick
        quats, root_t = refinement.quats, refinement.root_t
        extras["refine_energies"] = np.array([[*refinement.energies.get(k, (0.0, 0.0))] for k in
                                              ("3d", "2d", "temporal", "silhouette")])
    _check(cancel)
    return StageResult(quats, root_t, result, refinement, extras, timings)


def capture(video: str | Path, options: CaptureOptions | None = None, progress: ProgressFn | None = None,
            cancel: CancelFn | None = None, calibrated_camera: Camera | None = None,
            template: Template | None = None) -> CaptureResult:
    """Capture a motion from a monocular video: keypoints (mediapipe, or an OpenPose folder) and
    silhouettes, the initial fit, HybridNet, the robust optimization (``options.stages``).
    Returns the Motion in the camera frame with everything that made it."""
    options = options or CaptureOptions()
    progress = progress or _noop_progress
    video = Path(video)
    info = probe(video)
    frames = parse_frame_range(options.frames, info.frame_count)
    camera = resolve_camera(info, options, calibrated_camera)
    _check(cancel)
    timings: dict[str, float] = {}
    tick = time.perf_counter()
    template = template or load_template(options.template)
    timings["template"] = time.perf_counter() - tick
    want_masks = options.silhouettes and "refine" in options.stages
    silhouettes, world = None, None
    if options.keypoints_dir:
        tick = time.perf_counter()
        kp_raw, conf = load_openpose(options.keypoints_dir, frames)
        timings["keypoints"] = time.perf_counter() - tick
    else:
        found = detect_keypoints(video, frames, progress, cancel, segmentation=want_masks)
        kp_raw, conf, silhouettes, world = found.keypoints, found.confidence, found.silhouettes, found.world
        timings.update(found.timings)
        frames = frames[:len(kp_raw)]
    _check(cancel)
    if not (conf > 0).any():
        raise ValueError(f"{video}: no person was detected in frames {frames.start}:{frames.stop}")
    if options.fix_label_flips:
        kp_raw, conf, flips = fix_label_flips(kp_raw, conf)
    else:
        flips = np.zeros(len(kp_raw), bool)
    if want_masks and silhouettes is None:
        tick = time.perf_counter()
        silhouettes = masks_from_background(video, frames, progress=lambda d, n: progress("silhouettes", d, n),
                                            cancel=cancel)
        timings["silhouettes"] = time.perf_counter() - tick
    solved = solve_stages(template, camera, camera.undistort_pixels(kp_raw), conf, silhouettes, options,
                          progress, cancel)
    timings.update(solved.timings)
    quats, root_t = solved.quats, solved.root_t
    result, refinement = solved.fit, solved.refinement
    extras = dict(solved.extras)
    motion = Motion(quats=quats, root_t=root_t, conf=conf,
                    fps=info.fps / frames.step, rest_joints=template.joints, K=camera.K,
                    keypoints2d=kp_raw, keypoints_conf=conf, frame_indices=np.array(frames),
                    image_size=(info.width, info.height), dist=camera.dist,
                    extras={"fitted": result.fitted, "fit_cost": result.cost, "label_flips": flips,
                            "source_video": np.array(str(video.resolve())),
                            "stages": np.array(",".join(options.stages)), **extras})
    return CaptureResult(motion, template, camera, info, frames, result, timings, silhouettes, refinement, world)


def write_outputs(result: CaptureResult, out_dir: str | Path, progress: ProgressFn | None = None,
                  cancel: CancelFn | None = None, sheet_frames: int = 12, overlay_max_side: int = 1280) -> dict[str, Path]:
    """Write motion.npz, overlay.mp4 (fitted skeleton over the video, longer side at most
    ``overlay_max_side`` px) and contact_sheet.png into ``out_dir``. Each file appears only when
    complete; a cancel leaves earlier files of a previous run untouched."""
    import cv2

    from .overlay import VideoWriter, contact_sheet, draw_skeleton, fit_within

    progress = progress or _noop_progress
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    motion, camera = result.motion, result.camera
    joints_px = camera.project(motion.joints3d(), distort=True)
    T = len(motion)
    sheet_at = set(np.linspace(0, T - 1, min(sheet_frames, T)).round().astype(int).tolist())
    tiles = []
    writer = None
    try:
        progress("overlay", 0, T)
        for t, (index, frame) in enumerate(iter_frames(result.video.path, result.frames, rgb=False)):
            if t >= T:
                break
            _check(cancel)
            drawn = draw_skeleton(frame, joints_px[t], motion.keypoints2d[t], motion.keypoints_conf[t],
                                  label=f"frame {index}")
            small = fit_within(drawn, overlay_max_side)
            if writer is None:
                writer = VideoWriter(out / "overlay.mp4", motion.fps, (small.shape[1], small.shape[0]))
            writer.write(small)
            if t in sheet_at:
                tiles.append(small)
            progress("overlay", t + 1, T)
        if writer is None:
            raise ValueError("no frames to draw")
        # the motion last, so a complete motion.npz means a complete run
        sheet_tmp = out / "contact_sheet.part.png"
        cv2.imwrite(str(sheet_tmp), contact_sheet(tiles))
        writer.close(keep=True)
        writer = None
        sheet_tmp.replace(out / "contact_sheet.png")
        motion.save(out / "motion.npz")
    finally:
        if writer is not None:
            writer.close(keep=False)
        (out / "contact_sheet.part.png").unlink(missing_ok=True)
    return {"motion": out / "motion.npz", "overlay": out / "overlay.mp4", "contact_sheet": out / "contact_sheet.png"}
