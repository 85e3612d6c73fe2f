"""The capture's solving stages on scored detections: initial fit -> HybridNet -> body fit ->
robust optimization -> hands and feet, ground and flat feet, each checkpointed for resume."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..detect.contacts import HEELS, contact_probabilities, torso_lengths_px
from ..detect.observations import Observations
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
from ..optimize.gravity import Cue
from ..optimize.ground import (
    ankle_heights,
    body_up,
    fit_ground_plane,
    flatten_feet,
    foot_offsets,
    ground_from_ankles,
    lift_onto_levels,
)
from ..optimize.refine import RefineResult, refine_motion
from ..optimize.world import World, estimate_world, world_terms
from ..util.frames import in_frame_chunks
from ..util.progress import CancelFn, ProgressFn, check_cancel, no_progress, stage_progress, timed
from .options import CaptureOptions, HybridNetOptions, solver_options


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
    observations: Observations,
    options: HybridNetOptions | None = None,
    skeleton: Skeleton | None = None,
    cancel: CancelFn | None = None,
) -> np.ndarray:
    """HybridNet's corrected motion map (T, 15, 4) wxyz for an initial fit's (T, 15, 4) and the
    observations' keypoint confidences (T, 15); ``options.weights`` a .pt file, None for the
    shipped model; ``options.device`` 'cpu' or 'cuda' (a clear error where torch sees no GPU);
    ``cancel`` checked between passes. The network's C input is the kind of confidence it was
    trained on: weights trained on raw visibility (error-model takes, or rendered takes with
    ``confidence = 'visibility'``) get the detector's visibility where it is observed. Weights
    trained with the world map get BlazePose's world joints posed on ``skeleton``
    (hybridnet.world_map), where both are given."""
    from ..hybridnet.network import SHIPPED_WEIGHTS, correct_motion, load_generator, trained_confidence, world_map

    options = options or HybridNetOptions()
    check_device(options.device)
    model, meta = load_generator(options.weights or SHIPPED_WEIGHTS)
    conf, world = observations.confidence, observations.world
    if observations.visibility is not None and trained_confidence(meta) == "visibility":
        conf = observations.visibility
    maps = world_map(skeleton, world) if model.world_input and world is not None and skeleton is not None else None
    return correct_motion(quats_init, conf, model.to(options.device), cancel=cancel, world=maps)


@dataclass
class StageResult:
    """The motion after the chosen stages: quats (T, 15, 4) wxyz and root_t (T, 3) m in the
    camera frame; the initial fit; the refinement (None if not run); per-stage motions in
    ``extras`` (quats_init, root_t_init, quats_hybrid, refine_energies, template_phenotype);
    seconds per stage; the template the motion is on (the body fitted by core/fit/shape.py where
    ``fits_shape``, else the one given) and that fit (or None)."""

    quats: np.ndarray
    root_t: np.ndarray
    fit: FitResult
    refinement: RefineResult | None
    extras: dict[str, np.ndarray]
    timings: dict[str, float]
    template: Template  # the body the motion is on: the fitted one where core.fit.shape ran
    shape: ShapeFit | None = None
    inputs: RefineInputs | None = None  # what the optimization started from (Refine Again)


@dataclass
class _Run:
    """What every solving stage of one capture shares: the options, the progress and cancel
    callbacks, the checkpoints and the seconds per stage."""

    options: CaptureOptions
    progress: ProgressFn
    cancel: CancelFn | None
    store: _StageStore
    timings: dict[str, float]

    def check(self) -> None:
        check_cancel(self.cancel)


def solve_stages(
    template: Template,
    camera: Camera,
    observations: Observations,
    options: CaptureOptions,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
    checkpoints=None,
    key: str = "",
) -> StageResult:
    """The capture's solving stages on ``observations`` (detect/observations.py; keypoints and
    landmarks in undistorted pixels, silhouettes as detected or None): the initial fit, the
    wrists and ankles from the hand and foot landmarks (with ``options.hands_feet``,
    core/optimize/extremities.py), HybridNet, the body's proportions fitted to the clip for the default
    body (``fits_shape``; core/fit/shape.py; the optimization and everything after it use that body,
    and ``extras['template_phenotype']`` (JSON) says which), then finish_stages.
    The initial fit and HybridNet run on the given body (quats_init, root_t_init stay as they
    found them). With contacts, ``extras`` also holds them and ``ground_plane`` (4,).
    ``checkpoints`` (core/checkpoints.Checkpoints): each stage's result is saved under ``key``
    (a digest of these inputs and the options), and where it resumes, taken back instead of
    computed (fit, HybridNet, the body fit with the optimization's inputs, the optimization);
    once one stage is computed again, every later one is too."""
    run = _Run(options, progress or no_progress, cancel, _StageStore(checkpoints, key), {})
    turn_ends = options.hands_feet and observations.landmarks is not None
    result, quats_init, evidence = _initial_fit(run, template, camera, observations, turn_ends)
    extras = {"quats_init": quats_init, "root_t_init": result.root_t}
    if result.twins is not None:
        extras["depth_twins"] = result.twins
    quats = quats_init
    if "hybrid" in options.stages:
        quats = extras["quats_hybrid"] = _hybrid(run, template, observations, result.quats(template.skeleton))
        if turn_ends:  # the hands and feet as solved on the fit; the final solve starts there
            quats = quats.copy()
            quats[:, END_JOINT_INDICES] = quats_init[:, END_JOINT_INDICES]
        run.check()
    saved, meta = run.store.load("shape")
    if saved is not None:  # the body fit's result, as the optimization took it
        inputs = RefineInputs.from_arrays(saved, meta)
        extras["template_phenotype"] = np.array(meta["extras_template_phenotype"])
        extras["template_foot_height"] = np.float64(template_foot_height(inputs.template))
        return _finish_from(run, inputs, result, extras, evidence)
    template, root_t, shape = _body_fit(run, template, camera, observations, quats, result.root_t)
    extras["template_phenotype"] = np.array(shape.to_json() if shape else unfitted_phenotype_json(template))
    extras["template_foot_height"] = np.float64(template_foot_height(template))  # for retargets of motion.npz
    inputs = RefineInputs(template, camera, quats, root_t, replace(observations, visibility=None))
    arrays, meta = inputs.arrays()
    run.store.save("shape", arrays, meta | {"extras_template_phenotype": str(extras["template_phenotype"])})
    return _finish_from(run, inputs, result, extras, evidence, shape)


def _initial_fit(
    run: _Run, template: Template, camera: Camera, seen: Observations, turn_ends: bool
) -> tuple[FitResult, np.ndarray, np.ndarray | None]:
    """The initial fit (or its checkpoint), with the wrists and ankles solved on it where
    ``turn_ends``: (the fit, its motion (T, 15, 4), the hands' and feet's evidence or None)."""
    options = run.options
    saved, _ = run.store.load("fit")
    if saved is not None:
        result = FitResult(*(saved[k] for k in ("theta", "root_rotvec", "root_t", "cost", "fitted")))
        result.twins = saved.get("twins")
    else:
        with timed(run.timings, "fit"):
            landmark_keypoints = options.optimization.keypoint_model == "landmarks"
            result = fit_monocular(
                template.skeleton, camera.K, seen, options.fit, stage_progress(run.progress, "fit", run.cancel),
                cancel=run.cancel, keypoint_offsets=keypoint_offsets(template) if landmark_keypoints else None,
            )  # fmt: skip
    run.check()
    quats_init, evidence = result.quats(template.skeleton), None
    if turn_ends and saved is not None:
        quats_init, evidence = saved["quats_init"], saved["hands_feet_evidence"]
    elif turn_ends:
        quats_init, evidence = _solve_ends(template, camera.K, quats_init, result.root_t, seen, run)
    if saved is None:
        run.store.save("fit", {**vars(result), "quats_init": quats_init, "hands_feet_evidence": evidence})
    return result, quats_init, evidence


def _hybrid(run: _Run, template: Template, seen: Observations, quats_fit: np.ndarray) -> np.ndarray:
    """HybridNet on the fit's motion as it was trained (its leaf joints at rest), or its checkpoint."""
    run.progress("hybrid", 0, 1)
    saved, _ = run.store.load("hybrid")
    if saved is not None:
        quats = saved["quats_hybrid"]
    else:
        with timed(run.timings, "hybrid"):
            quats = run_hybridnet(quats_fit, seen, run.options.hybridnet, template.skeleton, run.cancel)
        run.store.save("hybrid", {"quats_hybrid": quats})
    run.progress("hybrid", 1, 1)
    return quats


def _body_fit(
    run: _Run, template: Template, camera: Camera, seen: Observations, quats: np.ndarray, root_t: np.ndarray
) -> tuple[Template, np.ndarray, ShapeFit | None]:
    """The default body's proportions fitted to the clip where ``fits_shape``: (the body, the
    root translation on it, the fit or None); other bodies, and clips with too few confident
    frames, keep the body as it was."""
    if not fits_shape(template, run.options):
        return template, root_t, None
    run.progress("shape", 0, 1)
    shape = None
    with timed(run.timings, "shape"):
        try:
            shape = fit_phenotype(
                quats, root_t, seen, camera.K, start=template.phenotype,
                keypoint_model=run.options.optimization.keypoint_model,
            )  # fmt: skip
        except ValueError:  # too few confident frames: the body stays as it was
            pass
        else:
            template, root_t = shape.template, shape.root_t
    run.progress("shape", 1, 1)
    run.check()
    return template, root_t, shape


def _finish_from(run: _Run, inputs: RefineInputs, result: FitResult, extras, evidence, shape=None) -> StageResult:
    """solve_stages' end: finish_stages on ``inputs`` (or its checkpoint), into a StageResult."""
    saved, meta = run.store.load("refine")
    if saved is not None:
        quats, root_t = saved.pop("quats"), saved.pop("root_t")
        refinement = None
        if meta.get("refined"):
            energies = {k: tuple(v) for k, v in meta["energies"].items()}
            refinement = RefineResult(quats, root_t, saved.pop("theta"), saved.pop("root_rotvec"), energies)
        finished = {k.removeprefix("extra_"): v for k, v in saved.items() if k.startswith("extra_")}
    else:
        quats, root_t, refinement, finished = finish_stages(
            inputs, run.options, run.progress, run.cancel,
            resolve_ends=bool({"hybrid", "refine"} & set(run.options.stages)), timings=run.timings, evidence=evidence,
        )  # fmt: skip
        arrays = {"quats": quats, "root_t": root_t} | {"extra_" + k: v for k, v in finished.items()}
        meta = {"refined": refinement is not None}
        if refinement is not None:
            arrays |= {"theta": refinement.theta, "root_rotvec": refinement.root_rotvec}
            meta["energies"] = {k: list(v) for k, v in refinement.energies.items()}
        run.store.save("refine", arrays, meta)
    extras.update(finished)
    run.check()
    return StageResult(quats, root_t, result, refinement, extras, run.timings, inputs.template, shape, inputs)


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
    inputs: RefineInputs,
    options: CaptureOptions,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
    resolve_ends: bool = True,
    timings: dict[str, float] | None = None,
    evidence: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, RefineResult | None, dict[str, np.ndarray]]:
    """Capture's stages from the robust optimization on, from ``inputs`` (what HybridNet and
    the body fit left): the optimization (where ``options.stages`` has 'refine'), the wrists and
    ankles on the final limbs (``resolve_ends``; with BlazePose's landmarks and
    ``options.hands_feet``), BlazePose's landmarks on the body, and with contacts and
    ``options.feet_on_ground`` the world (core/optimize/world.py: gravity voted on the motion
    entering the optimization, the support levels and flight phases, which E_C and E_G use; the
    levels found again under the final motion) and flat feet. Returns (quats, root_t, the
    optimization's result or None, extras: refine_energies, hands_feet_evidence, landmarks3d_cam,
    contacts, ground_plane (the lowest level's), World.arrays(), as far as they apply).
    ``timings`` is filled in; ``evidence``: the hands' and feet's from the fit, kept where they
    are not solved again. capture and refine_again share it."""
    timings = {} if timings is None else timings
    run = _Run(options, progress or no_progress, cancel, _StageStore(None, ""), timings)
    template, quats, root_t, seen = inputs.template, inputs.quats, inputs.root_t, inputs.observations
    contacts = seen.contacts if options.feet_on_ground else None
    extras: dict[str, np.ndarray] = {}
    refinement = None
    world = None
    fps = float(seen.fps) if seen.fps else 30.0
    if contacts is not None:
        with timed(timings, "world"):
            world = estimate_world(template, quats, root_t, contacts, fps, options.world, image_cues(seen))
    if "refine" in options.stages:
        terms = None if world is None else world_terms(world, template, quats, root_t, fps)
        refinement = _optimize(run, inputs, contacts, terms)
        quats, root_t = refinement.quats, refinement.root_t
        extras["refine_energies"] = np.array(
            [[*refinement.energies.get(k, (0.0, 0.0))] for k in ("3d", "2d", "temporal", "silhouette")]
        )
    if options.hands_feet and seen.landmarks is not None:
        if resolve_ends:  # again on the final limbs (core/optimize/extremities.py's docstring)
            quats, evidence = _solve_ends(template, inputs.camera.K, quats, root_t, seen, run)
        if evidence is not None:
            extras["hands_feet_evidence"] = evidence
        run.check()
    regressor = regressor_for(template)
    if regressor is not None:  # the detector's 33 landmarks on the captured body
        extras["landmarks3d_cam"] = posed_landmarks(template, quats, root_t, regressor)
    if contacts is not None:
        extras["contacts"] = np.asarray(contacts, float)
        world = estimate_world(template, quats, root_t, contacts, fps, options.world, gravity=world.gravity)
        extras |= world.arrays()
        extras["ground_plane"] = world_ground(world, template, quats, root_t)
        if refinement is not None:  # the optimization's finish; earlier stages stay as they came
            quats = flatten_feet(template.skeleton, quats, root_t, contacts, extras["ground_plane"])
            root_t = lift_onto_levels(
                template.skeleton, quats, root_t, foot_offsets(template), contacts, world.levels, extras["ground_plane"]
            )
    run.check()
    return quats, root_t, refinement, extras


def image_cues(seen: Observations) -> list[Cue]:
    """The scene's candidate verticals as gravity cues, where the observations carry them."""
    if seen.image_up is None:
        return []
    rows = np.asarray(seen.image_up, float).reshape(-1, 4)
    return [Cue("image lines", r[:3], float(r[3]), 0) for r in rows if np.isfinite(r).all()]


def world_ground(world: World, template: Template, quats: np.ndarray, root_t: np.ndarray) -> np.ndarray:
    """The ground plane (4,) [n, d] of a world: its lowest support level, or without levels the
    plane perpendicular to gravity under the motion's lowest foot point."""
    if world.ground_plane is not None:
        return world.ground_plane
    from ..optimize.world import motion_points

    _, points = motion_points(template, quats, root_t)
    return fit_ground_plane(points, np.zeros(points.shape[:2]), world.gravity.up)


def _optimize(run: _Run, inputs: RefineInputs, contacts: np.ndarray | None, world=None) -> RefineResult:
    """The robust optimization of ``inputs``' motion (--smoothness applied), with E_C's support
    levels and E_G's flight phases from ``world`` (core/optimize/world.WorldTerms; finish_stages
    gives one wherever it gives ``contacts``)."""
    refine_options, _ = solver_options(run.options)
    seen = replace(
        inputs.observations,
        silhouettes=inputs.observations.silhouettes if run.options.silhouettes else None,
        contacts=contacts,
    )
    with timed(run.timings, "refine"):
        return refine_motion(
            inputs.template, inputs.camera.K, inputs.quats, inputs.root_t, seen, refine_options,
            progress=stage_progress(run.progress, "refine", run.cancel), ground=world,
        )  # fmt: skip


def _solve_ends(template, K, quats, root_t, seen: Observations, run: _Run):
    """solve_end_joints on ``template``'s landmark offsets, its time added to timings['hands_feet']."""
    _, ends_options = solver_options(run.options)  # --smoothness applied
    with timed(run.timings, "hands_feet"):
        return solve_end_joints(
            template.skeleton, quats, root_t, K, seen.landmarks, seen.landmarks_world, end_point_offsets(template),
            ends_options,
        )  # fmt: skip


def fits_shape(template: Template, options: CaptureOptions) -> bool:
    """Whether capture fits the body's proportions to the clip (core/fit/shape.py): for the default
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
    (contacts (T, 4)), lowered by the template's ankle heights (core.optimize.ground.ground_from_ankles)."""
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
    the contact probabilities (T, 4) from BlazePose's landmarks (T, 33, 3) and world landmarks
    (T, 33, 3) (label flips undone) with the keypoints (T, 15, 2) px, and the ground plane (4,)
    under the motion so far (quats (T, 15, 4), root_t (T, 3)); (None, None) without landmarks."""
    if landmarks is None or landmarks_world is None:
        return None, None
    contacts = contact_probabilities(landmarks, landmarks_world, torso_lengths_px(keypoints), fps)
    return contacts, ground_plane(template, quats, root_t, contacts)
