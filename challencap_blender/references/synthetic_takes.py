"""Synthetic multi-modal takes that rebuild the paper's capture setup (Sec. 4, Fig. 2) from real
ingredients: a marker clip re-performed by a template body, seen by one main camera and three
reference cameras, detected through the detector error model measured on real video.

A take holds, all in the MAIN camera's frame (OpenCV axes, metres), at 30 fps:
  * ``quats_init`` (T, 15, 4) and ``conf`` (T, 15): the monocular initial fit on the main view
    and its detection confidences (HybridNet's input);
  * ``quats_sv`` (T, 15, 4): the multi-view fit on all four views (L_sv's supervision);
  * ``quats_gt`` (T, 15, 4), ``root_t_gt`` (T, 3): the performance itself (evaluation only);
  * ``rest_joints`` (15, 3): the body's skeleton.
Quaternions are wxyz in one hemisphere convention (``canonical_hemisphere``), the targets
aligned to the input frame by frame, so L_sv never pays for a sign.

Marker references (``marker_motion``) are the clips retargeted without the performance's
time-warp and perturbation, seen from a random virtual main camera: unpaired with any take.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.detect.observations import Observations
from ..core.fit.monocular import fit_monocular, fit_multiview
from ..core.hybridnet.network import align_hemisphere, canonical_hemisphere
from ..core.model.body import Template
from ..core.model.camera import Camera
from ..core.model.skeleton import JOINT_INDEX, quat_multiply, rotmat_to_quat
from . import augment
from .deepmimic import load_clip, to_capture_joints
from .detector_model import DetectorErrorModel, visibility
from .retarget import retarget

FPS = 30.0
DETECTOR_MODEL = Path(__file__).resolve().parent / "detector_model.json"
UP = np.array([0.0, 1.0, 0.0])


def load_detector_model(path: str | Path = DETECTOR_MODEL) -> DetectorErrorModel:
    """The detector error model (JSON written by scripts/models/detector_error_model.py)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no detector error model; run scripts/models/detector_error_model.py")
    d = json.loads(path.read_text())
    d.pop("real_residuals", None)  # the measurements it was fitted to, kept for the benchmark
    return DetectorErrorModel.from_dict(d)


def look_at(position: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World (Y up) -> OpenCV camera (x right, y down, z forward) rotation R and translation t
    of a camera at ``position`` looking at ``target``."""
    z = np.asarray(target, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, UP)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return R, -R @ np.asarray(position, float)


@dataclass
class RigSpec:
    """Ranges of the capture rig (metres, pixels): one main camera, three reference cameras
    spread around the performer."""

    main_distance: tuple[float, float] = (3.0, 5.0)
    ref_distance: tuple[float, float] = (3.0, 6.0)
    height: tuple[float, float] = (0.8, 2.2)
    focal: tuple[float, float] = (1100.0, 2200.0)
    ref_azimuth_jitter: float = np.radians(25)
    fill: float = 0.85  # the whole performance fits this share of the image


#: the reference cameras' default arrangement
DEFAULT_RIG = RigSpec()


def camera_rig(rng: np.random.Generator, joints_world: np.ndarray, spec: RigSpec = DEFAULT_RIG) -> list[Camera]:
    """Four cameras (main first) around a performance ``joints_world`` (T, 15, 3), Y up: the main
    camera in front (-Z side is arbitrary: the performance's heading is randomized), references at
    ~90, 180 and 270 degrees, random distance, height and focal length, portrait or landscape;
    each focal length reduced where needed so the whole performance stays in frame."""
    centre = joints_world.reshape(-1, 3).mean(0)
    target = np.array([centre[0], 0.9 * centre[1] + 0.1, centre[2]])
    cams = []
    for k, base in enumerate((0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi)):
        az = base + (0.0 if k == 0 else rng.uniform(-1, 1) * spec.ref_azimuth_jitter)
        dist = rng.uniform(*(spec.main_distance if k == 0 else spec.ref_distance))
        pos = target + np.array([dist * np.sin(az), 0.0, dist * np.cos(az)])
        pos[1] = rng.uniform(*spec.height)
        R, t = look_at(pos, target)
        portrait = k == 0 or rng.random() < 0.5
        w, h = (1080, 1920) if portrait else (1920, 1080)
        cam_pts = joints_world.reshape(-1, 3) @ R.T + t
        z = np.maximum(cam_pts[:, 2], 0.3)
        # the focal length that keeps every joint within `fill` of the half-image around the centre
        need = np.minimum(
            spec.fill * 0.5 * w / np.maximum(np.abs(cam_pts[:, 0] / z), 1e-6),
            spec.fill * 0.5 * h / np.maximum(np.abs(cam_pts[:, 1] / z), 1e-6),
        ).min()
        f = min(rng.uniform(*spec.focal), need)
        K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
        cams.append(Camera(K=K, width=w, height=h, R=R, t=t, name="main" if k == 0 else f"ref{k}"))
    return cams


def floor_plane(camera: Camera) -> np.ndarray:
    """The world's floor (Y = 0) in ``camera``'s frame: (4,) [n, d] with n the unit up
    direction, so n·X + d is a camera-frame point's height over the floor, metres."""
    n = camera.R @ UP
    return np.concatenate([n, [-float(n @ camera.t)]])


def relative_to(cams: list[Camera], main: Camera) -> list[Camera]:
    """The cameras re-expressed with ``main``'s camera frame as the world."""
    out = []
    for c in cams:
        R = c.R @ main.R.T
        out.append(Camera(K=c.K, width=c.width, height=c.height, R=R, t=c.t - R @ main.t, name=c.name))
    return out


def perturb(
    quats: np.ndarray, skeleton, rng: np.random.Generator, sigma: float = 0.08, period_frames: float = 30.0
) -> np.ndarray:
    """A re-performance's own style: smooth random offsets (std ``sigma`` rad, varying over
    ~``period_frames``) added to every joint angle, kept inside the joint limits."""
    theta, rootvec = skeleton.quats_to_angles(quats)
    T = len(theta)
    n_keys = max(2, int(np.ceil(T / period_frames)) + 2)
    noise = augment.key_track(rng.normal(scale=sigma, size=(n_keys, theta.shape[1])), T)
    theta = np.clip(theta + noise, skeleton.lower, skeleton.upper)
    return skeleton.angles_to_quats(theta, rootvec)


@dataclass
class SyntheticTakeSpec:
    """How one take re-performs its clip."""

    clip: str
    seed: int
    mirror: bool = False
    heading: float = 0.0  # radians
    speed: float = 1.0  # relative to the clip's own tempo
    wobble: float = 0.3  # time-warp strength (augment.time_warp)
    perturb_sigma: float = 0.08  # radians
    tumble: float = 0.0  # max angular speed (rad/frame) of augment.tumble; 0: the clip's own root path
    phenotype: dict[str, float] = field(default_factory=dict)


def source_joints(
    clip_name: str,
    speed: float,
    wobble: float,
    mirror: bool,
    heading: float,
    rng: np.random.Generator,
    tumble: float = 0.0,
) -> np.ndarray:
    """The clip's capture-joint trajectories (T, 15, 3), Y up, resampled to 30 fps at ``speed``,
    time-warped, mirrored, tumbled (when ``tumble`` > 0) and turned. A name ``splice:A:B`` is
    clip A running into clip B (augment.splice: A's first part, B from a random frame on),
    ``blend:A:B`` the two at once (augment.blend, B's share drawn in [0.3, 0.7])."""
    if clip_name.startswith(("splice:", "blend:")):
        kind, first, second = clip_name.split(":")
        a, b = (_resampled(name, speed, wobble, rng) for name in (first, second))
        if kind == "splice":
            joints = augment.splice(a, b, int(rng.integers(len(a) // 3, max(len(a) * 2 // 3, len(a) // 3 + 1))),
                                    int(rng.integers(0, max(len(b) // 3, 1))))  # fmt: skip
        else:
            joints = augment.blend(a, b, float(rng.uniform(0.3, 0.7)))
    else:
        joints = _resampled(clip_name, speed, wobble, rng)
    if mirror:
        joints = augment.mirror(joints)
    if tumble > 0:
        joints = augment.tumble(joints, tumble, rng)
        # lift the tumbling body so no joint goes below the floor (cameras aim at its middle)
        joints[..., 1] += max(0.0, 0.1 - joints[..., 1].min())
    return augment.turn(joints, heading)


def _resampled(clip_name: str, speed: float, wobble: float, rng: np.random.Generator) -> np.ndarray:
    """A DeepMimic clip's capture joints (T, 15, 3) at 30 fps, ``speed`` and ``wobble`` (augment.time_warp)."""
    clip = load_clip(clip_name)
    return augment.time_warp(to_capture_joints(clip), speed=speed * clip.fps / FPS, wobble=wobble, rng=rng)


RANDOM_CLIP = "random"


def random_performance(
    skeleton, rng: np.random.Generator, tumble: float = 0.0, frames: tuple[int, int] = (60, 120), fraction: float = 0.6
) -> tuple[np.ndarray, np.ndarray]:
    """A motion that is no mocap clip: (T, 15, 4) quaternions and (T, 3) root positions, Y up -
    cubic splines through random poses within ``fraction`` of every joint limit (a key every
    8-20 frames), the root wandering over the floor and, when ``tumble`` > 0, turning through
    any orientation from a random start (angular velocity interpolated between keys drawn per
    axis from N(0, tumble^2) rad/frame). Widens the poses HybridNet sees beyond the clips'."""
    from scipy.spatial.transform import Rotation

    from .synthetic_motion import random_poses, smooth_motion

    T = int(rng.integers(*frames))
    step = int(rng.integers(8, 21))
    keys = random_poses(rng, T // step + 2, fraction, skeleton=skeleton)
    theta = np.clip(smooth_motion(keys, step)[:T], skeleton.lower, skeleton.upper)
    # the root's orientation path: upright and turning about the vertical, or tumbling
    yaw = Rotation.from_rotvec([0.0, rng.uniform(0, 2 * np.pi), 0.0])
    rates = rng.normal(size=(T // 20 + 2, 3)) * (tumble if tumble > 0 else 0.0)
    if tumble <= 0:
        rates[:, 1] = rng.normal(size=len(rates)) * 0.05  # heading changes only
    start = Rotation.random(random_state=rng) if tumble > 0 else yaw
    root_rotvec = augment.rotation_path(start, augment.key_track(rates, T)).as_rotvec()
    velocity = rng.normal(scale=0.01, size=(T // 20 + 2, 3)) * np.array([1.0, 0.0, 1.0])  # m/frame
    drift = np.cumsum(augment.key_track(velocity, T), axis=0)
    root_t = drift + np.array([0.0, 1.0, 0.0])
    return skeleton.angles_to_quats(theta, root_rotvec), root_t


def _to_main(quats: np.ndarray, root_t: np.ndarray, main: Camera) -> tuple[np.ndarray, np.ndarray]:
    q = np.array(quats, copy=True)
    q[:, 0] = quat_multiply(rotmat_to_quat(main.R)[None], q[:, 0])
    return q, root_t @ main.R.T + main.t


def _detections(
    template: Template, quats, root_t, cams: list[Camera], model: DetectorErrorModel, rng: np.random.Generator
):
    """Per view (T, V, 15, 2) px and (T, V, 15) confidences, plus visibility (T, V, 15)."""
    skeleton = template.skeleton
    joints = skeleton.joints_from_quats(quats, root_t)
    verts = template.skin(quats, root_t)
    kps, confs, vis_all = [], [], []
    for c in cams:
        jc, vc = c.world_to_camera(joints), c.world_to_camera(verts)
        vis = visibility(vc, jc, c.K, (c.width, c.height))
        uv = c.project(joints)
        torso = np.linalg.norm(uv[:, JOINT_INDEX["neck"]] - uv[:, JOINT_INDEX["pelvis"]], axis=-1)
        kp, conf = model.apply(uv, vis, np.maximum(torso, 5.0), rng)
        inside = (
            (uv[..., 0] >= 0)
            & (uv[..., 0] < c.width)
            & (uv[..., 1] >= 0)
            & (uv[..., 1] < c.height)
            & (jc[..., 2] > 0.1)
        )
        conf = np.where(inside, conf, 0.0)
        kps.append(kp)
        confs.append(conf)
        vis_all.append(vis)
    return np.stack(kps, 1), np.stack(confs, 1), np.stack(vis_all, 1)


class NobodyDetectedError(ValueError):
    """The real detector found too little of the rendered performer to fit: the take is unusable."""


#: long side (px) the main view is rendered at for the real detector (mediapipe sees it well)
RENDER_LONG_SIDE = 720


class RenderedView:
    """The main view as detect_rendered renders it: ``long_side`` px (``size`` (w, h), ``K`` scaled
    from ``main``'s by ``scale``), a random look from ``seed``; iterate for (RGB frame (h, w, 3)
    uint8, person mask (h, w) bool) of quats (T, 15, 4) and root_t (T, 3) in ``main``'s frame."""

    def __init__(self, template: Template, quats: np.ndarray, root_t: np.ndarray, main: Camera, seed: int,
                 long_side: int = RENDER_LONG_SIDE):  # fmt: skip
        from .render import random_appearance

        self.scale = long_side / max(main.width, main.height)
        self.size = (int(round(main.width * self.scale)), int(round(main.height * self.scale)))
        self.K = main.K.copy()
        self.K[:2, :2] *= self.scale
        self.K[:2, 2] = (self.K[:2, 2] + 0.5) * self.scale - 0.5  # pixel centres stay pixel centres
        self.look = random_appearance(np.random.default_rng(seed))
        self.template, self.quats, self.root_t, self.seed = template, quats, root_t, seed

    def __len__(self) -> int:
        return len(self.quats)

    def __iter__(self):
        from .render import PersonRenderer

        renderer = PersonRenderer(self.template, self.K, self.size, self.look, self.seed)
        for v in self.template.skin(self.quats, self.root_t):
            yield renderer.render(v)


def detect_rendered(template: Template, quats: np.ndarray, root_t: np.ndarray, main: Camera, seed: int,
                    long_side: int = RENDER_LONG_SIDE, confidence: str = "calibrated") -> dict:  # fmt: skip
    """The main view rendered (references/render.py, a random look from ``seed``) at
    ``long_side`` px and seen by capture's own detection pass (core.detect.detection.detect_frames:
    mediapipe with segmentation), its label-flip fix and its confidence (``confidence``
    'calibrated': core.detect.confidence's model; 'visibility': BlazePose's score). quats (T, 15, 4),
    root_t (T, 3) in ``main``'s frame. Returns keypoints (T, 15, 2) in ``main``'s pixels, conf
    (T, 15), visibility (T, 15), the confidence model's features (T, 15, F) float32, world (T, 15,
    3) BlazePose's world landmarks (NaN where nobody; mirrored with the flipped frames),
    label_flips (T,) bool, the detector's masks (T, h, w) bool at MASK_MAX_SIDE, and all 33 of
    its landmarks: landmarks (T, 33, 3) [x, y in main's pixels, visibility] and landmarks_world
    (T, 33, 3) m, mirrored likewise (float32)."""
    from ..core.detect.detection import detect_frames
    from ..core.detect.observations import score_detections

    if confidence not in ("calibrated", "visibility"):
        raise ValueError(f"confidence must be 'calibrated' or 'visibility', got {confidence!r}")
    view = RenderedView(template, quats, root_t, main, seed, long_side)
    scale, look = view.scale, view.look
    found = detect_frames((image for image, _ in view), len(view), view.size)
    d = score_detections(found, confidence=confidence, features=True)
    landmarks = d.landmarks.copy()
    landmarks[..., :2] = (landmarks[..., :2] + 0.5) / scale - 0.5
    return {"keypoints": (d.keypoints + 0.5) / scale - 0.5, "conf": d.confidence, "visibility": d.visibility,
            "features": d.features.astype(np.float32), "world": d.world, "label_flips": d.flips,
            "detected_masks": found.silhouettes.masks, "background": np.array(look.background),
            "landmarks": landmarks.astype(np.float32),
            "landmarks_world": d.landmarks_world.astype(np.float32)}  # fmt: skip


def take_performance(
    spec: SyntheticTakeSpec, template: Template, rig: RigSpec = DEFAULT_RIG
) -> tuple[np.ndarray, np.ndarray, list[Camera], np.random.Generator]:
    """The performance of one take, as make_synthetic_take films it: quats (T, 15, 4) wxyz and
    root_t (T, 3) m in the main camera's frame, the rig's cameras (world frame; the main one
    first) and the take's generator, left where the detections draw from it next."""
    rng = np.random.default_rng(spec.seed)
    skeleton = template.skeleton
    if spec.clip == RANDOM_CLIP:
        quats_world, root_t_world = random_performance(skeleton, rng, spec.tumble)
    else:
        src = source_joints(spec.clip, spec.speed, spec.wobble, spec.mirror, spec.heading, rng, spec.tumble)
        performance = retarget(src, skeleton, FPS, name=spec.clip)
        quats_world = perturb(performance.quats, skeleton, rng, spec.perturb_sigma)
        root_t_world = performance.root_t
    joints_world = skeleton.joints_from_quats(quats_world, root_t_world)
    cams = camera_rig(rng, joints_world, rig)
    quats_gt, root_t_gt = _to_main(quats_world, root_t_world, cams[0])
    return quats_gt, root_t_gt, cams, rng


def make_synthetic_take(
    spec: SyntheticTakeSpec,
    template: Template,
    model: DetectorErrorModel,
    rig: RigSpec = DEFAULT_RIG,
    silhouettes: bool = False,
    detector: str = "model",
    confidence: str = "calibrated",
) -> dict:
    """One synthetic take (see module docstring) as a dict of arrays, with the main view's
    detections (``keypoints`` (T, 15, 2) px) and, if ``silhouettes``, its true person masks
    (``masks`` (T, h, w) bool at ``mask_scale`` mask px per image px: the template rasterized
    at the true pose, i.e. a perfect segmentation). ``detector`` 'model' draws the main view's
    detections from the error model; 'render' renders the main view and runs the real detector
    on it (detect_rendered with ``confidence``; also adds visibility, features, world,
    label_flips, detected_masks, landmarks, landmarks_world). The reference views of L_sv stay
    on the error model either way. ``joints2d`` (T, 15, 2) are the true joints projected into
    the main view; ``ground`` (4,) the floor in the main camera's frame (floor_plane)."""
    if detector not in ("model", "render"):
        raise ValueError(f"detector must be 'model' or 'render', got {detector!r}")
    skeleton = template.skeleton
    quats_gt, root_t_gt, cams, rng = take_performance(spec, template, rig)
    main = cams[0]
    local_cams = relative_to(cams, main)
    kp, conf, vis = _detections(template, quats_gt, root_t_gt, local_cams, model, rng)
    real = {}
    if detector == "render":
        real = detect_rendered(template, quats_gt, root_t_gt, local_cams[0], spec.seed, confidence=confidence)
        kp[:, 0], conf[:, 0] = real.pop("keypoints"), real.pop("conf")
    try:
        init = fit_monocular(skeleton, local_cams[0].K, Observations(kp[:, 0], conf[:, 0]))
    except ValueError as exc:
        if detector != "render":
            raise
        raise NobodyDetectedError(f"{spec.clip} take (seed {spec.seed}): {exc}") from None
    sv = fit_multiview(skeleton, local_cams, kp, conf)
    quats_init = canonical_hemisphere(init.quats(skeleton))
    video = {"keypoints": kp[:, 0], "joints2d": local_cams[0].project(skeleton.joints_from_quats(quats_gt, root_t_gt))}
    if silhouettes:
        from ..core.render.masks import render_masks

        sil = render_masks(template.skin(quats_gt, root_t_gt), template.faces, main.K, (main.width, main.height))
        video.update(masks=sil.masks, mask_scale=np.array(sil.scale))
    return dict(
        **video,
        **real,
        quats_init=quats_init,
        conf=conf[:, 0],
        root_t_init=init.root_t,
        quats_sv=align_hemisphere(canonical_hemisphere(sv.quats(skeleton)), quats_init),
        root_t_sv=sv.root_t,
        quats_gt=align_hemisphere(canonical_hemisphere(quats_gt), quats_init),
        root_t_gt=root_t_gt,
        rest_joints=skeleton.rest_joints,
        visible=vis[:, 0],
        clip=np.array(spec.clip),
        ground=floor_plane(main),
        K=local_cams[0].K,
        image_size=np.array([main.width, main.height]),
        phenotype=np.array([spec.phenotype.get(k, 0.5) for k in sorted(spec.phenotype)]),
    )


def marker_motion(clip_name: str, template: Template, rng: np.random.Generator, speed: float = 1.0) -> np.ndarray:
    """(T, 15, 4) an unpaired marker reference: the clip (mirrored at random, any heading, at
    ``speed``) retargeted onto ``template`` and seen from a random main camera, canonical
    hemisphere."""
    src = source_joints(clip_name, speed, 0.0, bool(rng.random() < 0.5), rng.uniform(0, 2 * np.pi), rng)
    motion = retarget(src, template.skeleton, FPS, name=clip_name)
    joints = template.skeleton.joints_from_quats(motion.quats, motion.root_t)
    main = camera_rig(rng, joints)[0]
    quats, _ = _to_main(motion.quats, motion.root_t, main)
    return canonical_hemisphere(quats)
