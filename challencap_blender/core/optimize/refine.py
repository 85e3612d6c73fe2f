"""Robust motion optimization (the paper's Sec. 4.2): refine HybridNet's motion against the video.

    E_total = E_3D + λ_2D·E_2D + λ_T·E_T + λ_S·E_S          (defaults λ_2D 1.0, λ_T 20.0, λ_S 0.3)

The λ defaults are the paper's in name only: the terms differ from the paper's by their residual
units (``sigma_*``, chosen on synthetic training takes), by the dropped 1/T, by E_T smoothing the
optimized motion rather than HybridNet's, by E_S's two-sided form and by its every-second-frame
stride (``silhouette_stride``); README "How we differ from the paper".

over the skeletal poses S_t = (θ_t, R_t, t_t) of all T frames at once (camera frame, OpenCV axes):

* E_3D = Σ_t ‖S_t − M(Q̂_t, t_t)‖²: stay with the network's motion (joint angles and the root
  rotation, chordal distance); residuals in units of ``sigma_angle`` radians.
* E_2D = Σ_t 1/|C_t| Σ_{i∈C_t} c_t^i ‖Π(J_i(S_t)) − p_t^i‖²: reprojection onto the keypoints whose
  confidence c is ≥ ``min_confidence`` (C_t), each weighted by its confidence (capture's default
  c is the calibrated P(keypoint right), core/detect/confidence.py; with mediapipe's raw visibility,
  which says in view or not, c ≈ 1 and this is the paper's unweighted sum); residuals in units
  of ``sigma_2d`` × the person's median 2D height.
* E_T = Σ_t ‖S_t − S_{t+1}‖²: adjacent frames close (angles and root rotation in ``sigma_angle``
  radians, translation in ``sigma_translation`` metres).
* E_S (MonoPerfCap's silhouette term, both directions, 2D units as E_2D): boundary vertices of the
  posed template - those whose normal is perpendicular to the view ray - against the detected
  mask's distance transform, and points sampled along the mask's contour against the contour line
  through their nearest model boundary vertex (point to line, so sparse vertices slide along).
  Boundaries and matches are re-selected once per LM round (ICP-style).
* E_W (not in the paper; off unless ``lambda_w`` > 0): each bone's unit direction towards the
  same bone of BlazePose's world landmarks (metric, hip-centred, camera-aligned: the 3D the
  detection pass returns for free), weighted by the lower confidence of its two ends, with a
  Cauchy loss (weights re-computed per LM round) so mirrored or guessed landmarks count less.
* E_C (not in the paper; feet on the ground, core/detect/contacts.py and core/optimize/ground.py):
  where a heel is in contact (weight w = its probability through ``contact_gate``), the ankle A
  stays still from frame to frame (``lambda_c``) and, with ``lambda_g`` > 0, at its rest height h over the ground plane
  (n, d): Σ_t Σ_feet λ_c min(w_t, w_t+1)‖A_t − A_t+1‖² + λ_g w_t (n·A_t + d − h)², residuals in
  ``sigma_contact`` metres. The ankle, not the heel, because the template's ankle angles are
  leaves no keypoint observes: a planted foot's ankle is still whatever the foot's pitch.
  With the capture's world (core/optimize/world.py) each heel's plane is the support level it
  stands on, perpendicular to gravity, rather than one ground plane.
* E_G (not in the paper; flight, core/optimize/flight.py): in a flight phase the centre of mass
  c_t (core/model/mass.py) stays on the free-fall parabola P_t (acceleration -G·up) nearest its
  path: Σ_flight λ_flight ‖c_t − P_t‖², residuals in ``sigma_flight`` metres. P is refit to the
  motion at the start of each round (the LM rounds alternate with the fit, ICP-style, so E_G
  keeps the solver's block-tridiagonal shape; at least FLIGHT_ROUNDS rounds where it is used).

Each term is a per-frame energy (the paper divides E_2D by T; here no term does, so the weights
mean the same for a 10-frame and a 10,000-frame capture). Joint angles stay inside the
skeleton's limits (projected after every step). Flip-flop as in the paper: the global
translation of all frames first (pose held), then the whole pose. The solver is
Levenberg-Marquardt with analytic Jacobians; E_T couples only neighbouring frames, so the normal
equations are block-tridiagonal and one block Cholesky (LAPACK on the per-frame blocks) solves
all frames together: the cost is linear in T.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from ..detect.observations import Observations
from ..detect.silhouette import Silhouettes
from ..model.kinematics import POSE_PARAMS, world_targets
from ..model.skeleton import NUM_DOF, NUM_JOINTS, Skeleton, rotmat_to_rotvec, rotvec_to_rotmat
from ..util.windows import sliding_windows
from .energies import (
    Pose,
    Problem,
    evaluate_terms,
    retarget_flight,
    reweight_world,
    select_boundary,
    term_energies,
)
from .options import TERMS, RefineOptions
from .solver import levenberg_marquardt
from .surface import SurfaceModel

Progress = Callable[[int, int], None]
#: the fewest LM rounds per stage where E_G is used (its parabolas are refit between rounds)
FLIGHT_ROUNDS = 3


@dataclass
class RefineResult:
    """quats (T, 15, 4) wxyz, root_t (T, 3) m, theta (T, 30) rad, root_rotvec (T, 3); energies:
    each term's value (weighted) before and after, e.g. energies['2d'] = (start, end)."""

    quats: np.ndarray
    root_t: np.ndarray
    theta: np.ndarray
    root_rotvec: np.ndarray
    energies: dict[str, tuple[float, float]] = field(default_factory=dict)


# --- the silhouette model: a vertex subset of the template, LBS on its top-4 bones ---------------


def person_height_px(
    kp: np.ndarray, conf: np.ndarray, min_confidence: float = 0.3, silhouettes: Silhouettes | None = None
) -> float:
    """Median over frames of the person's vertical extent in pixels: from the confident
    keypoints (T, 15, 2), else from the silhouettes, else 100."""
    y = np.where(conf >= min_confidence, kp[..., 1], np.nan)
    seen = np.isfinite(y).sum(1) >= 2
    ext = np.nanmax(y[seen], axis=1) - np.nanmin(y[seen], axis=1) if seen.any() else np.zeros(0)
    ext = ext[ext > 0]
    if len(ext):
        return float(np.median(ext))
    if silhouettes is not None and silhouettes.valid.any():
        rows = silhouettes.rows_seen()[silhouettes.valid]  # (n, h)
        top, bottom = rows.argmax(1), rows.shape[1] - rows[:, ::-1].argmax(1)
        return float(np.median(bottom - top) / silhouettes.scale)
    return 100.0


def _build_problem(
    skeleton: Skeleton, K, quats_hat, seen: Observations, template, o: RefineOptions, ground=None, world=None
) -> Problem:
    kp, conf, silhouettes = seen.keypoints, seen.confidence, seen.silhouettes
    theta_hat, rv_hat = skeleton.quats_to_angles(quats_hat)
    theta_hat = np.clip(theta_hat, skeleton.lower, skeleton.upper)
    use = (conf >= o.min_confidence) & np.isfinite(kp).all(-1)
    w2d = np.where(use, conf / np.maximum(use.sum(1, keepdims=True), 1), 0.0)
    p = Problem(
        skeleton,
        np.asarray(K, float),
        rotvec_to_rotmat(rv_hat),
        theta_hat,
        np.nan_to_num(kp),
        w2d,
        o.sigma_2d * person_height_px(kp, conf, silhouettes=silhouettes),
        o,
    )
    if template is not None and o.keypoint_model == "landmarks":
        from ..model.landmarks import keypoint_regressor

        found = keypoint_regressor(template)
        if found is not None:
            vertices, p.kp_regressor = found
            p.kp_surface = SurfaceModel.from_template(template, pick=vertices)
    if silhouettes is not None and template is not None and "silhouette" in o.terms and o.lambda_s > 0:
        contour, ok = silhouettes.contour_points(o.contour_points)
        frames = np.flatnonzero(ok & silhouettes.valid & (np.arange(len(silhouettes)) % o.silhouette_stride == 0))
        if len(frames):
            p.surface = SurfaceModel.from_template(template, o.surface_vertices)
            p.sil_frames = frames
            p.distance = silhouettes.subset(frames).distance_outside()
            p.mask_scale = silhouettes.scale
            p.contour = contour[frames]
    if seen.world is not None and "world" in o.terms and o.lambda_w > 0:
        from .world_error import shipped_world_error_model

        p.world_dir, p.world_weight = world_targets(seen.world, conf, shipped_world_error_model())
        p.world_robust = np.ones_like(p.world_weight)
    contacts = seen.contacts
    if world is not None:
        ground = world.ground if ground is None else ground
        p.up, p.fps = np.asarray(world.up, float), world.fps
        if "flight" in o.terms and o.lambda_flight > 0 and (world.phase >= 0).any():
            p.flight_phase = world.phase
            p.flight_target = np.zeros((len(world.phase), 3))
    if contacts is not None and ground is not None and "contact" in o.terms and o.lambda_c + o.lambda_g > 0:
        from ..detect.contacts import HEELS
        from .ground import ankle_heights

        heel = np.nan_to_num(np.asarray(contacts, float)[:, HEELS])
        p.contact_weight = np.clip((heel - o.contact_gate) / (1.0 - o.contact_gate), 0.0, 1.0)
        p.ground = np.asarray(ground, float)
        p.ground_d = None if world is None else np.asarray(world.heel_d, float)
        p.ankle_height = ankle_heights(template)
    return p


@dataclass
class _Solve:
    """One robust optimization's fixed parts: the body, the camera's K (3, 3), the options, the
    E_C ground plane or None, the world's terms (core/optimize/world.WorldTerms) or None."""

    skeleton: Skeleton
    template: object | None
    K: np.ndarray
    options: RefineOptions
    ground: np.ndarray | None
    world: object | None = None
    pin_joints: np.ndarray | None = None  # (T, 15, 3) E_pin's targets, NaN where not pinned


def pinned_targets(skeleton: Skeleton, quats_hat: np.ndarray, root_t: np.ndarray, pin_quats: np.ndarray,
                   pin_root_t: np.ndarray, reach: int,
                   bridge: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """HybridNet's motion (T, 15, 4) and the translation (T, 3) moved towards the pins (T, 15, 4)
    and (T, 3) (NaN rows: not pinned), as a layer over the capture: each pin's correction (joint
    angles, the root rotation in the body's frame, translation) is interpolated linearly over the
    frames between two pins at most ``bridge`` frames apart, and elsewhere weighted 1 at the pin,
    falling linearly to 0 ``reach`` frames away (0: the pinned frames alone), the weights of pins
    in reach of a frame normalized where they sum over 1; the pinned frames take the pins
    themselves. Returns them with the pinned poses' joints (T, 15, 3), NaN where not pinned."""
    from scipy.spatial.transform import Rotation

    T = len(quats_hat)
    pinned = np.flatnonzero(np.isfinite(pin_quats).all(axis=(1, 2)) & np.isfinite(pin_root_t).all(axis=1))
    joints = np.full((T, NUM_JOINTS, 3), np.nan)
    if not len(pinned):
        return quats_hat, root_t, joints
    theta, rv = skeleton.quats_to_angles(quats_hat)
    pin_theta, pin_rv = skeleton.quats_to_angles(pin_quats[pinned])
    turn = (Rotation.from_rotvec(rv[pinned]).inv() * Rotation.from_rotvec(pin_rv)).as_rotvec()  # (P, 3), body frame
    d_theta, d_t = pin_theta - theta[pinned], pin_root_t[pinned] - root_t[pinned]
    w = pin_weights(T, pinned, reach, bridge)
    theta = np.clip(theta + w @ d_theta, skeleton.lower, skeleton.upper)
    rv = (Rotation.from_rotvec(rv) * Rotation.from_rotvec(w @ turn)).as_rotvec()
    root_t = root_t + w @ d_t
    theta[pinned], rv[pinned], root_t[pinned] = (
        np.clip(pin_theta, skeleton.lower, skeleton.upper),
        pin_rv,
        pin_root_t[pinned],
    )
    quats = skeleton.angles_to_quats(theta, rv)
    joints[pinned] = skeleton.joints_from_quats(quats[pinned], root_t[pinned])
    return quats, root_t, joints


def pin_weights(T: int, pinned: np.ndarray, reach: int, bridge: int = 0) -> np.ndarray:
    """(T, P) each frame's share of each pin's correction (pinned_targets): linear between
    consecutive pins at most ``bridge`` frames apart, else a linear fade over ``reach`` frames."""
    frames = np.arange(T)
    w = np.clip(1.0 - np.abs(frames[:, None] - pinned[None]) / max(reach, 1), 0.0, None) if reach else (
        (frames[:, None] == pinned[None]).astype(float))  # fmt: skip
    w /= np.maximum(w.sum(1, keepdims=True), 1.0)
    for i in np.flatnonzero((np.diff(pinned) <= bridge) & (np.diff(pinned) > 1)):
        a, b = pinned[i], pinned[i + 1]
        s = (frames[a + 1 : b] - a) / (b - a)
        w[a + 1 : b] = 0.0
        w[a + 1 : b, i], w[a + 1 : b, i + 1] = 1.0 - s, s
    return w


def _as_float(observations: Observations) -> Observations:
    """The observations with float keypoints and confidence (the solve's own dtype)."""
    return replace(
        observations,
        keypoints=np.asarray(observations.keypoints, float),
        confidence=np.asarray(observations.confidence, float),
    )


def _split_body(body) -> tuple[Skeleton, object | None]:
    """(skeleton, template or None) of a Template (anything with a ``skeleton``) or a bare Skeleton."""
    skeleton = getattr(body, "skeleton", None)
    return (body, None) if skeleton is None else (skeleton, body)


def refine_motion(
    body,
    K: np.ndarray,
    quats_hat: np.ndarray,
    root_t: np.ndarray,
    observations: Observations,
    options: RefineOptions | None = None,
    progress: Progress | None = None,
    ground=None,
) -> RefineResult:
    """Robust optimization of a motion against its video.

    ``body``: the Template the motion is on (its surface gives E_S and the landmark keypoints,
    its ankles E_C's rest heights) or a bare Skeleton (no surface terms). quats_hat (T, 15, 4)
    wxyz: HybridNet's motion map (the E_3D target and the start); root_t (T, 3) m: the initial
    fit's translation (camera frame); K (3, 3). ``observations`` (detect/observations.py):
    keypoints (T, 15, 2) px (undistorted) with confidence (T, 15); its silhouettes enable E_S
    (with a template); its world joints (T, 15, 3) m (label flips undone; NaN where nobody) E_W
    (with ``lambda_w`` > 0); its contacts (T, 4) with the ``ground`` plane (4,) in the camera
    frame E_C (with ``lambda_c`` or ``lambda_g`` > 0); or ``ground`` the world's terms
    (core/optimize/world.WorldTerms): gravity, each heel's support level (E_C) and the flight
    phases (E_G, with ``lambda_flight`` > 0). The silhouettes stay in the video's
    pixels; with the observations' ``distortion`` they are moved into the keypoints' undistorted
    pixel space one window at a time (an undistorted copy of a long take's masks would double
    their memory). The observations' ``pins`` (an animator's poses: quats (T, 15, 4), root_t
    (T, 3), NaN on the frames not pinned) are held by E_pin on their joints, with HybridNet's pose
    corrected towards them over ``pin_reach`` seconds either side (pinned_targets)."""
    o = options or RefineOptions()
    quats_hat = np.asarray(quats_hat, float)
    T = len(quats_hat)
    seen = _as_float(observations)
    root_t = np.asarray(root_t, float)
    ground, world = _ground_and_world(ground)
    _check_inputs(quats_hat, root_t, seen, ground, world)
    skeleton, template = _split_body(body)
    pin_joints = None
    if seen.pins is not None and "pin" in o.terms and o.lambda_pin > 0:
        fps = float(seen.fps) if seen.fps else 30.0
        reach, bridge = int(round(o.pin_reach * fps)), int(round(o.pin_bridge * fps))
        quats_hat, root_t, pin_joints = pinned_targets(skeleton, quats_hat, root_t, *seen.pins, reach, bridge)
    solve = _Solve(skeleton, template, K, o, ground, world, pin_joints)
    if o.window_frames and o.window_frames < T:
        return _refine_in_windows(solve, quats_hat, root_t, seen, progress)
    return _refine_one(solve, quats_hat, root_t, seen, progress)


def _ground_and_world(ground):
    """(plane (4,) or None, WorldTerms or None) of refine_motion's ``ground``."""
    if ground is not None and hasattr(ground, "heel_d"):
        return None, ground
    return ground, None


def _check_inputs(quats_hat: np.ndarray, root_t: np.ndarray, seen: Observations, ground, world=None) -> None:
    """ValueError unless refine_motion's inputs agree on T and their shapes."""
    T, kp, conf = len(quats_hat), seen.keypoints, seen.confidence
    if (
        quats_hat.shape != (T, NUM_JOINTS, 4)
        or root_t.shape != (T, 3)
        or kp.shape != (T, NUM_JOINTS, 2)
        or conf.shape != (T, NUM_JOINTS)
    ):
        raise ValueError(
            f"refine_motion needs quats (T, 15, 4), root_t (T, 3), keypoints (T, 15, 2) and "
            f"confidence (T, 15) for the same T; got {quats_hat.shape}, {root_t.shape}, "
            f"{kp.shape}, {conf.shape}"
        )
    if T == 0:
        raise ValueError("nothing to refine: the motion has no frames")
    if seen.silhouettes is not None and len(seen.silhouettes) != T:
        raise ValueError(f"{len(seen.silhouettes)} silhouettes for {T} frames")
    if seen.world is not None and np.shape(seen.world) != (T, NUM_JOINTS, 3):
        raise ValueError(f"world joints must be (T, 15, 3) for T = {T}, got {np.shape(seen.world)}")
    if seen.contacts is not None and np.shape(seen.contacts) != (T, 4):
        raise ValueError(f"contacts must be (T, 4) for T = {T}, got {np.shape(seen.contacts)}")
    if world is not None and (np.shape(world.heel_d) != (T, 2) or np.shape(world.phase) != (T,)):
        raise ValueError(f"the world's terms must cover the motion's {T} frames, got {len(world.phase)}")
    if (seen.contacts is None) != (ground is None and world is None):
        raise ValueError("E_C needs both the contacts and the ground plane (or the world's support levels)")
    if ground is not None and np.shape(ground) != (4,):
        raise ValueError(f"the ground plane must be (4,) [n, d], got {np.shape(ground)}")


def refine_windows(T: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """The [first, last) frame ranges a take of T frames is solved in: ``window`` frames each,
    neighbours sharing at least ``overlap`` (the last one more, where T does not divide evenly)."""
    return sliding_windows(T, window, window - min(overlap, window // 2))


def _cross_fade(n: int) -> np.ndarray:
    """(n,) the next window's share across an overlap of n frames: 0 over its first quarter
    (the frames where the next window starts, least settled), rising linearly over the middle half, 1
    over the last quarter."""
    margin = n // 4
    return np.clip((np.arange(n) - margin + 0.5) / max(n - 2 * margin, 1), 0.0, 1.0)


def _refine_in_windows(
    solve: _Solve, quats_hat: np.ndarray, root_t: np.ndarray, seen: Observations, progress
) -> RefineResult:
    """refine_motion over refine_windows, each solved alone (memory bounded by the window) and
    cross-faded into its predecessor: joint angles and translations linearly, the root
    rotation by normalized quaternion blending. Energies: each window's, weighted by the share of
    its frames it keeps."""
    from scipy.spatial.transform import Rotation

    T, o = len(quats_hat), solve.options
    windows = refine_windows(T, o.window_frames, o.window_overlap)
    theta, trans, root = np.zeros((T, NUM_DOF)), np.zeros((T, 3)), np.zeros((T, 4))
    energies: dict[str, list[float]] = {}
    done_to = 0  # frames [0, done_to) hold the windows so far
    for i, (first, last) in enumerate(windows):
        step = None
        if progress:
            step = lambda d, n, i=i: progress(i * n + d, len(windows) * n)  # noqa: E731
        cut = slice(first, last)
        part = solve if solve.world is None else replace(solve, world=solve.world.frames(cut))
        if solve.pin_joints is not None:
            part = replace(part, pin_joints=solve.pin_joints[cut])
        r = _refine_one(part, quats_hat[cut], root_t[cut], seen.frames(cut), step)
        q = Rotation.from_rotvec(r.root_rotvec).as_quat()  # xyzw; only blended, never returned as is
        shared = done_to - first
        fade = _cross_fade(shared)
        if shared:
            old = root[first:done_to]
            q[:shared] *= np.where((q[:shared] * old).sum(-1, keepdims=True) < 0, -1.0, 1.0)
            w = fade[:, None]
            theta[first:done_to] = (1 - w) * theta[first:done_to] + w * r.theta[:shared]
            trans[first:done_to] = (1 - w) * trans[first:done_to] + w * r.root_t[:shared]
            blend = (1 - w) * old + w * q[:shared]
            root[first:done_to] = blend / np.linalg.norm(blend, axis=-1, keepdims=True)
        theta[done_to:last], trans[done_to:last], root[done_to:last] = r.theta[shared:], r.root_t[shared:], q[shared:]
        following = windows[i + 1][0] if i + 1 < len(windows) else last
        kept = (last - first) - shared / 2 - (last - following) / 2
        for k, (start, end) in r.energies.items():
            acc = energies.setdefault(k, [0.0, 0.0])
            acc[0] += start * kept / (last - first)
            acc[1] += end * kept / (last - first)
        done_to = last
    rotvec = Rotation.from_quat(root).as_rotvec()
    return RefineResult(
        solve.skeleton.angles_to_quats(theta, rotvec), trans, theta, rotvec, {k: tuple(v) for k, v in energies.items()}
    )


def _refine_one(solve: _Solve, quats_hat: np.ndarray, root_t: np.ndarray, seen: Observations, progress) -> RefineResult:
    """refine_motion's solve of every frame at once (inputs checked)."""
    o, skeleton = solve.options, solve.skeleton
    if seen.silhouettes is not None and seen.distortion is not None:
        seen = replace(seen, silhouettes=seen.silhouettes.undistort(solve.K, seen.distortion))
    p = _build_problem(skeleton, solve.K, quats_hat, seen, solve.template, o, solve.ground, solve.world)
    p.pin_joints = solve.pin_joints
    pose = Pose(p.R_hat.copy(), root_t.copy(), p.theta_hat.copy())
    if p.surface is not None:
        select_boundary(p, pose)
    retarget_flight(p, pose)
    start = term_energies(*evaluate_terms(p, pose, None))
    rounds = o.silhouette_rounds if p.surface is not None else 1
    if p.uses("flight"):
        rounds = max(rounds, FLIGHT_ROUNDS)
    total = o.translation_iterations + o.pose_iterations
    done = [0]

    def tick():
        done[0] += 1
        if progress:
            progress(min(done[0], total), total)

    if progress:
        progress(0, total)
    first = True
    for cols, iterations in ((np.arange(3, 6), o.translation_iterations), (np.arange(POSE_PARAMS), o.pose_iterations)):
        per_round = [iterations // rounds + (k < iterations % rounds) for k in range(rounds)]
        for its in per_round:
            if its == 0:
                continue
            if p.surface is not None and not first:
                select_boundary(p, pose)
            first = False
            reweight_world(p, pose)
            retarget_flight(p, pose)
            before = done[0]
            pose = levenberg_marquardt(p, pose, cols, its, tick)
            done[0] = before + its
    if progress:  # LM stops early once converged
        progress(total, total)
    end = term_energies(*evaluate_terms(p, pose, None))  # with the last round's boundary
    rotvec = rotmat_to_rotvec(pose.R)
    return RefineResult(
        skeleton.angles_to_quats(pose.theta, rotvec),
        pose.t,
        pose.theta,
        rotvec,
        {k: (start.get(k, 0.0), end.get(k, 0.0)) for k in TERMS if p.uses(k)},
    )


def energy_terms(
    body,
    K: np.ndarray,
    quats_hat: np.ndarray,
    observations: Observations,
    pose: tuple[np.ndarray, np.ndarray, np.ndarray],
    options: RefineOptions | None = None,
    boundary_from=None,
    ground=None,
):
    """The refinement's residual vector and Jacobian per term at ``pose`` = (theta (T, 30),
    root_rotvec (T, 3), root_t (T, 3)), for checks: {term: (residuals (m,), Jacobian (m, T*28))}
    with the Jacobian w.r.t. (root rotation increment, translation, observable angles) per frame.
    ``body``, ``observations`` and ``ground`` as refine_motion takes them. The silhouette
    boundary is selected, and E_G's parabolas fitted, at ``boundary_from`` (a pose tuple;
    default ``pose``)."""
    o = options or RefineOptions()
    skeleton, template = _split_body(body)
    seen = _as_float(observations)
    ground, world = _ground_and_world(ground)
    p = _build_problem(skeleton, K, np.asarray(quats_hat, float), seen, template, o, ground, world)
    theta, rv, t = pose
    if seen.pins is not None:  # E_pin's targets: the pinned poses' joints
        p.pin_joints = pinned_targets(skeleton, np.asarray(quats_hat, float), np.asarray(t, float), *seen.pins[:2], 0)[
            2
        ]
    state = Pose(rotvec_to_rotmat(np.asarray(rv, float)), np.asarray(t, float), np.asarray(theta, float))
    b = boundary_from or pose  # E_G's parabola is fitted there too (fixed, as within an LM round)
    retarget_flight(
        p, Pose(rotvec_to_rotmat(np.asarray(b[1], float)), np.asarray(b[2], float), np.asarray(b[0], float))
    )
    if p.surface is not None:
        b = boundary_from or pose
        select_boundary(
            p, Pose(rotvec_to_rotmat(np.asarray(b[1], float)), np.asarray(b[2], float), np.asarray(b[0], float))
        )
    single, coupled = evaluate_terms(p, state)
    T = len(state.R)
    out: dict[str, list] = {}
    for name, r, J in single:
        m = r.shape[1]
        full = np.zeros((T, m, T, POSE_PARAMS))
        full[np.arange(T), :, np.arange(T)] = J
        out.setdefault(name, []).append((r.reshape(-1), full.reshape(T * m, T * POSE_PARAMS)))
    for name, r, Ja, Jb in coupled:
        m = r.shape[1]
        full = np.zeros((T - 1, m, T, POSE_PARAMS))
        full[np.arange(T - 1), :, np.arange(T - 1)] = Ja
        full[np.arange(T - 1), :, np.arange(1, T)] = Jb
        out.setdefault(name, []).append((r.reshape(-1), full.reshape((T - 1) * m, T * POSE_PARAMS)))
    return {k: (np.concatenate([a for a, _ in v]), np.concatenate([b for _, b in v])) for k, v in out.items()}
