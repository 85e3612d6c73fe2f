"""Training HybridNet (paper Sec. 4.1) on the synthetic takes: G supervised by the sparse-view
fits (L_sv) and, adversarially, by the unpaired marker references (L_adv, L_D).

Adam, lr 1e-3 for G and 1e-2 for D, both decayed by 0.1 for the last fifth of the epochs; batches
of 32 fixed-length windows; fixed seeds; a checkpoint after every epoch (``--resume`` picks it
up); the configuration is a TOML file (training/configs/hybridnet.toml) with [data], [model], [train].
"""

from __future__ import annotations

import os
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..core.hybridnet.network import (
    WEIGHTS_FORMAT,
    HybridGenerator,
    MotionDiscriminator,
    no_world_map,
    normalize_quats,
    roll_camera,
    world_map,
)
from ..core.model.skeleton import NUM_JOINTS, Skeleton
from ..core.util.files import atomic_write
from ..core.util.progress import TerminalProgress
from .dataset import DataConfig, TakeSet, cache_dir, capture_initial_fits, load_or_build
from .losses import discriminator_loss, generator_loss, sparse_view_loss

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "hybridnet.toml"


@dataclass
class ModelConfig:
    global_channels: int = 96
    joint_channels: int = 24
    hidden: int = 192
    attention_pooling: bool = True
    dropout: float = 0.1
    discriminator_hidden: int = 128
    #: a second input map beside Q_init and C: the skeleton posed along mediapipe's world
    #: landmarks (core.hybridnet.world_map); needs takes with ``world`` (rendered takes)
    world_input: bool = True


@dataclass
class TrainConfig:
    seed: int = 0
    epochs: int = 30
    iterations_per_epoch: int = 100
    batch: int = 32
    window: int = 32  # frames per training window (inference blends windows of this length)
    lr_generator: float = 1e-3
    lr_discriminator: float = 1e-2
    lr_decay: float = 0.1  # applied for the last fifth of the epochs
    use_sv: bool = True
    use_adv: bool = True
    roll_share: float = 0.5  # windows whose camera is rolled about its optical axis (see _roll)
    threads: int = 0  # torch CPU threads (0: torch's default)
    #: the motion maps G learns to correct: 'capture' redoes each take's initial fit as capture
    #: does (dataset.capture_initial_fits: default body, the detector's keypoint definitions,
    #: the world landmarks' votes; needs rendered takes), 'stored' keeps the takes' own
    init_fit: str = "stored"
    #: windows whose world map is blanked (validity 0, rest pose), so G does not lean on
    #: landmarks that are often wrong and copes without them
    world_dropout: float = 0.0


@dataclass
class Config:
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        def build(kind, values):
            known = {f.name for f in fields(kind)}
            unknown = set(values) - known
            if unknown:
                raise ValueError(f"unknown {kind.__name__} settings: {', '.join(sorted(unknown))}")
            return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})

        unknown = set(d) - {"data", "model", "train"}
        if unknown:
            raise ValueError(f"unknown config sections: {', '.join(sorted(unknown))} (expected data, model, train)")
        return cls(
            build(DataConfig, d.get("data", {})),
            build(ModelConfig, d.get("model", {})),
            build(TrainConfig, d.get("train", {})),
        )


def load_config(path: str | Path = DEFAULT_CONFIG, **overrides) -> Config:
    """Read a TOML config; ``overrides`` like ``train={"use_adv": False}`` replace settings."""
    d = tomllib.loads(Path(path).read_text())
    for section, values in overrides.items():
        d.setdefault(section, {}).update(values)
    return Config.from_dict(d)


def build_generator(model: ModelConfig) -> HybridGenerator:
    return HybridGenerator(
        model.global_channels,
        model.joint_channels,
        model.hidden,
        model.attention_pooling,
        model.dropout,
        model.world_input,
    )


class _Batches:
    """Random fixed-length windows of the training takes and the marker references (and, with
    ``world``, of the takes' world maps: core.hybridnet.world_map on each take's skeleton)."""

    def __init__(self, data: TakeSet, window: int, rng: np.random.Generator, world: bool = False, skeleton=None):
        self.rng = rng
        rows = data.windows(window)
        if not len(rows):
            raise ValueError(f"no training take is {window} frames long")
        self.start = data.offsets[rows[:, 0]] + rows[:, 1]  # global first frame of every window
        self.mwin = data.marker_windows(window)
        f32 = lambda a: torch.as_tensor(a.reshape(len(a), -1), dtype=torch.float32)  # noqa: E731
        self.q_init, self.conf = f32(data.arrays["quats_init"]), f32(data.arrays["conf"])
        self.q_sv = f32(data.arrays["quats_sv"])
        self.q_w = self.v_w = None
        if world:
            if "world" not in data.arrays:
                raise ValueError(
                    "world_input needs takes with mediapipe's world landmarks ('world'): rendered takes "
                    "(detector = 'render') built since they were kept; delete the cached set to build it again"
                )
            maps = [
                world_map(
                    skeleton or Skeleton(data.rest_joints[i]),
                    data.arrays["world"][data.offsets[i] : data.offsets[i + 1]],
                )
                for i in range(len(data))
            ]
            self.q_w = f32(np.concatenate([m[0] for m in maps]))
            self.v_w = f32(np.concatenate([m[1] for m in maps]))
        self.q_mb = f32(data.markers) if len(data.markers) else None
        self.idx = torch.arange(window)

    def sample(self, batch: int, roll_share: float = 0.0, world_dropout: float = 0.0):
        s = torch.as_tensor(self.start[self.rng.integers(len(self.start), size=batch)])[:, None] + self.idx
        roll = self._roll_angles(batch, roll_share)
        out = [_roll(self.q_init[s], roll), self.conf[s], _roll(self.q_sv[s], roll)]
        if self.q_mb is not None and len(self.mwin):
            m = torch.as_tensor(self.mwin[self.rng.integers(len(self.mwin), size=batch)])[:, None] + self.idx
            out.append(_roll(self.q_mb[m], self._roll_angles(batch, roll_share)))
        else:
            out.append(None)
        if self.q_w is not None:  # the same camera roll as the motion map: it is a camera-frame map too
            q_w, v_w = _roll(self.q_w[s], roll), self.v_w[s].clone()
            blank = torch.as_tensor(self.rng.random(batch) < world_dropout)
            if blank.any():
                q_w = q_w.clone()
                q_w[blank] = no_world_map(q_w[blank])[0]
                v_w[blank] = 0.0
            out += [q_w, v_w]
        else:
            out += [None, None]
        return out

    def _roll_angles(self, batch: int, share: float) -> torch.Tensor:
        angles = self.rng.uniform(-np.pi, np.pi, batch) * (self.rng.random(batch) < share)
        return torch.as_tensor(angles, dtype=torch.float32)


def _roll(motion_map: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """Roll the camera of each window (B, W, 60) by ``angles`` (B,) radians about its optical
    axis (core.hybridnet.roll_camera). A monocular fit's errors (depth along the optical axis)
    roll with the camera, so this is an exact symmetry of the problem; it shows the network
    bodies at every in-image angle, as a cartwheel seen from the front."""
    if not torch.any(angles != 0):
        return motion_map
    B, W, _ = motion_map.shape
    q = roll_camera(
        motion_map.detach().cpu().numpy().reshape(B, W, NUM_JOINTS, 4), angles.detach().cpu().numpy()[:, None]
    )
    return torch.as_tensor(q.reshape(B, W, -1), dtype=motion_map.dtype)


def train(
    config: Config,
    out: str | Path,
    device: str = "cpu",
    resume: bool = False,
    data: TakeSet | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
    cache_init_fits: bool = False,
    ddp: int = 1,
) -> Path:
    """Train G (and D when ``use_adv``) and write the generator to ``out`` (.pt): its weights,
    the config, and the training log. Checkpoints go next to it (``out`` + '.ckpt'). With
    ``init_fit = 'capture'`` the takes' initial fits are redone first, and cached next to the
    takes where the set is the config's own (``data`` None, or ``cache_init_fits``).

    ``ddp`` > 1 trains in that many processes with torch DistributedDataParallel (gloo on CPU,
    NCCL on CUDA, one GPU per process): every process draws the same global batch of
    ``batch`` windows and trains on its share (``batch`` must divide by ``ddp``), the gradients
    are averaged, so a step is one process's step on the whole batch, but for the dropout
    masks, drawn apart, and on CPU G's BatchNorm statistics, taken over each process's share
    (on CUDA SyncBatchNorm takes them over the whole batch). Process 0 logs (to stderr),
    checkpoints and writes ``out``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tc = config.train
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda: no CUDA device is available to torch")
    if ddp < 1 or tc.batch % ddp:
        raise ValueError(f"--ddp {ddp}: the batch of {tc.batch} windows must divide into {ddp} equal shares")
    if device == "cuda" and ddp > torch.cuda.device_count():
        raise RuntimeError(f"--ddp {ddp} on CUDA needs {ddp} GPUs; torch sees {torch.cuda.device_count()}")
    from_cache = data is None or cache_init_fits
    if data is None:
        bar = TerminalProgress(enabled=progress)
        data = load_or_build("train", config.data, progress=bar.stage("takes"))
        bar.close()
    skeleton = None
    if tc.init_fit == "capture":
        data = capture_initial_fits(data, _init_cache(config) if from_cache else None, workers=max(1, tc.threads or 2))
        from ..core.model.body import anny_template

        skeleton = anny_template().skeleton  # capture's initial fit and HybridNet run on the default body
    elif tc.init_fit != "stored":
        raise ValueError(f"init_fit must be 'capture' or 'stored', got {tc.init_fit!r}")
    if ddp == 1:
        _train_process(0, 1, "", config, out, device, resume, data, skeleton, progress, log)
        return out
    import socket

    import torch.multiprocessing as tmp

    with socket.socket() as sock:  # a free port for the processes' rendezvous
        sock.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{sock.getsockname()[1]}"
    args = (ddp, address, config, out, device, resume, data, skeleton, progress, None)
    tmp.start_processes(_train_process, args=args, nprocs=ddp, start_method="spawn")
    return out


def _train_process(rank, world, address, config, out, device, resume, data, skeleton, progress, log) -> None:
    """train's loop in process ``rank`` of ``world`` (1: this process alone, no process group)."""
    from tqdm import tqdm

    tc = config.train
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    threads = tc.threads
    if world > 1:
        backend = "nccl" if device == "cuda" else "gloo"
        torch.distributed.init_process_group(backend, init_method=address, rank=rank, world_size=world)
        if device == "cuda":
            torch.cuda.set_device(rank)
            device = f"cuda:{rank}"
        threads = threads or max(1, (os.cpu_count() or 1) // world)  # the cores shared out
    if threads:
        torch.set_num_threads(threads)
    try:
        _train_loop(rank, world, config, out, device, resume, data, skeleton, progress and rank == 0, log, tqdm)
    finally:
        if world > 1:
            torch.distributed.destroy_process_group()


def _train_loop(rank, world, config, out, device, resume, data, skeleton, progress, log, tqdm) -> None:
    tc = config.train
    torch.manual_seed(tc.seed)  # the same G and D on every process
    rng = np.random.default_rng(tc.seed)  # the same global batches on every process
    batches = _Batches(data, tc.window, rng, world=config.model.world_input, skeleton=skeleton)
    if tc.use_adv and batches.q_mb is None:
        raise ValueError("adversarial training needs marker references in the training set")
    G = build_generator(config.model).to(device)
    D = MotionDiscriminator(config.model.discriminator_hidden).to(device)
    opt_g = torch.optim.Adam(G.parameters(), lr=tc.lr_generator)
    opt_d = torch.optim.Adam(D.parameters(), lr=tc.lr_discriminator)
    ckpt = out.with_name(out.name + ".ckpt")
    start_epoch, history = 0, []
    if resume and ckpt.exists():
        state = torch.load(ckpt, map_location=device, weights_only=False)
        G.load_state_dict(state["generator"])
        D.load_state_dict(state["discriminator"])
        opt_g.load_state_dict(state["opt_g"])
        opt_d.load_state_dict(state["opt_d"])
        start_epoch, history = state["epoch"], state["history"]
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        if rank == 0:
            log(f"resumed from {ckpt} after epoch {start_epoch}")
    D_plain = D  # G's adversarial term: D's weights take no step from it, so no gradient exchange
    share = slice(rank * tc.batch // world, (rank + 1) * tc.batch // world)
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        torch.manual_seed(tc.seed + 1 + rank + 1000 * start_epoch)  # each process its own dropout masks
        if device.startswith("cuda"):  # batch statistics over the whole batch (SyncBatchNorm needs a GPU)
            G = torch.nn.SyncBatchNorm.convert_sync_batchnorm(G)
        G, D = DistributedDataParallel(G), DistributedDataParallel(D)
    decay_from = int(np.ceil(0.8 * tc.epochs))
    tick = time.perf_counter()
    bar = tqdm(
        total=tc.epochs * tc.iterations_per_epoch,
        initial=start_epoch * tc.iterations_per_epoch,
        desc="train",
        unit="it",
        disable=not progress,
        dynamic_ncols=True,
    )
    for epoch in range(start_epoch, tc.epochs):
        scale = tc.lr_decay if epoch >= decay_from else 1.0
        for g in opt_g.param_groups:
            g["lr"] = tc.lr_generator * scale
        for g in opt_d.param_groups:
            g["lr"] = tc.lr_discriminator * scale
        G.train()
        D.train()
        sums = torch.zeros(3, dtype=torch.float64)
        for it in range(tc.iterations_per_epoch):
            sample = batches.sample(tc.batch, tc.roll_share, tc.world_dropout)
            q_init, conf, q_sv, q_mb, q_w, v_w = (x[share].to(device) if x is not None else None for x in sample)
            q_hat = G(q_init, conf, q_w, v_w)
            loss_d = torch.zeros(())
            if tc.use_adv:
                fake = normalize_quats(q_hat).detach()
                if world > 1:  # one forward through the wrapped D per backward
                    scores = D(torch.cat([q_mb, fake]))
                    d_loss = discriminator_loss(scores[: len(q_mb)], scores[len(q_mb) :])
                else:
                    d_loss = discriminator_loss(D(q_mb), D(fake))
                opt_d.zero_grad()
                d_loss.backward()
                opt_d.step()
                loss_d = d_loss.detach()
            d_fake = D_plain(normalize_quats(q_hat)) if tc.use_adv else None
            loss_g = generator_loss(q_hat, q_sv, d_fake, use_sv=tc.use_sv, use_adv=tc.use_adv)
            opt_g.zero_grad()
            loss_g.backward()
            opt_g.step()
            with torch.no_grad():
                sums += torch.tensor([sparse_view_loss(q_hat, q_sv).item(), loss_g.item(), loss_d.item()])
            bar.update()
            bar.set_postfix(epoch=epoch + 1, L_sv=f"{sums[0].item() / (it + 1):.3f}")  # this epoch's running mean
        if world > 1:  # every process's share: the whole batch's mean
            torch.distributed.all_reduce(sums)
            sums /= world
        mean = sums.numpy() / tc.iterations_per_epoch
        history.append(
            {
                "epoch": epoch + 1,
                "L_sv": float(mean[0]),
                "L_G": float(mean[1]),
                "L_D": float(mean[2]),
                "seconds": time.perf_counter() - tick,
            }
        )
        if rank:
            continue
        log(f"epoch {epoch + 1}/{tc.epochs}: L_sv {mean[0]:.4f}  L_G {mean[1]:.4f}  L_D {mean[2]:.4f}")
        plain = G.module if world > 1 else G
        with atomic_write(ckpt) as tmp:
            torch.save(
                {
                    "generator": plain.state_dict(),
                    "discriminator": D_plain.state_dict(),
                    "opt_g": opt_g.state_dict(),
                    "opt_d": opt_d.state_dict(),
                    "epoch": epoch + 1,
                    "history": history,
                    "rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(),
                    "config": config.to_dict(),
                },
                tmp,
            )
    bar.close()
    if rank == 0:
        save_generator(G.module if world > 1 else G, config, history, out)


def _init_cache(config: Config) -> Path:
    """Where capture_initial_fits keeps the training set's refits: named by the set and by the
    fit's settings and keypoint definitions, so a change to either fits again."""
    import hashlib
    import json

    from ..core.fit.options import FitOptions
    from ..core.model.landmarks import LANDMARK_REGRESSOR

    blob = json.dumps(asdict(FitOptions()), sort_keys=True, default=str).encode() + LANDMARK_REGRESSOR.read_bytes()
    return cache_dir() / f"train-{config.data.key()}-capture-init-{hashlib.sha1(blob).hexdigest()[:10]}.npz"


def save_generator(G: HybridGenerator, config: Config, history: list, path: str | Path) -> Path:
    """Write the generator's weights (float32, CPU), its config and training log to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().float() if v.is_floating_point() else v.cpu() for k, v in G.state_dict().items()}
    with atomic_write(path) as tmp:
        torch.save(
            {
                "format": WEIGHTS_FORMAT,
                "generator": state,
                "config": config.to_dict(),
                "history": history,
                "data_key": config.data.key(),
            },
            tmp,
        )
    return path
