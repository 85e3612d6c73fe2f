"""``synth``: a scored test clip from any mocap file. The motion (a DeepMimic clip or a BVH
file, any naming the BVH loader knows, any frame rate) is resampled, retargeted onto an anny
body, filmed by one camera in front of the performance and rendered (references/render.py);
the truth is written beside the video, in the camera frame capture reports in.

    DIR/video.mp4        the main view (H.264-compatible mp4v, ``size`` px, ``fps``)
    DIR/truth.npz        joints3d_cam (T, 15, 3) m, OpenCV camera frame; joint_names; quats
                         (T, 15, 4) wxyz (root: body -> camera); root_t (T, 3); K (3, 3); fps;
                         phenotype (6,) with phenotype_names; rest_joints (15, 3); image_size;
                         source_frames (T,) fractional source frame of each frame; masks (T, h, w)
                         bool at silhouette.MASK_MAX_SIDE, with mask_scale
    DIR/intrinsics.txt   fx,fy,cx,cy - for ``capture --intrinsics``
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.io.truth import save_truth
from ..core.model.body import PHENOTYPES, anny_template
from ..core.model.camera import intrinsics_from_fov
from ..core.model.skeleton import JOINT_INDEX, JOINT_NAMES, quat_to_rotmat, rotmat_to_quat
from ..core.util.files import atomic_write_text
from ..core.util.progress import CancelFn, ProgressFn, check_cancel, no_progress
from . import augment
from .props import parse_stage, stage_motion
from .retarget import retarget
from .synthetic_takes import look_at


@dataclass
class SynthCamera:
    """The camera: ``distance`` (m, horizontal, from the performance's centre; None: far enough
    that the whole performance fills at most 80 % of the frame), ``height`` of the lens above
    the ground (m), horizontal ``fov`` (degrees) and the image ``size`` (width, height) px;
    ``pitch`` (degrees down at the performance's centre; None: from ``height``, which it then
    replaces) and ``roll`` (degrees about the view axis), so gravity need not be the image's -y."""

    distance: float | None = None
    height: float = 1.2
    fov: float = 60.0
    size: tuple[int, int] = (1280, 720)
    pitch: float | None = None
    roll: float = 0.0


@dataclass
class SynthOptions:
    """What ``synthesize`` films: frame rate, source frame slice 'A:B', the anny body's phenotype
    (sliders 0-1, the rest at 0.5), the camera, and the seed of the look (clothes, light,
    background, blur, noise)."""

    fps: float = 30.0
    frames: str | None = None
    body: dict[str, float] = field(default_factory=dict)
    camera: SynthCamera = field(default_factory=SynthCamera)
    seed: int = 0
    blur: bool = True
    noise: bool = True
    stage: str | None = None  # props.parse_stage: 'flat', 'drop:H', 'step-up:H'


def parse_body(text: str | None) -> dict[str, float]:
    """'gender=0.2,height=0.8' -> phenotype sliders (ValueError naming a bad one)."""
    out: dict[str, float] = {}
    for item in filter(None, (p.strip() for p in (text or "").split(","))):
        name, _, value = item.partition("=")
        name = name.strip()
        if name not in PHENOTYPES:
            raise ValueError(f"--body: unknown slider {name!r}; choose from {', '.join(PHENOTYPES)}")
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"--body: {name} needs a number, got {value!r}") from None
        if not 0.0 <= out[name] <= 1.0:
            raise ValueError(f"--body: {name} must be within 0-1, got {out[name]}")
    return out


def parse_camera(text: str | None, size: tuple[int, int] = (1280, 720)) -> SynthCamera:
    """'distance,height,fov[,pitch,roll]' (any may be empty: 'auto' or '') -> SynthCamera."""
    cam = SynthCamera(size=size)
    if not text:
        return cam
    parts = [p.strip() for p in text.split(",")]
    if len(parts) > 5:
        raise ValueError(f"--camera is distance,height,fov[,pitch,roll]; got {text!r}")
    names = ("distance", "height", "fov", "pitch", "roll")
    for name, value in zip(names, parts, strict=False):
        if value in ("", "auto"):
            continue
        try:
            setattr(cam, name, float(value))
        except ValueError:
            raise ValueError(f"--camera: {name} needs a number, got {value!r}") from None
    if cam.distance is not None and cam.distance <= 0.3:
        raise ValueError(f"--camera: the distance must be more than 0.3 m, got {cam.distance}")
    if not 1.0 <= cam.fov <= 170.0:
        raise ValueError(f"--camera: the fov must be within 1-170 degrees, got {cam.fov}")
    if cam.pitch is not None and not -60.0 <= cam.pitch <= 80.0:
        raise ValueError(f"--camera: the pitch must be within -60-80 degrees, got {cam.pitch}")
    if not -45.0 <= cam.roll <= 45.0:
        raise ValueError(f"--camera: the roll must be within -45-45 degrees, got {cam.roll}")
    return cam


def load_source(clip: str | None = None, bvh: str | Path | None = None) -> tuple[np.ndarray, np.ndarray, float, str]:
    """The source motion as capture joints (T, 15, 3) Y up, metres, their confidence (T, 15)
    (0: the source lacks the joint), its frame rate and a name (a mocap file's says how its
    joints were found: mocap_names.SkeletonMap.describe). ``bvh``: a BVH file, or a C3D marker
    file (references/c3d_markers.py)."""
    from .bvh import capture_joints_of, load_bvh
    from .mocap_names import skeleton_map

    if (clip is None) == (bvh is None):
        raise ValueError("give --clip NAME or --bvh FILE (one of them)")
    if clip is not None:
        from .deepmimic import clip_path, load_clip
        from .deepmimic import to_capture_joints as clip_joints

        if Path(clip).suffix or "/" in clip:  # a clip file
            c = load_clip(Path(clip))
        else:
            c = load_clip(clip_path(clip).stem.replace("humanoid3d_", ""))  # clip_path names the known clips
        joints = clip_joints(c)
        return joints, np.ones(joints.shape[:2]), c.fps, c.name
    path = Path(bvh)
    if not path.is_file():
        raise FileNotFoundError(f"mocap file {path}: no such file")
    if path.suffix.lower() == ".c3d":
        from .c3d_markers import c3d_capture_joints, load_c3d

        points = load_c3d(path)
        joints, conf, method = c3d_capture_joints(points, str(path))
        return joints, conf, points.fps, f"{path.stem} ({method})"
    motion = load_bvh(path)
    try:
        found = skeleton_map(motion.names, motion.parents, motion.rest)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    joints, conf = capture_joints_of(motion.positions, found)
    torso = (joints[:, JOINT_INDEX["neck"]] - joints[:, JOINT_INDEX["pelvis"]]).mean(0)
    if abs(torso[2]) > 2 * abs(torso[1]):  # a Z-up file (Blender's, 3ds Max's)
        motion = load_bvh(path, up="z")
        joints, conf = capture_joints_of(motion.positions, found)
    return joints, conf, motion.fps, f"{path.stem} ({found.describe()})"


def _slice(text: str | None, n: int) -> range:
    from ..core.detect.video import parse_frame_range

    try:
        frames = parse_frame_range(text, n)
    except ValueError:
        raise ValueError(f"--frames {text!r} selects none of the clip's {n} source frames: nothing to film") from None
    if len(frames) < 2:
        raise ValueError(f"--frames {text!r} leaves {len(frames)} source frame(s) of {n}: nothing to film")
    return frames


def _place_camera(joints_world: np.ndarray, root_rot0: np.ndarray, cam: SynthCamera, floor: float | None = None):
    """World -> camera R, t, and K: the camera in front of the performer's first facing
    direction, at ``cam.height`` over the ``floor`` (default: under the lowest ankles), looking
    at the performance's centre (or down at it by ``cam.pitch``), rolled by ``cam.roll``."""
    w, h = cam.size
    K = intrinsics_from_fov(w, h, cam.fov)
    centre = 0.5 * (joints_world.reshape(-1, 3).min(0) + joints_world.reshape(-1, 3).max(0))
    forward = root_rot0 @ np.array([0.0, 0.0, 1.0])  # the body's z axis: where it faces
    forward = np.array([forward[0], 0.0, forward[2]])
    length = np.linalg.norm(forward)
    forward = forward / length if length > 1e-6 else np.array([0.0, 0.0, 1.0])  # lying flat: face the default way
    distance = cam.distance
    if distance is None:  # fit the performance's extent into 80 % of the frame
        pts = joints_world.reshape(-1, 3) - centre
        side = np.cross([0.0, 1.0, 0.0], forward)
        half_w = np.abs(pts @ side).max() + 0.25
        half_h = np.abs(pts[:, 1]).max() + 0.25
        depth = np.abs(pts @ forward).max()
        fx, fy = K[0, 0], K[1, 1]
        distance = depth + max(half_w * fx / (0.4 * w), half_h * fy / (0.4 * h))
    position = centre + distance * forward
    # the ground: the lowest ankles, less an ankle's height above the floor
    ground = np.percentile(joints_world[:, [JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]], 1].min(1), 2) - 0.08
    position[1] = (ground if floor is None else floor) + cam.height
    if cam.pitch is not None:
        position[1] = centre[1] + distance * np.tan(np.radians(cam.pitch))
    R, t = look_at(position, centre)
    c, s = np.cos(np.radians(cam.roll)), np.sin(np.radians(cam.roll))
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return roll @ R, roll @ t, K


def synthesize(source: np.ndarray, confidence: np.ndarray, source_fps: float, options: SynthOptions,
               progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> Film:  # fmt: skip
    """Film ``source`` (T, 15, 3) Y-up joints with ``confidence`` (T, 15) at ``source_fps``:
    the retargeted motion and the camera are computed now (``Film.truth``); iterating the Film
    renders the frames."""
    return Film(source, confidence, source_fps, options, progress or no_progress, cancel)


class Film:
    """A synthesized take: ``truth`` (the truth.npz arrays), ``K``; iterate for (index, RGB
    frame (H, W, 3) uint8, person mask (H, W) bool)."""

    def __init__(self, source, confidence, source_fps, options: SynthOptions, progress, cancel):
        frames = _slice(options.frames, len(source))
        src = np.asarray(source, float)[frames.start : frames.stop : frames.step]
        conf = np.asarray(confidence, float)[frames.start : frames.stop : frames.step]
        speed = source_fps / frames.step / options.fps
        joints = augment.time_warp(src, speed=speed)
        T = len(joints)
        source_frames = frames.start + np.linspace(0.0, len(src) - 1, T) * frames.step
        conf = conf[np.clip(np.round(np.linspace(0, len(conf) - 1, T)).astype(int), 0, len(conf) - 1)]
        self.template = anny_template(**options.body)
        check_cancel(cancel)
        progress("retarget", 0, 1)
        motion = retarget(joints, self.template.skeleton, options.fps, conf, name="synth")
        progress("retarget", 1, 1)
        check_cancel(cancel)
        kind, box_height = parse_stage(options.stage)
        world_q, world_t, self.boxes, flight, levels = stage_motion(
            self.template.skeleton, motion.quats, motion.root_t, options.fps, kind, box_height
        )
        world = self.template.skeleton.joints_from_quats(world_q, world_t)
        R, t, K = _place_camera(world, quat_to_rotmat(world_q[0, 0]), options.camera, floor=levels[0])
        quats = world_q.copy()
        quats[:, 0] = rotmat_to_quat(R @ quat_to_rotmat(world_q[:, 0]))
        root_t = world_t @ R.T + t
        up = R @ np.array([0.0, 1.0, 0.0])
        n_src = len(source_frames)
        source_frames = np.interp(np.linspace(0, n_src - 1, len(quats)), np.arange(n_src), source_frames)
        self.quats, self.root_t, self.K = quats, root_t, K
        self.options, self.progress, self.cancel = options, progress, cancel
        self.truth = {
            "joints3d_cam": world @ R.T + t,
            "joint_names": np.array(JOINT_NAMES),
            "quats": quats,
            "root_t": root_t,
            "K": K,
            "fps": np.float64(options.fps),
            "phenotype": np.array([self.template.phenotype[n] for n in PHENOTYPES]),
            "phenotype_names": np.array(PHENOTYPES),
            "rest_joints": self.template.joints,
            "image_size": np.array(options.camera.size),
            "source_frames": source_frames,
            "camera_R": R,
            "camera_t": t,
            "gravity_cam": -up,  # unit, the camera frame
            "support_planes": np.array([np.concatenate([up, [-(up @ t + h)]]) for h in levels]),  # (K, 4) [n, d]
            "flight": flight,  # (T,) bool: the frames of a free fall
            "boxes": np.array([[b.low, b.high] for b in self.boxes]).reshape(-1, 2, 3),  # world Y up
        }

    def __iter__(self):
        from .render import PersonRenderer, random_appearance

        rng = np.random.default_rng(self.options.seed)
        look = random_appearance(rng, blur=self.options.blur, noise=self.options.noise)
        R, t = self.truth["camera_R"], self.truth["camera_t"]
        props = [(v @ R.T + t, f) for v, f in (b.mesh() for b in self.boxes)]
        renderer = PersonRenderer(self.template, self.K, self.options.camera.size, look, self.options.seed, props)
        self.truth["appearance"] = np.array(json.dumps({"background": look.background, "blur": look.blur,
                                                        "noise": look.noise, "ambient": look.ambient}))  # fmt: skip
        T = len(self.quats)
        self.progress("render", 0, T)
        for i in range(T):
            check_cancel(self.cancel)
            vertices = self.template.skin(self.quats[i], self.root_t[i])
            image, mask = renderer.render(vertices)
            yield i, image, mask
            self.progress("render", i + 1, T)


def write_synth(film: Film, out: str | Path) -> dict[str, Path]:
    """Render ``film`` into ``out``: video.mp4, truth.npz, intrinsics.txt (each appears whole,
    truth.npz last)."""
    frames = ((image, mask) for _, image, mask in film)
    return write_take(out, frames, film.options.fps, film.options.camera.size, film.K, film.truth)


def write_take(
    out: str | Path, frames, fps: float, size: tuple[int, int], K: np.ndarray, truth: dict
) -> dict[str, Path]:
    """A synth folder from rendered ``frames`` ((RGB (h, w, 3) uint8, person mask (h, w) bool)
    of ``size`` (w, h)) at ``fps``: video.mp4, intrinsics.txt of ``K``, and truth.npz of
    ``truth`` (read after the frames, which may add to it) with the masks; each appears whole,
    truth.npz last."""
    import cv2

    from ..core.detect.silhouette import mask_shape
    from ..core.render.overlay import VideoWriter

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (mh, mw), scale = mask_shape(size)
    masks = []
    writer = VideoWriter(out / "video.mp4", fps, size)
    try:
        for image, mask in frames:
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            masks.append(cv2.resize(mask.astype(np.uint8), (mw, mh), interpolation=cv2.INTER_AREA) > 0)
        writer.close(keep=True)
    except BaseException:
        writer.close(keep=False)
        raise
    atomic_write_text(out / "intrinsics.txt", f"{K[0, 0]:.6f},{K[1, 1]:.6f},{K[0, 2]:.6f},{K[1, 2]:.6f}\n")
    save_truth(out / "truth.npz", truth, np.stack(masks), scale)
    return {"video": out / "video.mp4", "truth": out / "truth.npz", "intrinsics": out / "intrinsics.txt"}
