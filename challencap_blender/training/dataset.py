"""The training and held-out sets of synthetic takes (takes.py), built reproducibly from a seed.

Split: whole clips and whole body shapes. HELD_OUT_CLIPS (backflip, cartwheel, roll, spinkick)
and TEST_BODIES never appear in training, neither as takes nor as marker references; training
uses the other eleven DeepMimic clips on TRAIN_BODIES (drawn from the seed, kept away from the
test bodies' slider corners).

A set is stored as one .npz: every take's arrays concatenated along time, with ``offsets``
(n + 1,) marking where each take starts; ``markers`` likewise for the marker references.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..core.detect.observations import Observations
from ..core.model.body import PHENOTYPES as PHENOTYPE_ORDER
from ..core.util.files import atomic_write
from ..core.util.schema import OptionGroup, option
from ..references.deepmimic import CLIPS

HELD_OUT_CLIPS = ("backflip", "cartwheel", "roll", "spinkick")
TRAIN_CLIPS = tuple(c for c in CLIPS if c not in HELD_OUT_CLIPS)
#: body shapes of the held-out set: a tall heavy man, a short slim woman, an older muscular body
TEST_BODIES = (
    dict(gender=1.0, age=0.5, muscle=0.5, weight=0.85, height=0.95, proportions=0.5),
    dict(gender=0.0, age=0.4, muscle=0.3, weight=0.15, height=0.05, proportions=0.5),
    dict(gender=0.7, age=0.9, muscle=0.9, weight=0.6, height=0.5, proportions=0.3),
)
TAKE_KEYS = ("quats_init", "conf", "root_t_init", "quats_sv", "root_t_sv", "quats_gt", "root_t_gt", "visible")
#: kept too where the takes have them (rendered takes): what the confidence model sees and the truth
DETECTOR_KEYS = ("visibility", "features", "keypoints", "joints2d", "world")


@dataclass
class DataConfig(OptionGroup):
    """How many takes, and their augmentation ranges."""

    seed: int = option(0, help="seed of the bodies, takes and augmentations", min=0)
    train_bodies: int = option(8, help="training bodies: the default body and draws from the seed", min=1)
    takes_per_clip: int = option(40, help="training takes per training clip", min=0)
    test_takes_per_clip_body: int = option(2, help="held-out takes per (held-out clip, test body)", min=0)
    markers_per_clip: int = option(8, help="unpaired marker references per training clip", min=0)
    speed: tuple[float, float] = option((0.6, 1.4), help="playback speed range of the takes", min=0.01)
    wobble: float = option(0.3, help="the camera's wobble (augment.py)", min=0.0)
    perturb_sigma: float = option(0.08, help="the initial fit's perturbation, rad", min=0.0)
    tumble_share: float = option(0.5, help="training takes whose body also tumbles (augment.tumble)", min=0.0, max=1.0)
    tumble_rate: float = option(0.15, help="the tumbling takes' max angular speed, rad/frame", min=0.0)
    random_takes: int = option(
        120, help="extra training takes of random spline motions (takes.random_performance)", min=0
    )
    splice_takes: int = option(
        0, help="extra training takes of one training clip running into another (augment.splice)", min=0
    )
    blend_takes: int = option(0, help="extra training takes of two training clips at once (augment.blend)", min=0)
    held_out_clip_takes: int = option(
        0,
        help="extra training takes of each held-out clip (backflip, cartwheel, roll, spinkick) on the training "
        "bodies, so the prior has seen the moves (the shipped weights); the test bodies stay held out, and the "
        "held-out benchmark's own weights keep 0",
        min=0,
    )
    detector: str = option(
        "render",
        help="the main view's detections: 'render' (rendered, seen by the real detector) or 'model' (the detector "
        "error model: fast, but far kinder than mediapipe on acrobatics)",
        choices=("render", "model"),
    )
    confidence: str = option(
        "calibrated",
        help="the rendered takes' confidence: 'calibrated' (core.detect.confidence's model) or 'visibility' "
        "(BlazePose's score); the error model's takes always have its simulated visibility",
        choices=("calibrated", "visibility"),
    )

    def key(self) -> str:
        """A short hash naming the sets this config builds (plus the detector model's, for
        rendered takes the tracking's version, and for calibrated rendered takes the confidence
        model's)."""
        from ..core.detect.confidence import CONFIDENCE_MODEL
        from ..core.detect.keypoints import TRACKING_VERSION
        from ..references.synthetic_takes import load_detector_model

        fields = asdict(self)
        extra = ""
        if self.detector == "model":  # the sets built before these choices existed keep their name
            del fields["detector"]
        for name in ("splice_takes", "blend_takes", "held_out_clip_takes"):
            if not fields[name]:
                del fields[name]
        if self.detector != "render" or self.confidence == "visibility":
            del fields["confidence"]
        else:
            extra = hashlib.sha1(CONFIDENCE_MODEL.read_bytes()).hexdigest()
        if self.detector == "render":
            extra += TRACKING_VERSION
        blob = json.dumps(fields, sort_keys=True) + json.dumps(load_detector_model().to_dict(), sort_keys=True) + extra
        return hashlib.sha1(blob.encode()).hexdigest()[:10]


def train_bodies(config: DataConfig) -> list[dict[str, float]]:
    """Phenotype sliders of the training bodies: the default body, then draws from the seed
    within [0.2, 0.8] (the test bodies sit at the ranges' corners)."""
    rng = np.random.default_rng(config.seed + 1000)
    keys = ("gender", "age", "muscle", "weight", "height", "proportions")
    bodies = [dict.fromkeys(keys, 0.5)]
    while len(bodies) < config.train_bodies:
        bodies.append({k: float(rng.uniform(0.2, 0.8)) if k != "gender" else float(rng.uniform(0, 1)) for k in keys})
    return bodies


def take_specs(split: str, config: DataConfig):
    """[(SyntheticTakeSpec, phenotype)] for 'train' or 'test': the clips' takes, then (training) the
    random-motion takes. The clips' takes do not depend on how many random ones follow, so
    changing ``random_takes`` keeps them (and their cached synthesis) as they were."""
    specs = _specs(split, config, random_takes=0)
    if split == "train" and config.random_takes:
        specs += _specs(split, config, config.random_takes)[-config.random_takes :]
    if split == "train" and (config.splice_takes or config.blend_takes):
        specs += _two_clip_specs(config)
    if split == "train" and config.held_out_clip_takes:
        specs += _held_out_clip_specs(config)
    return specs


def _held_out_clip_specs(config: DataConfig):
    """The held-out clips' training takes (held_out_clip_takes of each, on the training bodies),
    drawn from their own seed so the other takes stay as they were, augmented like the others
    (mirror, heading, speed, tumble)."""
    rng = np.random.default_rng(config.seed + 4)
    bodies = train_bodies(config)
    plan = [(clip, bodies[int(rng.integers(len(bodies)))]) for clip in HELD_OUT_CLIPS
            for _ in range(config.held_out_clip_takes)]  # fmt: skip
    return [(_spec(clip, body, rng, config, True), body) for clip, body in plan]


def _two_clip_specs(config: DataConfig):
    """The splice and blend takes: two distinct training clips each, drawn from their own seed
    (so the other takes stay as they were), augmented like the clips' takes."""
    rng = np.random.default_rng(config.seed + 3)
    bodies = train_bodies(config)
    plan = [("splice", n) for n in range(config.splice_takes)] + [("blend", n) for n in range(config.blend_takes)]
    specs = []
    for kind, _ in plan:
        first, second = rng.choice(len(TRAIN_CLIPS), 2, replace=False)
        body = bodies[int(rng.integers(len(bodies)))]
        specs.append((_spec(f"{kind}:{TRAIN_CLIPS[first]}:{TRAIN_CLIPS[second]}", body, rng, config, True), body))
    return specs


def _spec(clip: str, body: dict, rng: np.random.Generator, config: DataConfig, train: bool):
    """One take's spec, its augmentation drawn from ``rng`` in _specs' order."""
    from ..references.synthetic_takes import SyntheticTakeSpec

    tumbles = train and rng.random() < config.tumble_share
    return SyntheticTakeSpec(
        clip=clip,
        seed=int(rng.integers(2**31)),
        mirror=bool(rng.random() < 0.5),
        heading=float(rng.uniform(0, 2 * np.pi)),
        speed=float(rng.uniform(*config.speed)),
        wobble=config.wobble,
        perturb_sigma=config.perturb_sigma,
        tumble=config.tumble_rate if tumbles else 0.0,
        phenotype=body,
    )


def _specs(split: str, config: DataConfig, random_takes: int):
    from ..references.synthetic_takes import RANDOM_CLIP

    rng = np.random.default_rng(config.seed + (0 if split == "train" else 1))
    if split == "train":
        bodies = train_bodies(config)
        plan = [
            (clip, bodies[int(rng.integers(len(bodies)))]) for clip in TRAIN_CLIPS for _ in range(config.takes_per_clip)
        ]
        plan += [(RANDOM_CLIP, bodies[int(rng.integers(len(bodies)))]) for _ in range(random_takes)]
    elif split == "test":
        plan = [
            (clip, body)
            for clip in HELD_OUT_CLIPS
            for body in TEST_BODIES
            for _ in range(config.test_takes_per_clip_body)
        ]
    else:
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    return [(_spec(clip, body, rng, config, split == "train"), body) for clip, body in plan]


_TEMPLATES: dict = {}


def _template(phenotype: dict[str, float]):
    from ..core.model.body import anny_template

    key = tuple(sorted(phenotype.items()))
    if key not in _TEMPLATES:
        _TEMPLATES[key] = anny_template(**phenotype)
    return _TEMPLATES[key]


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _take_or_skip(spec, body, detector: str, confidence: str = "calibrated", silhouettes: bool = False):
    """One take (a dict), or None (with a warning naming it) where the real detector found
    nobody to fit (detector 'render')."""
    from ..references.synthetic_takes import NobodyDetectedError, load_detector_model, make_synthetic_take

    try:
        return make_synthetic_take(
            spec, _template(body), load_detector_model(), silhouettes=silhouettes, detector=detector,
            confidence=confidence,
        )  # fmt: skip
    except NobodyDetectedError as exc:
        warnings.warn(f"skipped: {exc}", stacklevel=1)
        return None


def _make_take(args):
    return _take_or_skip(*args)


def _make_video_take(args):
    body = args[1]
    take = _take_or_skip(*args, silhouettes=True)
    if take is not None:
        take["phenotype"] = np.array([body.get(k, 0.5) for k in PHENOTYPE_ORDER])
    return take


def _make_marker(args):
    from ..references.synthetic_takes import marker_motion

    clip, body, seed, speed = args
    return marker_motion(clip, _template(body), np.random.default_rng(seed), speed)


@dataclass
class TakeSet:
    """Takes concatenated along time (see module docstring)."""

    arrays: dict[str, np.ndarray]
    offsets: np.ndarray
    clips: list[str]
    rest_joints: np.ndarray  # (n, 15, 3)
    markers: np.ndarray = field(default_factory=lambda: np.zeros((0, 15, 4)))
    marker_offsets: np.ndarray = field(default_factory=lambda: np.zeros(1, int))

    def __len__(self) -> int:
        return len(self.clips)

    def take(self, i: int) -> dict[str, np.ndarray]:
        a, b = self.offsets[i], self.offsets[i + 1]
        out = {k: v[a:b] for k, v in self.arrays.items()}
        out["rest_joints"] = self.rest_joints[i]
        out["clip"] = self.clips[i]
        return out

    def without_clips(self, clips: tuple[str, ...] | list[str]) -> TakeSet:
        """These takes less those of ``clips`` (the marker references stay)."""
        left_out = set(clips)
        keep = [i for i, c in enumerate(self.clips) if c not in left_out]
        if len(keep) == len(self):
            return self
        if not keep:
            raise ValueError(f"leaving out {sorted(left_out)} leaves no training take")
        rows = np.concatenate([np.arange(self.offsets[i], self.offsets[i + 1]) for i in keep])
        lengths = np.diff(self.offsets)[keep]
        return TakeSet(
            {k: v[rows] for k, v in self.arrays.items()},
            np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            [self.clips[i] for i in keep],
            self.rest_joints[keep],
            self.markers,
            self.marker_offsets,
        )

    def windows(self, length: int) -> np.ndarray:
        """(N, 2) [take, start] of every window of ``length`` frames inside one take."""
        rows = [(i, s) for i in range(len(self)) for s in range(self.offsets[i + 1] - self.offsets[i] - length + 1)]
        return np.array(rows, dtype=np.int64).reshape(-1, 2)

    def marker_windows(self, length: int) -> np.ndarray:
        """(N,) global start frames of every marker window of ``length`` frames."""
        o = self.marker_offsets
        return np.concatenate(
            [np.arange(o[i], o[i + 1] - length + 1) for i in range(len(o) - 1)] + [np.zeros(0, np.int64)]
        ).astype(np.int64)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        with atomic_write(path) as tmp:
            np.savez_compressed(
                tmp,
                offsets=self.offsets,
                clips=np.array(self.clips),
                rest_joints=self.rest_joints,
                markers=self.markers,
                marker_offsets=self.marker_offsets,
                **self.arrays,
            )
        return path

    @classmethod
    def load(cls, path: str | Path) -> TakeSet:
        with np.load(path, allow_pickle=False) as d:
            return cls(
                {k: d[k] for k in TAKE_KEYS + DETECTOR_KEYS if k in d.files},
                d["offsets"],
                d["clips"].tolist(),
                d["rest_joints"],
                d["markers"],
                d["marker_offsets"],
            )


def build_split(
    split: str, config: DataConfig, workers: int = 2, progress: Callable[[int, int], None] | None = None
) -> TakeSet:
    """Synthesize every take of ``split`` (and, for 'train', the marker references)."""
    specs = take_specs(split, config)
    jobs_markers = []
    if split == "train":
        rng = np.random.default_rng(config.seed + 2)
        bodies = train_bodies(config)
        jobs_markers = [
            (clip, bodies[int(rng.integers(len(bodies)))], int(rng.integers(2**31)), float(rng.uniform(*config.speed)))
            for clip in TRAIN_CLIPS
            for _ in range(config.markers_per_clip)
        ]
    total = len(specs) + len(jobs_markers)
    done = 0
    takes, markers = [], []
    import multiprocessing as mp

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_init_worker) as pool:
        for take in pool.map(_make_take, [(s, b, config.detector, config.confidence) for s, b in specs], chunksize=2):
            if take is not None:  # None: the real detector found nobody (a warning says which)
                takes.append(take)
            done += 1
            if progress:
                progress(done, total)
        for m in pool.map(_make_marker, jobs_markers, chunksize=2):
            markers.append(m)
            done += 1
            if progress:
                progress(done, total)
    lengths = [len(t["quats_init"]) for t in takes]
    mlen = [len(m) for m in markers]
    return TakeSet(
        {k: np.concatenate([t[k] for t in takes]) for k in TAKE_KEYS + DETECTOR_KEYS if k in takes[0]},
        np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        [str(t["clip"]) for t in takes],
        np.stack([t["rest_joints"] for t in takes]),
        np.concatenate(markers) if markers else np.zeros((0, 15, 4)),
        np.concatenate([[0], np.cumsum(mlen)]).astype(np.int64),
    )


def load_or_build_video_takes(split: str, config: DataConfig, workers: int = 2, every: int = 1) -> list[dict]:
    """The takes of ``split`` with what the robust optimization needs besides the motion maps:
    the main view's keypoints and true silhouettes (references.synthetic_takes.make_synthetic_take), and the body's
    phenotype (``anny_template(**dict(zip(PHENOTYPE_ORDER, take['phenotype'])))`` rebuilds it).
    Synthesized again from the same seeds (the motion maps equal the cached set's), cached;
    ``every`` k-th take only (e.g. a tuning subset of the training takes)."""
    # v2: masks from the z-buffer rasterizer (v1's had even-odd holes); v3: + mediapipe's 33
    # landmarks and the floor plane
    path = cache_dir() / f"{split}-video-v3{'' if every == 1 else f'-every{every}'}-{config.key()}.npz"
    if path.exists():
        with np.load(path) as d:
            n = int(d["count"])
            return [{k[len(f"{i}/") :]: d[k] for k in d.files if k.startswith(f"{i}/")} for i in range(n)]
    import multiprocessing as mp

    specs = take_specs(split, config)[::every]
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_init_worker) as pool:
        takes = [
            t
            for t in pool.map(_make_video_take, [(s, b, config.detector, config.confidence) for s, b in specs])
            if t is not None
        ]
    with atomic_write(path) as tmp:
        np.savez_compressed(tmp, count=len(takes), **{f"{i}/{k}": v for i, t in enumerate(takes) for k, v in t.items()})
    return takes


#: the main camera's principal point (references.synthetic_takes.camera_rig: always portrait)
_MAIN_CENTRE = np.array([540.0, 960.0])


def main_intrinsics(take: dict) -> np.ndarray:
    """The main camera's K (3, 3) of a stored take, which keeps no camera: its focal length is the
    least-squares one projecting the true joints (camera frame) onto ``joints2d`` (exact, the
    truth is noise-free), about the portrait principal point."""
    from ..core.model.skeleton import Skeleton

    joints = Skeleton(take["rest_joints"]).joints_from_quats(take["quats_gt"], take["root_t_gt"])
    ray = joints[..., :2] / joints[..., 2:]
    f = float((ray * (take["joints2d"] - _MAIN_CENTRE)).sum() / (ray**2).sum())
    return np.array([[f, 0, _MAIN_CENTRE[0]], [0, f, _MAIN_CENTRE[1]], [0, 0, 1]])


_DEFAULT_BODY: dict = {}


def _capture_fit(take: dict) -> tuple[np.ndarray, np.ndarray]:
    """One take's initial fit as capture does it (see capture_initial_fits)."""
    from ..core.fit.monocular import fit_monocular
    from ..core.hybridnet.network import canonical_hemisphere
    from ..core.model.body import anny_template
    from ..core.model.landmarks import keypoint_offsets

    if not _DEFAULT_BODY:
        body = anny_template()
        _DEFAULT_BODY.update(skeleton=body.skeleton, offsets=keypoint_offsets(body))
    sk = _DEFAULT_BODY["skeleton"]
    fit = fit_monocular(
        sk,
        main_intrinsics(take),
        Observations(take["keypoints"], take["conf"], world=take["world"]),
        keypoint_offsets=_DEFAULT_BODY["offsets"],
    )
    return canonical_hemisphere(fit.quats(sk)), fit.root_t


def capture_initial_fits(data: TakeSet, cache: Path | None = None, workers: int = 2) -> TakeSet:
    """The set with every take's initial fit (quats_init, root_t_init) redone as capture does it:
    on the default body (anny's average; capture fits the performer's proportions only after
    HybridNet), with the detector's keypoint definitions (core.model.landmarks.keypoint_offsets) and
    BlazePose's world landmarks voting (core.fit.monocular FitOptions' defaults), so that HybridNet trains
    on the motion maps it will be given. The takes were built with a plainer fit on their true
    body. Needs rendered takes with ``world``; cached in ``cache`` (.npz) when given; ``workers``
    processes (1: this one)."""
    if "world" not in data.arrays:
        raise ValueError("capture's initial fit needs takes with BlazePose's world landmarks ('world')")
    if cache is not None and cache.exists():
        with np.load(cache) as d:
            if len(d["quats_init"]) == len(data.arrays["quats_init"]):
                return _with_init(data, d["quats_init"], d["root_t_init"])
    import multiprocessing as mp

    takes = [{k: data.take(i)[k] for k in ("keypoints", "conf", "world", "rest_joints", "quats_gt", "root_t_gt",
                                          "joints2d")} for i in range(len(data))]  # fmt: skip
    if workers <= 1:
        fits = [_capture_fit(t) for t in takes]
    else:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker) as pool:
            fits = list(pool.map(_capture_fit, takes, chunksize=4))
    quats = np.concatenate([q for q, _ in fits])
    root_t = np.concatenate([t for _, t in fits])
    if cache is not None:
        with atomic_write(cache) as tmp:
            np.savez_compressed(tmp, quats_init=quats, root_t_init=root_t)
    return _with_init(data, quats, root_t)


def _with_init(data: TakeSet, quats: np.ndarray, root_t: np.ndarray) -> TakeSet:
    arrays = {**data.arrays, "quats_init": quats, "root_t_init": root_t}
    return TakeSet(arrays, data.offsets, data.clips, data.rest_joints, data.markers, data.marker_offsets)


def cache_dir() -> Path:
    """Where rendered training takes are cached."""
    from ..core.util.paths import cache_root

    return cache_root() / "takes"


def load_or_build(
    split: str, config: DataConfig, workers: int = 2, progress: Callable[[int, int], None] | None = None
) -> TakeSet:
    """The cached set for ``config`` (keyed by its hash), built on first use."""
    path = cache_dir() / f"{split}-{config.key()}.npz"
    if path.exists():
        return TakeSet.load(path)
    data = build_split(split, config, workers, progress)
    data.save(path)
    return data
