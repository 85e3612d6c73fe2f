"""The capture's solving stages on scored detections: initial fit -> HybridNet -> body fit ->
robust optimization -> hands and feet, ground and flat feet, each checkpointed for resume."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..detect.contacts import (
    HEELS,
    ankle_heights,
    body_up,
    contact_probabilities,
    flatten_feet,
    ground_from_ankles,
    torso_lengths_px,
)
from ..detect.silhouette import Silhouettes
from ..fit.monocular import fit_monocular
from ..fit.options import FitResult
from ..fit.shape import ShapeFit, fit_phenotype, unfitted_phenotype_json
from ..io.detections import RefineInputs
from ..model.blender_space import template_foot_height
from ..model.body import PHENOTYPES, Template
from ..model.camera import Camera
from ..model.landmarks import keypoint_offsets, posed_landmarks, regressor_for
from ..model.skeleton import JOINT_INDEX, Skeleton
from ..optimize.extremities import END_JOINT_INDICES, end_point_offsets, solve_end_joints
from ..optimize.refine import RefineResult, refine_motion
from ..util.frames import in_frame_chunks
from ..util.progress import CancelFn, ProgressFn, check_cancel, no_progress, stage_progress
from .options import CaptureOptions, solver_options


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
