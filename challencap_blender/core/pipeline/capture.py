"""The capture pipeline: video -> 2D keypoints + silhouettes -> initial fit -> HybridNet ->
robust optimization -> Motion (+ check outputs).

Every stage is a function of arrays with a ``progress(stage, done, total)`` callback and a
``cancel()`` check (core.progress: raise Cancelled); nothing here touches Blender.
"""

from __future__ import annotations

import importlib.util
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..detect.confidence import calibrated_confidence, confidence_features, mirror_world
from ..detect.contacts import (
    HEELS,
    ankle_heights,
    body_up,
    contact_probabilities,
    flatten_feet,
    ground_from_ankles,
    torso_lengths_px,
)
from ..detect.detection import Detections, detect_frames, detect_keypoints, detect_video, frame_rate_spread
from ..detect.fingers import finalize_curls, finger_curls
from ..detect.keypoints import MediaPipeDetector, fix_label_flips, load_openpose, mirror_landmarks, openpose_people
from ..detect.people import identity_switches
from ..detect.silhouette import Silhouettes, masks_from_background
from ..detect.video import VideoInfo, iter_frames, parse_frame_range, probe
from ..fit.monocular import FitResult, fit_monocular
from ..fit.shape import ShapeFit, fit_phenotype, unfitted_phenotype_json
from ..io.motion import Motion
from ..model.blender_space import template_foot_height
from ..model.body import PHENOTYPES, Template, anny_template
from ..model.camera import (
    Camera,
    intrinsics_from_fov,
    intrinsics_from_lens,
    load_qualisys_calibration,
    parse_intrinsics,
)
from ..model.landmarks import keypoint_offsets, posed_landmarks, regressor_for
from ..model.skeleton import JOINT_INDEX, Skeleton
from ..optimize.extremities import END_JOINT_INDICES, end_point_offsets, solve_end_joints
from ..optimize.refine import RefineResult, refine_motion
from ..util.digest import digest
from ..util.files import atomic_write
from ..util.frames import in_frame_chunks
from ..util.progress import CancelFn, Cancelled, ProgressFn, check_cancel, no_progress, stage_progress
from .options import BLENDER_SENSOR_MM, STAGES, CaptureOptions, parse_stages, provenance, solver_options

__all__ = [
    "STAGES", "CaptureOptions", "Cancelled", "Detections", "detect_frames", "detect_keypoints", "parse_stages",
    "capture", "solve_stages", "write_outputs",
]  # fmt: skip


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
    provenance: dict | None = None  # options.provenance: resolved options, version, weights hash
    refine_inputs: "RefineInputs | None" = None  # what the optimization started from (detections.npz)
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


def looped_demo_clip(out: str | Path, frames: int, scale: float = 1.0) -> Path:
    """The demo clip played forth and back (a continuous motion, real footage) to ``frames``
    frames, written to ``out`` (.mp4): a long take for the benchmarks and the chunked tests.
    ``scale``: each frame resized by it (INTER_AREA; the demo's own camera then needs K scaled
    alike)."""
    import cv2

    from ..render.overlay import VideoWriter

    video, _ = demo_clip()
    info = probe(video)
    size = (round(info.width * scale), round(info.height * scale))
    images = [im if scale == 1.0 else cv2.resize(im, size, interpolation=cv2.INTER_AREA)
              for _, im in iter_frames(video, rgb=False)]  # fmt: skip
    order = list(range(len(images))) + list(range(len(images) - 2, 0, -1))
    writer = VideoWriter(out, info.fps, size)
    for t in range(frames):
        writer.write(images[order[t % len(order)]])
    writer.close()
    return Path(out)


@dataclass
class ScoredDetections:
    """Detections after capture's label-flip fix and confidence: keypoints (T, 15, 2) px, C
    (T, 15), the detector's visibility (T, 15), its world joints (T, 15, 3) m mirrored with the
    keypoints (None without), the mirrored frames (T,) bool, and core.confidence's features
    (T, 15, F) where they were computed (None otherwise), and mediapipe's 33 landmarks (T, 33,
    3) [px, px, visibility] and their world positions (T, 33, 3) m, mirrored likewise (None
    where not given)."""

    keypoints: np.ndarray
    confidence: np.ndarray
    visibility: np.ndarray
    world: np.ndarray | None
    flips: np.ndarray
    features: np.ndarray | None
    landmarks: np.ndarray | None = None
    landmarks_world: np.ndarray | None = None
    contacts: np.ndarray | None = None


def score_detections(
    keypoints: np.ndarray,
    visibility: np.ndarray,
    world: np.ndarray | None = None,
    silhouettes: Silhouettes | None = None,
    fix_flips: bool = True,
    confidence: str = "calibrated",
    features: bool = False,
    landmarks: np.ndarray | None = None,
    landmarks_world: np.ndarray | None = None,
    fps: float | None = None,
) -> ScoredDetections:
    """Capture's steps between detection and the fit, shared by everything that must see what
    capture sees (the rendered training takes, the benchmarks): the label-flip fix on keypoints
    (T, 15, 2), visibility (T, 15) and world joints (T, 15, 3), then the confidence C
    ('calibrated': core/confidence.py, which needs the world joints; 'visibility': the
    detector's score). ``features``: also return the confidence's features. mediapipe's 33
    ``landmarks`` (T, 33, 3) and ``landmarks_world`` (T, 33, 3), where given, are mirrored in
    the same frames; with them and the video's ``fps``, also the feet's contact probabilities
    (T, 4) (core/contacts.py)."""
    if fix_flips:
        keypoints, visibility, flips = fix_label_flips(keypoints, visibility)
    else:
        flips = np.zeros(len(keypoints), bool)
    if world is not None:
        world = mirror_world(world, flips)
    landmarks, landmarks_world = (
        None if a is None else mirror_landmarks(a, flips) for a in (landmarks, landmarks_world)
    )
    f = None
    if confidence == "calibrated" or features:
        f = confidence_features(keypoints, visibility, world, flips, silhouettes)
    conf = (
        calibrated_confidence(keypoints, visibility, world, flips, features=f)
        if confidence == "calibrated"
        else visibility
    )
    contacts = None
    if landmarks is not None and landmarks_world is not None and fps:
        contacts = contact_probabilities(landmarks, landmarks_world, torso_lengths_px(keypoints), fps)
    return ScoredDetections(
        keypoints, conf, visibility, world, flips, f if features else None, landmarks, landmarks_world, contacts
    )


def check_device(device: str) -> None:
    """ValueError unless ``device`` is 'cpu', or 'cuda' with a GPU torch can use."""
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ValueError("device 'cuda' was asked for, but this torch sees no CUDA GPU (a CPU build, or no driver)")


def run_hybridnet(
    quats_init: np.ndarray,
    conf: np.ndarray,
    weights: str | None = None,
    device: str = "cpu",
    cancel: CancelFn | None = None,
    visibility: np.ndarray | None = None,
    world: np.ndarray | None = None,
    skeleton: Skeleton | None = None,
) -> np.ndarray:
    """HybridNet's corrected motion map (T, 15, 4) wxyz for an initial fit's (T, 15, 4) and its
    keypoint confidences (T, 15); ``weights`` a .pt file, None for the shipped model; ``device``
    'cpu' or 'cuda' (a clear error where torch sees no GPU); ``cancel`` checked between passes.
    The network's C input is the kind of confidence it was trained on: weights trained on raw
    visibility (error-model takes, or rendered takes with ``confidence = 'visibility'``) get
    ``visibility`` (T, 15) where it is given, instead of ``conf``. Weights trained with the world
    map get mediapipe's world joints ``world`` (T, 15, 3) m (label flips undone) posed on
    ``skeleton`` (hybridnet.world_map), where both are given."""
    from ..hybridnet.network import SHIPPED_WEIGHTS, correct_motion, load_generator, trained_confidence, world_map

    check_device(device)
    model, meta = load_generator(weights or SHIPPED_WEIGHTS)
    if visibility is not None and trained_confidence(meta) == "visibility":
        conf = visibility
    maps = world_map(skeleton, world) if model.world_input and world is not None and skeleton is not None else None
    return correct_motion(quats_init, conf, model.to(device), cancel=cancel, world=maps)


@dataclass
class StageResult:
    """The motion after the chosen stages: quats (T, 15, 4) wxyz and root_t (T, 3) m in the
    camera frame; the initial fit; the refinement (None if not run); per-stage motions in
    ``extras`` (quats_init, root_t_init, quats_hybrid, refine_energies, template_phenotype);
    seconds per stage; the template the motion is on (the body fitted by core/shape.py where
    ``fits_shape``, else the one given) and that fit (or None)."""

    quats: np.ndarray
    root_t: np.ndarray
    fit: FitResult
    refinement: RefineResult | None
    extras: dict[str, np.ndarray]
    timings: dict[str, float]
    template: Template  # the body the motion is on: the fitted one where core.shape ran
    shape: ShapeFit | None = None
    inputs: "RefineInputs | None" = None  # what the optimization started from (Refine Again)


def solve_stages(
    template: Template,
    camera: Camera,
    keypoints: np.ndarray,
    confidence: np.ndarray,
    silhouettes: Silhouettes | None,
    options: CaptureOptions,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
    visibility: np.ndarray | None = None,
    world: np.ndarray | None = None,
    contacts: np.ndarray | None = None,
    landmarks: np.ndarray | None = None,
    landmarks_world: np.ndarray | None = None,
    checkpoints=None,
    key: str = "",
) -> StageResult:
    """The capture's solving stages on detections: keypoints (T, 15, 2) px, undistorted, with
    confidence (T, 15); silhouettes (in distorted image space, as detected) or None; the
    detector's raw visibility (T, 15) for HybridNet weights trained on it (run_hybridnet);
    mediapipe's world joints (T, 15, 3) m, label flips undone, for E_W (or None); the feet's
    contact probabilities (T, 4) (core/contacts.py) for E_C and the ground plane (or None).
    With contacts, ``extras`` also holds them and ``ground_plane`` (4,), fitted to the final
    motion's ankles, and after the optimization the feet in contact are turned flat on it
    (contacts.flatten_feet).
    For the default body (``fits_shape``) the body's proportions are fitted to the clip after
    HybridNet (core/shape.py), and the optimization and everything after it use that body;
    ``extras['template_phenotype']`` (JSON) says which body it is. The initial fit and HybridNet
    ran on the given body (quats_init, root_t_init stay as they found them).
    For an anny-topology template ``extras`` has ``landmarks3d_cam`` (T, 33, 3): mediapipe's
    landmarks on the captured body (core/landmarks.py), metres, camera frame.
    With mediapipe's 33 ``landmarks`` (T, 33, 3) [x, y undistorted px, visibility] and
    ``landmarks_world`` (T, 33, 3) m, label flips undone, and ``options.hands_feet``, the wrists
    and ankles are solved from the hand and foot landmarks (core/extremities.py) after the
    initial fit and again on the final motion; ``extras['hands_feet_evidence']`` (T, 4) says how
    much each saw.
    ``checkpoints`` (core/checkpoints.Checkpoints): each stage's result is saved under ``key``
    (a digest of these inputs and the options), and where it resumes, taken back instead of
    computed (fit, HybridNet, the body fit with the optimization's inputs, the optimization); once one stage is
    computed again, every later one is too."""
    progress = progress or no_progress
    timings: dict[str, float] = {}
    store = _StageStore(checkpoints, key)
    turn_ends = options.hands_feet and landmarks is not None
    saved, _ = store.load("fit")
    if saved is not None:
        result = FitResult(*(saved[k] for k in ("theta", "root_rotvec", "root_t", "cost", "fitted")))
    else:
        tick = time.perf_counter()
        landmark_keypoints = options.optimization.keypoint_model == "landmarks"
        result = fit_monocular(
            template.skeleton,
            camera.K,
            keypoints,
            confidence,
            options.fit,
            progress=stage_progress(progress, "fit", cancel),
            cancel=cancel,
            keypoint_offsets=keypoint_offsets(template) if landmark_keypoints else None,
            world=world,
        )
        timings["fit"] = time.perf_counter() - tick
    check_cancel(cancel)
    quats = quats_init = result.quats(template.skeleton)
    root_t = result.root_t
    quats_fit = quats  # HybridNet's input as it was trained: the fit's leaf joints at rest
    extras_ends = None
    if turn_ends and saved is not None:
        quats = quats_init = saved["quats_init"]
        extras_ends = saved["hands_feet_evidence"]
    elif turn_ends:
        quats, extras_ends = _solve_ends(
            template, camera.K, quats, root_t, landmarks, landmarks_world, solver_options(options)[1], timings
        )
        quats_init = quats
    if saved is None:
        store.save("fit", {**vars(result), "quats_init": quats_init, "hands_feet_evidence": extras_ends})
    extras = {"quats_init": quats_init, "root_t_init": result.root_t}
    if "hybrid" in options.stages:
        progress("hybrid", 0, 1)
        saved, _ = store.load("hybrid")
        if saved is not None:
            quats = saved["quats_hybrid"]
        else:
            tick = time.perf_counter()
            quats = run_hybridnet(
                quats_fit, confidence, options.hybridnet.weights, options.hybridnet.device, cancel, visibility,
                world=world, skeleton=template.skeleton,
            )  # fmt: skip
            timings["hybrid"] = time.perf_counter() - tick
            store.save("hybrid", {"quats_hybrid": quats})
        extras["quats_hybrid"] = quats
        if turn_ends:  # the hands and feet as solved on the fit; the final solve starts there
            quats = quats.copy()
            quats[:, END_JOINT_INDICES] = quats_init[:, END_JOINT_INDICES]
        progress("hybrid", 1, 1)
        check_cancel(cancel)
    shape = None
    saved, meta = store.load("shape")
    if saved is not None:  # the body fit's result, as the optimization took it
        inputs = RefineInputs.from_arrays(saved, meta)
        extras["template_phenotype"] = np.array(meta["extras_template_phenotype"])
        extras["template_foot_height"] = np.float64(template_foot_height(inputs.template))
        return _finish_from(store, inputs, options, progress, cancel, result, extras, timings, extras_ends)
    if fits_shape(template, options):
        progress("shape", 0, 1)
        tick = time.perf_counter()
        try:
            shape = fit_phenotype(
                quats, root_t, keypoints, confidence, camera.K, start=template.phenotype, world=world,
                keypoint_model=options.optimization.keypoint_model,
            )  # fmt: skip
        except ValueError:  # too few confident frames: the body stays as it was
            pass
        else:
            template, root_t = shape.template, shape.root_t
        timings["shape"] = time.perf_counter() - tick
        progress("shape", 1, 1)
        check_cancel(cancel)
    extras["template_phenotype"] = np.array(shape.to_json() if shape else unfitted_phenotype_json(template))
    extras["template_foot_height"] = np.float64(template_foot_height(template))  # for retargets of motion.npz
    inputs = RefineInputs(
        template, camera.K, camera.dist, (camera.width, camera.height), quats, root_t, keypoints, confidence,
        silhouettes, world, contacts, landmarks, landmarks_world,
    )  # fmt: skip
    arrays, meta = inputs.arrays()
    store.save("shape", arrays, meta | {"extras_template_phenotype": str(extras["template_phenotype"])})
    return _finish_from(store, inputs, options, progress, cancel, result, extras, timings, extras_ends, shape)


def _finish_from(store, inputs, options, progress, cancel, result, extras, timings, evidence, shape=None):
    """solve_stages' end: finish_stages on ``inputs`` (or its checkpoint), into a StageResult."""
    saved, meta = store.load("refine")
    if saved is not None:
        quats, root_t = saved.pop("quats"), saved.pop("root_t")
        refinement = None
        if meta.get("refined"):
            energies = {k: tuple(v) for k, v in meta["energies"].items()}
            refinement = RefineResult(quats, root_t, saved.pop("theta"), saved.pop("root_rotvec"), energies)
        finished = {k.removeprefix("extra_"): v for k, v in saved.items() if k.startswith("extra_")}
    else:
        quats, root_t, refinement, finished = finish_stages(
            inputs, options, progress, cancel, resolve_ends=bool({"hybrid", "refine"} & set(options.stages)),
            timings=timings, evidence=evidence,
        )  # fmt: skip
        arrays = {"quats": quats, "root_t": root_t} | {"extra_" + k: v for k, v in finished.items()}
        meta = {"refined": refinement is not None}
        if refinement is not None:
            arrays |= {"theta": refinement.theta, "root_rotvec": refinement.root_rotvec}
            meta["energies"] = {k: list(v) for k, v in refinement.energies.items()}
        store.save("refine", arrays, meta)
    extras.update(finished)
    check_cancel(cancel)
    return StageResult(quats, root_t, result, refinement, extras, timings, inputs.template, shape, inputs)


class _StageStore:
    """solve_stages' view of the checkpoints: ``load`` gives a stage's (arrays, JSON meta) until
    one stage had to be computed, then (None, None) (later stages depend on it)."""

    def __init__(self, checkpoints, key: str):
        self.checkpoints, self.key, self.fresh = checkpoints, key, checkpoints is None

    def load(self, stage: str) -> tuple[dict | None, dict | None]:
        saved = None if self.fresh else self.checkpoints.load(stage, self.key)
        if saved is None:
            self.fresh = True
            return None, None
        return saved

    def save(self, stage: str, arrays: dict, meta: dict | None = None) -> None:
        if self.checkpoints is not None:
            self.checkpoints.save(stage, self.key, arrays, meta)


#: the file in a capture folder with what the optimization started from (Refine Again)
REFINE_INPUTS = "detections.npz"
_REFINE_INPUTS_FORMAT = "challencap-refine-inputs/1"


@dataclass
class RefineInputs:
    """What capture's robust optimization starts from, saved in the capture folder so it can
    run again alone (``refine_again``): the body the motion is on; the camera (K (3, 3) px,
    dist, image_size (w, h)); the motion entering the optimization (quats (T, 15, 4) wxyz after
    HybridNet, with the hands and feet as solved on the fit; root_t (T, 3) m, on the fitted
    body); the detections: keypoints (T, 15, 2) undistorted px and confidence (T, 15), the
    silhouettes as detected (distorted image space) or None, mediapipe's world joints (T, 15, 3),
    the feet's contact probabilities (T, 4) whatever ``feet_on_ground`` said, and its 33
    landmarks (T, 33, 3) [undistorted px, visibility] and world landmarks (T, 33, 3) (None where
    the source had none)."""

    template: Template
    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    quats: np.ndarray
    root_t: np.ndarray
    keypoints: np.ndarray
    confidence: np.ndarray
    silhouettes: Silhouettes | None = None
    world: np.ndarray | None = None
    contacts: np.ndarray | None = None
    landmarks: np.ndarray | None = None
    landmarks_world: np.ndarray | None = None

    _ARRAYS = ("quats", "root_t", "keypoints", "confidence", "world", "contacts", "landmarks", "landmarks_world")

    def camera(self) -> Camera:
        return Camera(K=self.K, width=int(self.image_size[0]), height=int(self.image_size[1]), dist=self.dist)

    def arrays(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, JSON meta) of everything here (``from_arrays`` reads them back)."""
        t = self.template
        arrays = {k: getattr(self, k) for k in self._ARRAYS if getattr(self, k) is not None}
        arrays |= {"template_" + k: getattr(t, k) for k in ("vertices", "faces", "joints", "weights")}
        arrays |= {"K": self.K, "dist": self.dist, "image_size": np.array(self.image_size)}
        if self.silhouettes is not None:
            arrays |= self.silhouettes.arrays()
        return arrays, {"format": _REFINE_INPUTS_FORMAT, "template_name": t.name, "template_phenotype": t.phenotype}

    def save(self, path: str | Path) -> None:
        """One compressed .npz (atomic: a partial file never takes the name)."""
        arrays, meta = self.arrays()
        with atomic_write(Path(path)) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def from_arrays(cls, data: dict[str, np.ndarray], meta: dict) -> "RefineInputs":
        """The RefineInputs whose ``arrays()`` these are."""
        template = Template(
            data["template_vertices"], data["template_faces"], data["template_joints"], data["template_weights"],
            name=meta.get("template_name", "template"), phenotype=meta.get("template_phenotype") or {},
        )  # fmt: skip
        sil = Silhouettes.from_arrays(data)
        return cls(
            template, data["K"], data["dist"], tuple(int(v) for v in data["image_size"]),
            silhouettes=sil, **{k: data.get(k) for k in cls._ARRAYS},
        )  # fmt: skip

    @classmethod
    def load(cls, path: str | Path) -> "RefineInputs":
        """Read what ``save`` wrote; FileNotFoundError / ValueError saying what is wrong."""
        import zipfile
        import zlib

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(
                f"{path.parent}: no saved detections ({REFINE_INPUTS}); Refine Again needs a capture made "
                "with this version (capture it once more)"
            )
        try:
            with np.load(path, allow_pickle=False) as d:
                meta = json.loads(str(d["meta"]))
                if meta.get("format") != _REFINE_INPUTS_FORMAT:
                    raise ValueError(f"{path}: not ChallenCap's saved detections")
                data = {k: d[k] for k in d.files}
        except (OSError, KeyError, EOFError, ValueError, NotImplementedError, zipfile.BadZipFile, zlib.error) as exc:
            raise ValueError(f"{path}: not readable saved detections ({exc})") from None
        return cls.from_arrays(data, meta)


def finish_stages(
    inputs: "RefineInputs",
    options: CaptureOptions,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
    resolve_ends: bool = True,
    timings: dict[str, float] | None = None,
    evidence: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, RefineResult | None, dict[str, np.ndarray]]:
    """Capture's stages from the robust optimization on, from ``inputs`` (what HybridNet and
    the body fit left): the optimization (where ``options.stages`` has 'refine'), the wrists and
    ankles on the final limbs (``resolve_ends``; with mediapipe's landmarks and
    ``options.hands_feet``), mediapipe's landmarks on the body, the ground plane and flat feet
    (with contacts and ``options.feet_on_ground``). Returns (quats, root_t, the optimization's
    result or None, extras: refine_energies, hands_feet_evidence, landmarks3d_cam, contacts,
    ground_plane, as far as they apply). ``timings`` is filled in; ``evidence``: the hands'
    and feet's from the fit, kept where they are not solved again. capture and refine_again
    share it."""
    progress = progress or no_progress
    timings = {} if timings is None else timings
    template, quats, root_t = inputs.template, inputs.quats, inputs.root_t
    camera = inputs.camera()
    keypoints, confidence, world = inputs.keypoints, inputs.confidence, inputs.world
    silhouettes, landmarks, landmarks_world = inputs.silhouettes, inputs.landmarks, inputs.landmarks_world
    contacts = inputs.contacts if options.feet_on_ground else None
    refine_options, ends_options = solver_options(options)  # --smoothness applied
    extras: dict[str, np.ndarray] = {}
    refinement = None
    if "refine" in options.stages:
        if not options.silhouettes:
            silhouettes = None

        tick = time.perf_counter()
        ground = None
        if contacts is not None:  # E_C's plane, from the motion so far
            ground = ground_plane(template, quats, root_t, contacts)
        refinement = refine_motion(
            template.skeleton,
            camera.K,
            quats,
            root_t,
            keypoints,
            confidence,
            silhouettes,
            template,
            refine_options,
            progress=stage_progress(progress, "refine", cancel),
            world=world,
            contacts=contacts,
            ground=ground,
            silhouette_distortion=camera.dist if camera.has_distortion else None,  # into the keypoints' px
        )
        timings["refine"] = time.perf_counter() - tick
        quats, root_t = refinement.quats, refinement.root_t
        extras["refine_energies"] = np.array(
            [[*refinement.energies.get(k, (0.0, 0.0))] for k in ("3d", "2d", "temporal", "silhouette")]
        )
    if options.hands_feet and landmarks is not None:
        if resolve_ends:  # again on the final limbs (core/extremities.py's docstring)
            quats, evidence = _solve_ends(
                template, camera.K, quats, root_t, landmarks, landmarks_world, ends_options, timings
            )
        if evidence is not None:
            extras["hands_feet_evidence"] = evidence
        check_cancel(cancel)
    regressor = regressor_for(template)
    if regressor is not None:  # the detector's 33 landmarks on the captured body
        extras["landmarks3d_cam"] = posed_landmarks(template, quats, root_t, regressor)
    if contacts is not None:
        extras["contacts"] = np.asarray(contacts, float)
        extras["ground_plane"] = ground_plane(template, quats, root_t, contacts)
        if refinement is not None:  # the optimization's finish; earlier stages stay as they came
            quats = flatten_feet(template.skeleton, quats, root_t, contacts, extras["ground_plane"])
    check_cancel(cancel)
    return quats, root_t, refinement, extras


def _solve_ends(template, K, quats, root_t, landmarks, landmarks_world, ends_options, timings):
    """solve_end_joints on ``template``'s landmark offsets, its time added to timings['hands_feet']."""
    tick = time.perf_counter()
    quats, evidence = solve_end_joints(
        template.skeleton, quats, root_t, K, landmarks, landmarks_world, end_point_offsets(template), ends_options
    )
    timings["hands_feet"] = timings.get("hands_feet", 0.0) + time.perf_counter() - tick
    return quats, evidence


def _undistorted_landmarks(camera: Camera, landmarks: np.ndarray) -> np.ndarray:
    """mediapipe's landmarks (T, 33, 3) [x px, y px, visibility] with the pixels undistorted
    (the same array without distortion: no stage writes into it, and an hour's copy is 86 MB)."""
    if not camera.has_distortion:
        return np.asarray(landmarks, dtype=np.float64)
    out = np.array(landmarks, dtype=np.float64, copy=True)
    out[..., :2] = camera.undistort_pixels(out[..., :2])
    return out


def fits_shape(template: Template, options: CaptureOptions) -> bool:
    """Whether capture fits the body's proportions to the clip (core/shape.py): for the default
    anny body, unless ``body.keep_shape``; rigs, scans and saved templates keep their shape."""
    return (
        options.template == "anny"
        and not options.body.keep_shape
        and template.name == "anny"
        and set(template.phenotype) == set(PHENOTYPES)
    )


def ground_plane(template: Template, quats: np.ndarray, root_t: np.ndarray, contacts: np.ndarray) -> np.ndarray:
    """The ground plane (4,) [n, d] (camera frame; n·X + d = height, m) under a motion (quats
    (T, 15, 4) wxyz, root_t (T, 3) m): through its ankles where the heels are in contact
    (contacts (T, 4)), lowered by the template's ankle heights (core.contacts.ground_from_ankles)."""
    joints = in_frame_chunks(template.skeleton.joints_from_quats, np.asarray(quats, float), np.asarray(root_t, float))
    ankles = joints[:, [JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]]]
    return ground_from_ankles(ankles, np.asarray(contacts)[:, HEELS], ankle_heights(template), body_up(joints))


def take_contacts(
    template: Template,
    quats: np.ndarray,
    root_t: np.ndarray,
    landmarks: np.ndarray | None,
    landmarks_world: np.ndarray | None,
    keypoints: np.ndarray,
    fps: float,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """E_C's inputs as capture makes them, for takes that skip capture (benchmarks, tuning):
    the contact probabilities (T, 4) from mediapipe's landmarks (T, 33, 3) and world landmarks
    (T, 33, 3) (label flips undone) with the keypoints (T, 15, 2) px, and the ground plane (4,)
    under the motion so far (quats (T, 15, 4), root_t (T, 3)); (None, None) without landmarks."""
    if landmarks is None or landmarks_world is None:
        return None, None
    contacts = contact_probabilities(landmarks, landmarks_world, torso_lengths_px(keypoints), fps)
    return contacts, ground_plane(template, quats, root_t, contacts)


def motion_foot_heights(result: CaptureResult) -> tuple[np.ndarray, np.ndarray]:
    """The captured heel and toe points' heights (T, 4) m over the capture's ground plane, and
    their contact probabilities (T, 4)."""
    from ..detect.contacts import foot_offsets, motion_foot_positions

    m = result.motion
    points = motion_foot_positions(result.template.skeleton, m.quats, m.root_t, foot_offsets(result.template))
    plane = np.asarray(m.extras["ground_plane"], float)
    return points @ plane[:3] + plane[3], np.asarray(m.extras["contacts"], float)


def find_subject(
    video: Path, frames: range, info: VideoInfo, spec: str, keypoints_dir: str | None = None, tiles: bool | None = None
) -> tuple[list, int]:
    """The people of the clip's first second (core/people.py; from mediapipe, or from an OpenPose
    folder's files) and the index of the one ``--person`` ``spec`` picks (-1 where nobody is in
    the first second and ``spec`` is 'largest': whoever comes is followed). ``tiles``: also look
    for small people in tiles of the first frame (default: unless ``spec`` is 'largest', which
    a person too small for the detector's whole-frame view would not be; the panel's Find People
    always looks, so its numbers are the ones N counts)."""
    from ..detect.people import choose_person, match_people, people_in_frame, scan_frame_indices

    scan = scan_frame_indices(len(frames), info.fps / frames.step)
    if keypoints_dir:
        per_frame = openpose_people(keypoints_dir, frames, scan)
    else:
        wanted = {frames[i]: i for i in scan}
        per_frame = []
        with MediaPipeDetector(segmentation=False) as detector:
            gap = max(1, (scan[1] - scan[0]) if len(scan) > 1 else 1) * frames.step  # only the scanned frames
            for number, image in iter_frames(video, range(frames[scan[0]], frames[scan[-1]] + 1, gap)):
                if number in wanted:
                    first = not per_frame and (tiles if tiles is not None else spec.strip().lower() != "largest")
                    per_frame.append((wanted[number], people_in_frame(detector.detect_still, image, tiles=first)))
    people = match_people(per_frame)
    if not people:
        if spec.strip().lower() == "largest":  # nobody yet: whoever comes, as mediapipe finds them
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
        if options.hybridnet.weights is not None and not Path(options.hybridnet.weights).is_file():
            raise FileNotFoundError(f"HybridNet weights {options.hybridnet.weights}: no such file")
    if options.keypoints_dir is not None and not Path(options.keypoints_dir).is_dir():
        raise FileNotFoundError(f"keypoint folder {options.keypoints_dir}: no such folder")
    if options.hands and options.keypoints_dir is not None:
        raise ValueError(
            "--hands runs mediapipe's hand landmarker in the detection pass; an OpenPose --keypoints folder skips it"
        )


def default_body(options: CaptureOptions):
    """A ``spec -> Template`` resolver that knows only the default body ('anny', shaped by
    ``options.body``); the front ends pass templates.template_resolver for files and scans."""

    def resolve(spec: str) -> Template:
        if spec != "anny":
            raise ValueError(f"template {spec!r}: this caller resolves only 'anny' (pass a template resolver)")
        return anny_template(**options.body.phenotype())

    return resolve


def capture(
    video: str | Path,
    options: CaptureOptions | None = None,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
    calibrated_camera: Camera | None = None,
    template: Template | None = None,
    resolve_template=None,
    checkpoints=None,
    detect_runner=None,
) -> CaptureResult:
    """Capture a motion from a monocular video: keypoints (mediapipe, or an OpenPose folder) and
    silhouettes, the initial fit, HybridNet, the robust optimization (``options.stages``).
    ``template`` a ready Template, else ``resolve_template(options.template)`` (default: the
    anny body only; see templates.py). Returns the Motion in the camera frame with everything
    that made it; its extras hold the provenance (resolved options, version, weights hash).
    ``checkpoints`` (core/checkpoints.Checkpoints): each stage's result is saved there as it
    finishes, and with ``checkpoints.resume`` the stages saved for the same video, frames and
    options are taken back instead of computed (``capture --resume``). ``detect_runner``: where
    a long clip's detection chunks run (core.detection.detect_video; default: processes here)."""
    options = options or CaptureOptions()
    progress = progress or no_progress
    video = Path(video)
    info = probe(video)
    frames = parse_frame_range(options.frames, info.frame_count)
    camera = resolve_camera(info, options, calibrated_camera)
    preflight(options)
    check_cancel(cancel)
    timings: dict[str, float] = {}
    tick = time.perf_counter()
    template = template or (resolve_template or default_body(options))(options.template)
    timings["template"] = time.perf_counter() - tick
    check_cancel(cancel)
    want_masks = options.silhouettes and "refine" in options.stages
    calibrated = options.confidence == "calibrated" and not options.keypoints_dir
    silhouettes, world, detected_masks, landmarks, landmarks_world = None, None, None, None, None
    found = None
    tick = time.perf_counter()
    progress("people", 0, 1)
    people, chosen = find_subject(video, frames, info, options.person, options.keypoints_dir)
    progress("people", 1, 1)
    timings["people"] = time.perf_counter() - tick
    check_cancel(cancel)
    # one person: mediapipe's own whole-frame tracking; several: follow the chosen one's crop
    subject_box = people[chosen].box if people and (len(people) > 1 or options.person != "largest") else None
    inputs_key = _inputs_key(video, frames, template)  # the checkpoints' common part (the body hashed once)
    if options.keypoints_dir:
        tick = time.perf_counter()
        kp_raw, conf = load_openpose(options.keypoints_dir, frames, subject_box)
        timings["keypoints"] = time.perf_counter() - tick
    else:
        found = detect_video(
            video, frames, progress, cancel, segmentation=want_masks or calibrated, hands=options.hands,
            subject_box=subject_box, workers=options.detect_workers, checkpoints=checkpoints,
            key=digest(inputs_key, want_masks or calibrated, options.hands, subject_box, options.detect_max_side),
            runner=detect_runner, input_max_side=options.detect_max_side,
        )  # fmt: skip
        kp_raw, conf, detected_masks, world = found.keypoints, found.confidence, found.silhouettes, found.world
        landmarks, landmarks_world = found.landmarks, found.landmarks_world
        silhouettes = detected_masks if want_masks else None
        timings.update(found.timings)
        frames = frames[: len(kp_raw)]
    check_cancel(cancel)
    if not (conf > 0).any():
        raise ValueError(f"{video}: no person was detected in frames {frames.start}:{frames.stop}")
    hidden = ~(conf > 0).any(axis=1)  # the subject not seen: interpolated by the fit
    warnings = []
    spread = frame_rate_spread(found.times) if found is not None else None
    if spread is not None:
        warnings.append(
            f"{video.name} has a variable frame rate (frames {1000 * spread[0]:.0f}-{1000 * spread[1]:.0f} ms apart): "
            f"the motion is timed at a constant {info.fps / frames.step:g} fps, so its timing drifts; re-encode the "
            "video at a constant rate (e.g. ffmpeg -i IN -fps_mode cfr OUT.mp4) for true timing"
        )
    tick = time.perf_counter()
    scored = score_detections(
        kp_raw,
        conf,
        world,
        detected_masks,
        options.fix_label_flips,
        "calibrated" if calibrated else "visibility",
        landmarks=landmarks,
        landmarks_world=landmarks_world,
        fps=info.fps / frames.step,
    )
    landmarks, landmarks_world = scored.landmarks, scored.landmarks_world
    kp_raw, conf, visibility, world, flips = (
        scored.keypoints, scored.confidence, scored.visibility, scored.world, scored.flips
    )  # fmt: skip
    # the scored arrays are copies: keep of the detections only what is used below, so a long
    # take does not hold its keypoints and landmarks twice (~250 MB an hour at 30 fps)
    frame_times = found.times if found is not None else None
    hands_found = None if found is None or found.hands_world is None else (found.hands_world, found.hands_pixels)
    found = None
    if calibrated:
        timings["confidence"] = time.perf_counter() - tick
    # on the scored confidence: where the subject is hidden behind someone, mediapipe's
    # visibility stays high on the wrong body, the calibrated confidence does not
    switches = identity_switches(kp_raw, conf)
    if len(switches):
        shown = ", ".join(str(frames[i]) for i in switches[:10]) + (" ..." if len(switches) > 10 else "")
        warnings.append(
            f"the tracked person may have changed at frame{'s' if len(switches) > 1 else ''} {shown} "
            "(a jump of their torso); check the overlay, or pick them with --person"
        )
    if want_masks and silhouettes is None:
        tick = time.perf_counter()
        silhouettes = masks_from_background(
            video, frames, progress=lambda d, n: progress("silhouettes", d, n), cancel=cancel
        )
        timings["silhouettes"] = time.perf_counter() - tick
    solved = solve_stages(
        template,
        camera,
        camera.undistort_pixels(kp_raw),
        conf,
        silhouettes,
        options,
        progress,
        cancel,
        visibility,
        world,
        scored.contacts,  # kept for Refine Again even with --no-feet-on-ground, which finish_stages applies
        None if landmarks is None else _undistorted_landmarks(camera, landmarks),
        landmarks_world,
        checkpoints,
        digest(inputs_key, kp_raw, conf, camera.K, camera.dist, _solve_options_key(options)),
    )
    timings.update(solved.timings)
    quats, root_t, template = solved.quats, solved.root_t, solved.template
    fingers = {}
    if hands_found is not None:  # --hands: the sides follow the flip fix
        hands_world, hands_pixels = (np.where(flips[:, None, None, None], a[:, ::-1], a) for a in hands_found)
        fingers = {
            "hands_world": hands_world,
            "hands2d": hands_pixels,
            "finger_curls": finalize_curls(finger_curls(hands_world), info.fps / frames.step),
        }
    result, refinement = solved.fit, solved.refinement
    extras = dict(solved.extras)
    record = provenance(options, video, demo=calibrated_camera is not None)
    motion = Motion(
        quats=quats,
        root_t=root_t,
        conf=conf,
        fps=info.fps / frames.step,
        rest_joints=template.joints,
        K=camera.K,
        keypoints2d=kp_raw,
        keypoints_conf=conf,
        frame_indices=np.array(frames),
        image_size=(info.width, info.height),
        dist=camera.dist,
        extras={
            "fitted": result.fitted,
            "fit_cost": result.cost,
            "label_flips": flips,
            "keypoints_visibility": visibility,
            **(
                {}
                if landmarks is None
                else {
                    "landmarks2d": landmarks[..., :2],
                    "landmarks_visibility": landmarks[..., 2],
                    "landmarks_world": landmarks_world,
                }
            ),
            "people_boxes": np.array([p.box for p in people]).reshape(-1, 4),
            "people_first_frames": np.array([frames[p.first_frame] for p in people], dtype=int),
            "person_index": np.array(chosen),
            "subject_hidden": hidden,
            "identity_switches": np.array([frames[i] for i in switches], dtype=int),
            "source_video": np.array(str(video.resolve())),
            **({"frame_times": frame_times} if frame_times is not None else {}),
            "stages": np.array(",".join(options.stages)),
            "options": np.array(json.dumps(record)),
            **fingers,
            **extras,
        },
    )
    return CaptureResult(
        motion, template, camera, info, frames, result, timings, silhouettes, refinement, world, record,
        solved.inputs, warnings,
    )  # fmt: skip


def _inputs_key(video: Path, frames: range, template: Template) -> str:
    """The checkpoints' digest of what every stage depends on: the video file, the frames, the
    package version and the body the capture starts from."""
    from ..._version import __version__
    from ..util.digest import video_fingerprint

    body = digest(template.vertices, template.joints, template.name, template.phenotype)
    return digest(video_fingerprint(video), [frames.start, frames.stop, frames.step], __version__, body)


def _solve_options_key(options: CaptureOptions) -> dict:
    """The options the solving stages' checkpoints depend on: all but the outputs' and the
    detection's processes, with the HybridNet weights' hash."""
    record = provenance(options)
    record["options"] = {k: v for k, v in record["options"].items() if k not in ("export", "detect_workers")}
    return {k: record[k] for k in ("options", "hybridnet_weights", "hybridnet_weights_sha256")}


#: the options Refine Again may change: the optimization's and the wrist/ankle solve's weights,
#: the smoothness, which terms run, and the outputs; anything else needs a new detection pass,
#: fit or HybridNet (a new capture)
REFINE_AGAIN_GROUPS = ("optimization", "extremities", "export")
REFINE_AGAIN_KEYS = ("smoothness", "silhouettes", "feet_on_ground", "hands_feet")


def refine_again(
    folder: str | Path,
    overrides: dict | None = None,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
) -> CaptureResult:
    """Run a capture's robust optimization again, alone, from what its folder saved (motion.npz
    and detections.npz: no detection, no fit, no HybridNet), with ``overrides`` (option keys as
    CaptureOptions.from_dict takes them) over the capture's own options. Only the optimization's
    weights, the smoothness, silhouettes / feet on ground / hands and feet and the outputs may
    change (REFINE_AGAIN_*); ValueError names any other. Returns the new CaptureResult (its
    motion keeps every earlier stage's keys, with the new options recorded); write it with
    write_outputs."""
    from dataclasses import replace as dc_replace

    from ..util import schema

    folder = Path(folder)
    inputs = RefineInputs.load(folder / REFINE_INPUTS)
    motion = Motion.load(folder / "motion.npz")
    record = json.loads(str(motion.extras["options"]))
    base = CaptureOptions.from_dict(record["options"])
    options = CaptureOptions.from_dict(dict(overrides or {}), base)
    allowed = set(REFINE_AGAIN_KEYS) | {leaf.key for leaf in option_leaves_of(REFINE_AGAIN_GROUPS)}
    before, after = schema.flatten(base), schema.flatten(options)
    before["stages"], after["stages"] = (tuple(x for x in d["stages"] if x != "refine") for d in (before, after))
    changed = sorted(k for k in after if k not in allowed and not _same_option(after[k], before[k]))
    if changed:
        raise ValueError(
            f"Refine Again reruns only the robust optimization; {', '.join(changed)} "
            "needs a new capture (detection, fit or HybridNet)"
        )
    options.stages = parse_stages(tuple(sorted(set(options.stages) | {"refine"}, key=STAGES.index)))
    video = Path(str(motion.extras.get("source_video", "")))
    if not video.is_file():
        raise FileNotFoundError(f"the capture's video {video} is gone: Refine Again redraws its overlay from it")
    info = probe(video)
    idx = np.asarray(motion.frame_indices)
    step = int(idx[1] - idx[0]) if len(idx) > 1 else 1
    frames = range(int(idx[0]), int(idx[-1]) + 1, step)
    timings: dict[str, float] = {}
    quats, root_t, refinement, finished = finish_stages(
        inputs, options, progress, cancel, resolve_ends=True, timings=timings,
        evidence=motion.extras.get("hands_feet_evidence"),
    )  # fmt: skip
    extras = {
        k: v
        for k, v in motion.extras.items()
        if k not in ("refine_energies", "hands_feet_evidence", "landmarks3d_cam", "contacts", "ground_plane")
    }
    new_record = provenance(options, record.get("video"), demo=bool(record.get("demo")))
    extras |= finished | {"options": np.array(json.dumps(new_record)), "stages": np.array(",".join(options.stages))}
    new_motion = dc_replace(motion, quats=quats, root_t=root_t, extras=extras)
    camera = inputs.camera()
    fit = FitResult(*motion.skeleton.quats_to_angles(motion.extras["quats_init"]), motion.extras["root_t_init"],
                    np.asarray(motion.extras.get("fit_cost", np.zeros(len(motion)))),
                    np.asarray(motion.extras.get("fitted", np.ones(len(motion), bool))))  # fmt: skip
    return CaptureResult(
        new_motion, inputs.template, camera, info, frames, fit, timings, inputs.silhouettes, refinement,
        inputs.world, new_record, inputs,
    )  # fmt: skip


def _same_option(a, b) -> bool:
    """Equal option values, floats to single precision (the panel stores float32)."""
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= 1e-6 * max(1.0, abs(a), abs(b))
    return a == b


def option_leaves_of(groups: tuple[str, ...]) -> list:
    """The schema's option leaves of these top-level groups."""
    from .options import option_leaves

    return [leaf for leaf in option_leaves() if leaf.group in groups]


def write_outputs(
    result: CaptureResult,
    out_dir: str | Path,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
    sheet_frames: int = 12,
    overlay_max_side: int = 1280,
) -> dict[str, Path]:
    """Write motion.npz, overlay.mp4 (fitted skeleton over the video, longer side at most
    ``overlay_max_side`` px), contact_sheet.png and, where the capture has foot contacts,
    foot_contacts.png (overlay.foot_contact_plot) into ``out_dir``. Each file appears only when
    complete; a cancel leaves earlier files of a previous run untouched."""
    import cv2

    from ..render.overlay import VideoWriter, contact_sheet, draw_skeleton, foot_contact_plot
    from ..util.images import fit_within

    progress = progress or no_progress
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
            check_cancel(cancel)
            drawn = draw_skeleton(
                frame, joints_px[t], motion.keypoints2d[t], motion.keypoints_conf[t], label=f"frame {index}"
            )
            small = fit_within(drawn, overlay_max_side)
            if writer is None:
                writer = VideoWriter(out / "overlay.mp4", motion.fps, (small.shape[1], small.shape[0]))
            writer.write(small)
            if t in sheet_at:
                tiles.append(small)
            progress("overlay", t + 1, T)
        if writer is None:
            raise ValueError("no frames to draw")
        if "contacts" in motion.extras and "ground_plane" in motion.extras:
            with atomic_write(out / "foot_contacts.png") as plot_tmp:
                cv2.imwrite(str(plot_tmp), foot_contact_plot(*motion_foot_heights(result), motion.fps))
        # the motion last, so a complete motion.npz means a complete run
        with atomic_write(out / "contact_sheet.png") as sheet_tmp:
            cv2.imwrite(str(sheet_tmp), contact_sheet(tiles))
            writer.close(keep=True)
            writer = None
        if result.refine_inputs is not None:  # for Refine Again
            result.refine_inputs.save(out / REFINE_INPUTS)
        motion.save(out / "motion.npz")
    finally:
        if writer is not None:
            writer.close(keep=False)
    written = {"motion": out / "motion.npz", "overlay": out / "overlay.mp4", "contact_sheet": out / "contact_sheet.png"}
    if result.refine_inputs is not None:
        written["detections"] = out / REFINE_INPUTS
    if (out / "foot_contacts.png").exists() and "contacts" in motion.extras:
        written["foot_contacts"] = out / "foot_contacts.png"
    return written
