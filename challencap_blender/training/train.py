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
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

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
from ..core.util import schema
from ..core.util.files import atomic_write
from ..core.util.progress import TerminalProgress
from ..core.util.schema import OptionGroup, group, option
from .dataset import DataConfig, TakeSet, cache_dir, capture_initial_fits, load_or_build
from .losses import discriminator_loss, generator_loss, sparse_view_loss

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "hybridnet.toml"


@dataclass
class ModelConfig(OptionGroup):
    """HybridNet's architecture (core/hybridnet)."""

    global_channels: int = option(96, help="global branch channels (3 x Conv1d, kernel 7)", min=1)
    joint_channels: int = option(24, help="local branch features per joint", min=1)
    hidden: int = option(192, help="the GRU decoder's width (2 layers)", min=1)
    attention_pooling: bool = option(True, help="pool the joints into body parts by attention")
    dropout: float = option(0.1, help="dropout rate", min=0.0, max=1.0)
    discriminator_hidden: int = option(128, help="the motion discriminator's width", min=1)
    world_input: bool = option(
        True,
        help="a second input map beside Q_init and C: the skeleton posed along BlazePose's world landmarks "
        "(core.hybridnet.network.world_map); needs takes with world joints (rendered takes)",
    )


@dataclass
class TrainConfig(OptionGroup):
    """The training loop."""

    seed: int = option(0, help="seed of the networks' initialization and the batches", min=0)
    epochs: int = option(30, help="epochs", min=1)
    iterations_per_epoch: int = option(100, help="steps per epoch", min=1)
    batch: int = option(32, help="windows per step", min=1)
    window: int = option(32, help="frames per training window (inference blends windows of this length)", min=2)
    lr_generator: float = option(1e-3, help="the generator's learning rate", min=0.0)
    lr_discriminator: float = option(1e-2, help="the discriminator's learning rate", min=0.0)
    lr_decay: float = option(0.1, help="the learning rates' factor for the last fifth of the epochs", min=0.0)
    use_sv: bool = option(True, help="the sparse-view loss L_sv")
    use_adv: bool = option(True, help="the adversarial loss against the marker references")
    roll_share: float = option(
        0.5, help="windows whose camera is rolled about its optical axis (see _roll)", min=0.0, max=1.0
    )
    threads: int = option(0, help="torch CPU threads (0: torch's default)", min=0)
    init_fit: str = option(
        "stored",
        help="the motion maps G learns to correct: 'capture' redoes each take's initial fit as capture does "
        "(dataset.capture_initial_fits; needs rendered takes), 'stored' keeps the takes' own",
        choices=("capture", "stored"),
    )
    world_dropout: float = option(
        0.0,
        help="windows whose world map is blanked (validity 0, rest pose), so G copes without the landmarks",
        min=0.0,
        max=1.0,
    )
    leave_out_clips: tuple[str, ...] = option(
        (),
        help="clips of the set G never trains on: the held-out benchmark's weights leave out the held-out "
        "clips that the shipped set includes (the same cached set serves both)",
    )
    gap_share: float = option(
        0.0,
        help="windows whose inputs are dropped as the detector drops them (training/gaps.py: single frames "
        "and a run at the move's fastest turn, confidence 0, bridged, no world map), so G learns to fill a gap",
        min=0.0,
        max=1.0,
    )


@dataclass
class Config(OptionGroup):
    """A HybridNet training run's settings, on the capture options' schema (core.util.schema):
    a TOML file's [data], [model] and [train] sections."""

    data: DataConfig = group(DataConfig, help="the synthetic takes", prefix="data_")
    model: ModelConfig = group(ModelConfig, help="the network", prefix="model_")
    train: TrainConfig = group(TrainConfig, help="the training loop", prefix="train_")

    def to_dict(self) -> dict:
        """The settings as nested plain data (what the weights file keeps)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Config:
        """A config from nested sections ({'train': {...}}) or flat prefixed keys ('train_epochs');
        an unknown section or setting is a ValueError naming it (schema.from_dict)."""
        return schema.from_dict(cls, d)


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
    ``world``, of the takes' world maps: core.hybridnet.network.world_map on each take's skeleton)."""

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
                    "world_input needs takes with BlazePose's world landmarks ('world'): rendered takes "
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
        self.gaps: torch.Generator | None = None

    def sample(self, batch: int, roll_share: float = 0.0, world_dropout: float = 0.0, gap_share: float = 0.0):
        """One batch: [q_init, conf, q_sv, q_mb, q_w, v_w] (None for what the set lacks), with
        ``roll_share`` of the windows rolled, ``world_dropout`` blanked of their world map and
        ``gap_share`` masked like the detector's gaps (training/gaps.py)."""
        out = self._sample(batch, roll_share, world_dropout)
        if gap_share > 0:
            from .gaps import mask_windows

            if self.gaps is None:  # drawn only when used, so runs without gaps keep their batches
                self.gaps = torch.Generator().manual_seed(int(self.rng.integers(2**31)))
            out[0], out[1], out[4], out[5] = mask_windows(out[0], out[1], out[4], out[5], out[2], gap_share, self.gaps)
        return out

    def _sample(self, batch: int, roll_share: float, world_dropout: float):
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
    axis (core.hybridnet.network.roll_camera). A monocular fit's errors (depth along the optical axis)
    roll with the camera, so this is an exact symmetry of the problem; it shows the network
    bodies at every in-image angle, as a cartwheel seen from the front."""
    if not torch.any(angles != 0):
        return motion_map
    B, W, _ = motion_map.shape
    q = roll_camera(
        motion_map.detach().cpu().numpy().reshape(B, W, NUM_JOINTS, 4), angles.detach().cpu().numpy()[:, None]
    )
    return torch.as_tensor(q.reshape(B, W, -1), dtype=motion_map.dtype)


@dataclass
class TrainRun:
    """How a training run runs, not what it learns: ``device`` 'cpu' or 'cuda'; ``resume`` from
    the checkpoint beside the output; ``progress`` bars on stderr; ``ddp`` processes (torch
    DistributedDataParallel); ``cache_init_fits``: the set is the config's own, so its redone
    initial fits may be cached next to the takes."""

    device: str = "cpu"
    resume: bool = False
    progress: bool = True
    ddp: int = 1
    cache_init_fits: bool = False


@dataclass
class _Job:
    """What every training process needs: the config, the output, the run settings, the takes,
    the skeleton the initial fits were made on (or None) and the log."""

    config: Config
    out: Path
    run: TrainRun
    data: TakeSet
    skeleton: Skeleton | None
    log: Callable[[str], None] | None


def train(
    config: Config,
    out: str | Path,
    data: TakeSet | None = None,
    run: TrainRun | None = None,
    log: Callable[[str], None] = print,
) -> Path:
    """Train G (and D when ``use_adv``) and write the generator to ``out`` (.pt): its weights,
    the config, and the training log. Checkpoints go next to it (``out`` + '.ckpt'). With
    ``init_fit = 'capture'`` the takes' initial fits are redone first, and cached next to the
    takes where the set is the config's own (``data`` None, or ``run.cache_init_fits``).

    ``run.ddp`` > 1 trains in that many processes with torch DistributedDataParallel (gloo on
    CPU, NCCL on CUDA, one GPU per process): every process draws the same global batch of
    ``batch`` windows and trains on its share (``batch`` must divide by ``ddp``), the gradients
    are averaged, so a step is one process's step on the whole batch, but for the dropout
    masks, drawn apart, and on CPU G's BatchNorm statistics, taken over each process's share
    (on CUDA SyncBatchNorm takes them over the whole batch). Process 0 logs (to stderr),
    checkpoints and writes ``out``."""
    run = run or TrainRun()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tc, device, ddp = config.train, run.device, run.ddp
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda: no CUDA device is available to torch")
    if ddp < 1 or tc.batch % ddp:
        raise ValueError(f"--ddp {ddp}: the batch of {tc.batch} windows must divide into {ddp} equal shares")
    if device == "cuda" and ddp > torch.cuda.device_count():
        raise RuntimeError(f"--ddp {ddp} on CUDA needs {ddp} GPUs; torch sees {torch.cuda.device_count()}")
    from_cache = data is None or run.cache_init_fits
    if data is None:
        bar = TerminalProgress(enabled=run.progress)
        data = load_or_build("train", config.data, progress=bar.stage("takes"))
        bar.close()
    data = data.without_clips(tc.leave_out_clips)
    skeleton = None
    if tc.init_fit == "capture":
        data = capture_initial_fits(data, _init_cache(config) if from_cache else None, workers=max(1, tc.threads or 2))
        from ..core.model.body import anny_template

        skeleton = anny_template().skeleton  # capture's initial fit and HybridNet run on the default body
    if ddp == 1:
        _train_process(0, 1, "", _Job(config, out, run, data, skeleton, log))
        return out
    import socket

    import torch.multiprocessing as tmp

    with socket.socket() as sock:  # a free port for the processes' rendezvous
        sock.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{sock.getsockname()[1]}"
    args = (ddp, address, _Job(config, out, run, data, skeleton, None))
    tmp.start_processes(_train_process, args=args, nprocs=ddp, start_method="spawn")
    return out


def _train_process(rank: int, world: int, address: str, job: _Job) -> None:
    """train's loop in process ``rank`` of ``world`` (1: this process alone, no process group)."""
    tc, device = job.config.train, job.run.device
    log = job.log or (lambda m: print(m, file=sys.stderr, flush=True))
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
        _Trainer(job, rank, world, device, log).train(job.run.progress and rank == 0)
    finally:
        if world > 1:
            torch.distributed.destroy_process_group()


class _Trainer:
    """One process's training: G, D and their optimizers, the batches and the history."""

    def __init__(self, job: _Job, rank: int, world: int, device: str, log):
        config = job.config
        tc = self.tc = config.train
        self.job, self.rank, self.world, self.device, self.log = job, rank, world, device, log
        torch.manual_seed(tc.seed)  # the same G and D on every process
        self.rng = np.random.default_rng(tc.seed)  # the same global batches on every process
        self.batches = _Batches(job.data, tc.window, self.rng, world=config.model.world_input, skeleton=job.skeleton)
        if tc.use_adv and self.batches.q_mb is None:
            raise ValueError("adversarial training needs marker references in the training set")
        self.G = build_generator(config.model).to(device)
        self.D = MotionDiscriminator(config.model.discriminator_hidden).to(device)
        self.opt_g = torch.optim.Adam(self.G.parameters(), lr=tc.lr_generator)
        self.opt_d = torch.optim.Adam(self.D.parameters(), lr=tc.lr_discriminator)
        self.ckpt = job.out.with_name(job.out.name + ".ckpt")
        self.start_epoch, self.history = 0, []
        if job.run.resume and self.ckpt.exists():
            self._restore()
        self.D_plain = self.D  # G's adversarial term: D's weights take no step from it, so no gradient exchange
        self.share = slice(rank * tc.batch // world, (rank + 1) * tc.batch // world)
        if world > 1:
            from torch.nn.parallel import DistributedDataParallel

            torch.manual_seed(tc.seed + 1 + rank + 1000 * self.start_epoch)  # each process its own dropout masks
            if device.startswith("cuda"):  # batch statistics over the whole batch (SyncBatchNorm needs a GPU)
                self.G = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.G)
            self.G, self.D = DistributedDataParallel(self.G), DistributedDataParallel(self.D)

    def _restore(self) -> None:
        from ..core.hybridnet.network import load_data_only

        state = load_data_only(self.ckpt, "training checkpoint (delete it to start afresh)", self.device)
        self.G.load_state_dict(state["generator"])
        self.D.load_state_dict(state["discriminator"])
        self.opt_g.load_state_dict(state["opt_g"])
        self.opt_d.load_state_dict(state["opt_d"])
        self.start_epoch, self.history = state["epoch"], state["history"]
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        if state.get("gaps_rng") is not None:
            self.batches.gaps = torch.Generator()
            self.batches.gaps.set_state(state["gaps_rng"])
        if self.rank == 0:
            self.log(f"resumed from {self.ckpt} after epoch {self.start_epoch}")

    def train(self, progress: bool) -> None:
        """Every epoch from the start (or the checkpoint); process 0 logs, checkpoints and writes
        the generator."""
        from tqdm import tqdm

        tc = self.tc
        tick = time.perf_counter()
        bar = tqdm(
            total=tc.epochs * tc.iterations_per_epoch,
            initial=self.start_epoch * tc.iterations_per_epoch,
            desc="train",
            unit="it",
            disable=not progress,
            dynamic_ncols=True,
        )
        for epoch in range(self.start_epoch, tc.epochs):
            mean = self._epoch(epoch, bar)
            self.history.append(
                {
                    "epoch": epoch + 1,
                    "L_sv": float(mean[0]),
                    "L_G": float(mean[1]),
                    "L_D": float(mean[2]),
                    "seconds": time.perf_counter() - tick,
                }
            )
            if self.rank:
                continue
            self.log(f"epoch {epoch + 1}/{tc.epochs}: L_sv {mean[0]:.4f}  L_G {mean[1]:.4f}  L_D {mean[2]:.4f}")
            self._checkpoint(epoch)
        bar.close()
        if self.rank == 0:
            save_generator(self.G.module if self.world > 1 else self.G, self.job.config, self.history, self.job.out)

    def _epoch(self, epoch: int, bar) -> np.ndarray:
        """One epoch's steps; the mean (L_sv, L_G, L_D) over them (and over the processes)."""
        tc = self.tc
        scale = tc.lr_decay if epoch >= int(np.ceil(0.8 * tc.epochs)) else 1.0
        for g in self.opt_g.param_groups:
            g["lr"] = tc.lr_generator * scale
        for g in self.opt_d.param_groups:
            g["lr"] = tc.lr_discriminator * scale
        self.G.train()
        self.D.train()
        sums = torch.zeros(3, dtype=torch.float64)
        for it in range(tc.iterations_per_epoch):
            sums += self._step()
            bar.update()
            bar.set_postfix(epoch=epoch + 1, L_sv=f"{sums[0].item() / (it + 1):.3f}")  # this epoch's running mean
        if self.world > 1:  # every process's share: the whole batch's mean
            torch.distributed.all_reduce(sums)
            sums /= self.world
        return sums.numpy() / tc.iterations_per_epoch

    def _step(self) -> torch.Tensor:
        """One step of D (adversarial training) then G on this process's share of a batch:
        (L_sv, L_G, L_D)."""
        tc, G, D = self.tc, self.G, self.D
        sample = self.batches.sample(tc.batch, tc.roll_share, tc.world_dropout, tc.gap_share)
        q_init, conf, q_sv, q_mb, q_w, v_w = (x[self.share].to(self.device) if x is not None else None for x in sample)
        q_hat = G(q_init, conf, q_w, v_w)
        loss_d = torch.zeros(())
        if tc.use_adv:
            fake = normalize_quats(q_hat).detach()
            if self.world > 1:  # one forward through the wrapped D per backward
                scores = D(torch.cat([q_mb, fake]))
                d_loss = discriminator_loss(scores[: len(q_mb)], scores[len(q_mb) :])
            else:
                d_loss = discriminator_loss(D(q_mb), D(fake))
            self.opt_d.zero_grad()
            d_loss.backward()
            self.opt_d.step()
            loss_d = d_loss.detach()
        d_fake = self.D_plain(normalize_quats(q_hat)) if tc.use_adv else None
        loss_g = generator_loss(q_hat, q_sv, d_fake, use_sv=tc.use_sv, use_adv=tc.use_adv)
        self.opt_g.zero_grad()
        loss_g.backward()
        self.opt_g.step()
        with torch.no_grad():
            return torch.tensor([sparse_view_loss(q_hat, q_sv).item(), loss_g.item(), loss_d.item()])

    def _checkpoint(self, epoch: int) -> None:
        """Everything a resumed run needs after ``epoch``, atomically."""
        plain = self.G.module if self.world > 1 else self.G
        with atomic_write(self.ckpt) as tmp:
            torch.save(
                {
                    "generator": plain.state_dict(),
                    "discriminator": self.D_plain.state_dict(),
                    "opt_g": self.opt_g.state_dict(),
                    "opt_d": self.opt_d.state_dict(),
                    "epoch": epoch + 1,
                    "history": self.history,
                    "rng": self.rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(),
                    "gaps_rng": None if self.batches.gaps is None else self.batches.gaps.get_state(),
                    "config": self.job.config.to_dict(),
                },
                tmp,
            )


def _init_cache(config: Config) -> Path:
    """Where capture_initial_fits keeps the training set's refits: named by the set and by the
    fit's settings and keypoint definitions, so a change to either fits again."""
    import hashlib
    import json

    from ..core.fit.options import FitOptions
    from ..core.model.landmarks import LANDMARK_REGRESSOR

    blob = json.dumps(asdict(FitOptions()), sort_keys=True, default=str).encode() + LANDMARK_REGRESSOR.read_bytes()
    return cache_dir() / f"train-{config.data.key()}-capture-init-{hashlib.sha1(blob).hexdigest()[:10]}.npz"


def save_generator(
    G: HybridGenerator, config: Config, history: list, path: str | Path, extra: dict | None = None
) -> Path:
    """Write the generator's weights (float32, CPU), its config and training log to ``path``
    (and ``extra``'s keys: a fine-tuning's record)."""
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
                **(extra or {}),
            },
            tmp,
        )
    return path
