"""HybridNet (paper Sec. 4.1, Fig. 3): generator G and motion discriminator D.

G takes the motion map Q (B, T, 4*15) - wxyz quaternions of the 15 joints - concatenated with
the confidence map C (B, T, 15), and returns a corrected motion map Q_hat (B, T, 60). A
generator built with ``world_input`` also takes a second map beside them (issue 14, lever 1b):
Q_W (B, T, 60), the skeleton posed along BlazePose's world landmarks (``world_map``), with its
validity V_W (B, T, 15) (0 where the detector gave none); each joint's track then has 10
numbers instead of 5.
  * global branch: three Conv1d (kernel 7) over time on the whole map, BatchNorm + ELU after
    the first two (the last feeds the decoder unactivated, as in the paper);
  * local branch: each joint's quaternion + confidence track encoded by its own Conv1d
    (grouped convolution), then hierarchical attention pooling - element-wise addition of
    adjacent joints' features, level by level along each of the five body parts (torso, two
    arms, two legs: skeleton.BODY_PARTS), each level a Conv1d + BatchNorm + ELU - into five
    part codes;
  * decoder: the global code and the part codes, concatenated, through a two-layer GRU (dropout
    0.1) and three linear layers to 60 numbers per frame (quaternions, normalized at inference).
D maps a motion map (B, T, 60) to a probability in [0, 1] that it is a real (marker) motion:
a GRU over time, mean-pooled, two linear layers and a sigmoid (after VIBE's motion
discriminator).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..model.skeleton import BODY_PARTS, LEFT_RIGHT_SWAP, NUM_JOINTS, hemisphere_continuous, quat_multiply
from ..util.frames import in_frame_chunks
from ..util.paths import WEIGHTS
from ..util.progress import check_cancel
from ..util.windows import blocks, even_edges, sliding_windows

QUAT_DIM = 4 * NUM_JOINTS
WEIGHTS_FORMAT = "challencap-hybridnet/1"
#: the weights shipped with the add-on (scripts: `python -m challencap_blender train`)
SHIPPED_WEIGHTS = WEIGHTS / "hybridnet.pt"


def _conv(cin: int, cout: int, groups: int = 1, act: bool = True) -> nn.Sequential:
    layers = [nn.Conv1d(cin, cout, kernel_size=7, padding=3, groups=groups)]
    if act:
        layers += [nn.BatchNorm1d(cout), nn.ELU()]
    return nn.Sequential(*layers)


class HybridGenerator(nn.Module):
    """G: (Q (B, T, 60), C (B, T, 15)[, Q_W (B, T, 60), V_W (B, T, 15)]) -> Q_hat (B, T, 60).
    ``attention_pooling=False`` gives the ablation without the local branch's hierarchical
    pooling (the joints' features are concatenated instead); ``world_input`` adds the world
    landmarks' map and its validity as inputs."""

    def __init__(
        self,
        global_channels: int = 128,
        joint_channels: int = 32,
        hidden: int = 256,
        attention_pooling: bool = True,
        dropout: float = 0.1,
        world_input: bool = False,
    ):
        super().__init__()
        self.attention_pooling = attention_pooling
        self.world_input = world_input
        per_joint = 10 if world_input else 5
        cin = per_joint * NUM_JOINTS
        self.global_branch = nn.Sequential(
            _conv(cin, global_channels),
            _conv(global_channels, global_channels),
            _conv(global_channels, global_channels, act=False),
        )
        # each joint: its 4 quaternion numbers + its confidence (+ the world map's 4 + validity),
        # own weights (groups = joints)
        self.joint_encoder = _conv(per_joint * NUM_JOINTS, joint_channels * NUM_JOINTS, groups=NUM_JOINTS)
        self.joint_channels = joint_channels
        if attention_pooling:
            self.pool = nn.ModuleDict(
                {
                    part: nn.ModuleList([_conv(joint_channels, joint_channels) for _ in range(len(joints) - 1)])
                    for part, joints in BODY_PARTS.items()
                }
            )
            local_dim = joint_channels * len(BODY_PARTS)
        else:
            local_dim = joint_channels * NUM_JOINTS
        self.gru = nn.GRU(global_channels + local_dim, hidden, num_layers=2, batch_first=True, dropout=dropout)
        self.head = nn.Sequential(
            nn.Linear(hidden, hidden), nn.ELU(), nn.Linear(hidden, hidden), nn.ELU(), nn.Linear(hidden, QUAT_DIM)
        )

    def forward(
        self,
        quats: torch.Tensor,
        conf: torch.Tensor,
        world_quats: torch.Tensor | None = None,
        world_valid: torch.Tensor | None = None,
    ) -> torch.Tensor:
        B, T, _ = quats.shape
        maps = [quats, conf]
        if self.world_input:
            if world_quats is None:  # no world landmarks at all: the map as where none were found
                world_quats, world_valid = no_world_map(quats)
            maps += [world_quats, world_valid]
        g = self.global_branch(torch.cat(maps, dim=-1).transpose(1, 2))  # (B, 75 or 150, T) in
        tracks = [m.reshape(B, T, NUM_JOINTS, -1) for m in maps]
        per_joint = torch.cat(tracks, dim=-1)  # (B, T, 15, 5 or 10)
        local = self.joint_encoder(per_joint.reshape(B, T, -1).transpose(1, 2))  # (B, 15*C, T)
        feats = local.reshape(B, NUM_JOINTS, self.joint_channels, T)
        if self.attention_pooling:
            codes = []
            for part, joints in BODY_PARTS.items():
                h = feats[:, joints[0]]
                for level, j in enumerate(joints[1:]):
                    h = self.pool[part][level](h + feats[:, j])  # adjacent joints, added
                codes.append(h)
            local_code = torch.cat(codes, dim=1)
        else:
            local_code = local
        z = torch.cat([g, local_code], dim=1).transpose(1, 2)  # (B, T, F)
        h, _ = self.gru(z)
        # a residual on the input map: G learns the correction
        return quats + self.head(h)


def no_world_map(quats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The world map of frames without world landmarks (world_map): rest pose, validity 0."""
    B, T, _ = quats.shape
    rest = torch.zeros(B, T, NUM_JOINTS, 4, dtype=quats.dtype, device=quats.device)
    rest[..., 0] = 1.0
    return rest.reshape(B, T, QUAT_DIM), torch.zeros(B, T, NUM_JOINTS, dtype=quats.dtype, device=quats.device)


def world_map(skeleton, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """HybridNet's second input map from BlazePose's world joints (T, 15, 3) m (hip-centred,
    camera-aligned, label flips undone, NaN where nobody): (Q_W (T, 15, 4) wxyz, the skeleton
    posed along the landmarks' bone directions (Skeleton.quats_from_joints) in HybridNet's sign
    convention; V_W (T, 15) 1 where the frame has landmarks, else 0 with Q_W at rest)."""
    world = np.asarray(world, dtype=np.float64)
    valid = np.isfinite(world).all(axis=(1, 2))
    quats = canonical_hemisphere(in_frame_chunks(skeleton.quats_from_joints, world))
    return quats, np.repeat(valid[:, None], NUM_JOINTS, axis=1).astype(np.float64)


def take_world_map(take: dict, skeleton=None) -> tuple[np.ndarray, np.ndarray] | None:
    """world_map of a synthetic take's mediapipe world joints (``take['world']``) on ``skeleton``
    (default: the take's own, ``take['rest_joints']``), or None for a take without them."""
    if take.get("world") is None:
        return None
    if skeleton is None:
        from ..model.skeleton import Skeleton

        skeleton = Skeleton(take["rest_joints"])
    return world_map(skeleton, take["world"])


class MotionDiscriminator(nn.Module):
    """D: motion map (B, T, 60) -> (B,) probability of being a real (marker-based) motion."""

    def __init__(self, hidden: int = 256):
        super().__init__()
        self.gru = nn.GRU(QUAT_DIM, hidden, num_layers=2, batch_first=True)
        self.head = nn.Sequential(nn.Linear(hidden, hidden // 2), nn.ELU(), nn.Linear(hidden // 2, 1))

    def forward(self, quats: torch.Tensor) -> torch.Tensor:
        h, _ = self.gru(quats)
        return torch.sigmoid(self.head(h.mean(dim=1)))[:, 0]


def normalize_quats(motion_map: torch.Tensor) -> torch.Tensor:
    """(..., 60) -> the same with each joint's quaternion at unit norm."""
    q = motion_map.reshape(*motion_map.shape[:-1], NUM_JOINTS, 4)
    return (q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)).reshape(motion_map.shape)


#: windows G runs on at once: bounds memory and the time between cancel checks on long takes
WINDOW_BATCH = 512


@torch.no_grad()
def infer(
    model: HybridGenerator,
    quats: np.ndarray,
    conf: np.ndarray,
    window: int = 64,
    overlap: int = 16,
    cancel=None,
    world: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Run G on a motion of any length: quats (T, 15, 4) wxyz, conf (T, 15) -> (T, 15, 4) unit
    quaternions. Windows of ``window`` frames overlapping by ``overlap`` are blended with linear
    cross-fades; deterministic (eval mode). A motion shorter than a window is one window.
    ``world`` (world_map's (Q_W (T, 15, 4), V_W (T, 15))) feeds a generator built with
    ``world_input`` (ignored by one without; missing: no landmarks in any frame).
    ``cancel`` is checked before every WINDOW_BATCH windows (core.util.progress.CancelledError)."""
    model.eval()
    device = next(model.parameters()).device
    T = len(quats)
    as_map = lambda a: torch.as_tensor(np.asarray(a, np.float32).reshape(T, -1), device=device)  # noqa: E731
    maps = [as_map(quats), as_map(conf)]
    if getattr(model, "world_input", False) and world is not None:
        maps += [as_map(world[0]), as_map(world[1])]
    if window >= T:
        out = model(*(m[None] for m in maps))[0]
        return normalize_quats(out).cpu().numpy().reshape(T, NUM_JOINTS, 4).astype(np.float64)
    starts = [s for s, _ in sliding_windows(T, window, window - overlap)]
    out = torch.zeros(T, QUAT_DIM)
    weight = torch.zeros(T, 1)
    ramp = torch.ones(window, 1)
    if overlap:
        ramp[:overlap, 0] = torch.linspace(1.0 / (overlap + 1), 1.0, overlap)
        ramp[-overlap:, 0] = torch.linspace(1.0, 1.0 / (overlap + 1), overlap)
    preds = []
    for first in range(0, len(starts), WINDOW_BATCH):
        check_cancel(cancel)
        chunk = starts[first : first + WINDOW_BATCH]
        preds.append(model(*(torch.stack([m[s : s + window] for s in chunk]) for m in maps)))
    pred = torch.cat(preds).cpu()
    for i, s in enumerate(starts):
        w = ramp.clone()
        if s == 0:
            w[:overlap] = 1.0
        if s + window == T:
            w[-overlap:] = 1.0
        out[s : s + window] += w * pred[i]
        weight[s : s + window] += w
    return normalize_quats(out / weight).numpy().reshape(T, NUM_JOINTS, 4).astype(np.float64)


def canonical_hemisphere(quats: np.ndarray) -> np.ndarray:
    """(T, 15, 4) wxyz -> the same rotations in HybridNet's sign convention: w >= 0 for every
    joint but the root, whose track is made continuous in time instead (a full turn passes
    through w < 0), starting with w >= 0. Inputs and targets must share it: L_sv compares
    quaternions, not rotations."""
    q = np.array(quats, dtype=np.float64, copy=True)
    q[:, 1:] *= np.where(q[:, 1:, :1] < 0, -1.0, 1.0)
    root = hemisphere_continuous(q[:, 0])
    q[:, 0] = -root if len(root) and root[0, 0] < 0 else root
    return q


def align_hemisphere(quats: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Flip each quaternion of ``quats`` (..., 4) into the hemisphere of ``reference`` (..., 4)."""
    q = np.asarray(quats, dtype=np.float64)
    return q * np.where((q * reference).sum(-1, keepdims=True) < 0, -1.0, 1.0)


def load_data_only(path: str | Path, what: str, map_location: str = "cpu"):
    """A torch file's tensors and plain data, with torch's ``weights_only`` unpickler: it refuses
    every other object, so a crafted file's payload never runs. ValueError in one line (naming
    ``what`` the file should have been) for a corrupt, foreign or crafted file."""
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many kinds on a corrupt, foreign or crafted file
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise ValueError(f"{path}: not a readable {what} ({reason})") from None


def read_weights(path: str | Path) -> dict:
    """A HybridNet weights file's contents (tensors and plain data), read without running any
    code it holds: torch's ``weights_only`` unpickler refuses every object but tensors and plain
    containers, so a crafted file is an error, never a program. FileNotFoundError, or ValueError
    in one line for a file that is not ChallenCap weights."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no HybridNet weights (train them: python -m challencap_blender train)")
    state = load_data_only(path, "HybridNet weights file")
    if not isinstance(state, dict) or state.get("format") != WEIGHTS_FORMAT:
        raise ValueError(f"{path}: not a ChallenCap HybridNet weights file")
    return state


def load_generator(path: str | Path = SHIPPED_WEIGHTS) -> tuple[HybridGenerator, dict]:
    """A trained generator (eval mode, CPU; ``training_window``: the window length in frames it
    was trained on, refine's default) and the metadata saved with it (``config``: the training
    configuration, ``history``: the per-epoch losses, ``data_key``: the training set's hash)."""
    state = read_weights(path)
    settings = state["config"]["model"]
    model = HybridGenerator(
        settings["global_channels"],
        settings["joint_channels"],
        settings["hidden"],
        settings["attention_pooling"],
        settings["dropout"],
        settings.get("world_input", False),  # weights from before the world map have none
    )
    model.load_state_dict(state["generator"])
    model.training_window = int(state["config"]["train"]["window"])  # refine's default window
    return model.eval(), {k: v for k, v in state.items() if k != "generator"}


def trained_confidence(meta: dict) -> str:
    """The kind of keypoint confidence a generator was trained on, from its metadata
    (load_generator): 'calibrated' for rendered takes with the calibrated confidence
    (core/detect/confidence.py), else 'visibility' (BlazePose's score, or the error model's imitation)."""
    data = meta.get("config", {}).get("data", {})
    return "calibrated" if data.get("detector") == "render" and data.get("confidence") == "calibrated" else "visibility"


#: the camera rolls of the symmetry ensemble (a group: multiples of 90 degrees)
ENSEMBLE_ROLLS = (0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi)
_MIRROR_SIGNS = np.array([1.0, 1.0, -1.0, -1.0])


def roll_camera(quats: np.ndarray, angles) -> np.ndarray:
    """The motion map (..., 15, 4) wxyz seen by a camera rolled by ``angles`` radians about its
    optical axis (a scalar, or an array broadcasting against the map's leading axes): the
    camera-frame root rotation turns, q_root <- q_z(angle) * q_root; the local joint rotations
    are unchanged. The joints turn about the camera's z axis."""
    q = np.array(quats, dtype=np.float64, copy=True)
    half = 0.5 * np.asarray(angles, dtype=np.float64)
    qz = np.stack([np.cos(half), 0 * half, 0 * half, np.sin(half)], axis=-1)
    q[..., 0, :] = quat_multiply(qz, q[..., 0, :])
    return q


def mirror_camera(quats: np.ndarray) -> np.ndarray:
    """The motion map (T, 15, 4) wxyz mirrored left-right in the image (camera x -> -x): left and
    right joints exchange their rotations, each reflected, (w, x, y, z) -> (w, x, -y, -z). For a
    left-right symmetric skeleton the joints are the mirror image (tests/training/test_training.py)."""
    return np.asarray(quats, dtype=np.float64)[:, LEFT_RIGHT_SWAP] * _MIRROR_SIGNS


def _seen_as(quats: np.ndarray, conf: np.ndarray, mirrored: bool, reverse: bool):
    """A motion map (T, 15, 4) and its per-joint track (T, 15) as the ensemble's variant sees
    them: mirrored left-right in the image (mirror_camera, the joints' tracks exchanged) and/or
    played backwards."""
    if mirrored:
        quats, conf = mirror_camera(quats), conf[:, LEFT_RIGHT_SWAP]
    return (quats[::-1], conf[::-1]) if reverse else (quats, conf)


def correct_motion(
    quats_init: np.ndarray,
    conf: np.ndarray,
    model: HybridGenerator | None = None,
    window: int | None = None,
    overlap: int | None = None,
    ensemble: bool = True,
    cancel=None,
    world: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """HybridNet's correction of an initial motion map: quats (T, 15, 4) wxyz and confidences
    (T, 15) -> corrected (T, 15, 4) unit quaternions, hemisphere-continuous in time. ``world``:
    world_map's (Q_W, V_W), for a model with ``world_input`` (transformed with the input under
    the ensemble's symmetries, as a camera-frame map is). ``model``
    defaults to the shipped weights; ``window`` to the model's training window (32 frames for
    a model not loaded from a file), ``overlap`` to a quarter of it; ``cancel`` is checked
    before every pass (core.util.progress.CancelledError).

    ``ensemble`` runs G on the 16 versions of the input that the monocular problem cannot tell
    apart - 4 camera rolls about the optical axis x mirrored or not x played forwards or
    backwards - maps each output back and averages them: deterministic, equivariant to those
    symmetries; on the held-out clips 90 mm MPJPE where one pass gives 108 (README benchmark)."""
    if model is None:
        model, _ = load_generator()
    window = window or getattr(model, "training_window", 32)
    overlap = max(1, window // 4) if overlap is None else overlap
    base = canonical_hemisphere(quats_init)
    conf = np.asarray(conf, dtype=np.float64)
    variants = (
        [(m, r, a) for r in (False, True) for m in (False, True) for a in ENSEMBLE_ROLLS]
        if ensemble
        else [(False, False, 0.0)]
    )
    use_world = world is not None and getattr(model, "world_input", False)
    maps = [base] + ([canonical_hemisphere(world[0])] if use_world else [])
    tracks = [conf] + ([np.asarray(world[1], np.float64)] if use_world else [])
    # canonical_hemisphere's root track is continuous over the whole take: each variant's
    # signs, taken once, let every chunk see exactly the input the whole take would
    signs = [[_root_signs(m, mirrored, reverse, angle) for m in maps] for mirrored, reverse, angle in variants]
    T, step = len(base), max(window - overlap, 1)
    out = np.empty_like(base)
    for s, e, a, b in _ensemble_chunks(T, window, step):
        total, reference = np.zeros((e - s, *base.shape[1:])), None
        for (mirrored, reverse, angle), sign in zip(variants, signs, strict=False):
            check_cancel(cancel)
            seen = [
                _variant_input(m[s:e], t[s:e], k[s:e], mirrored, reverse, angle)
                for m, t, k in zip(maps, tracks, sign, strict=False)
            ]
            world_seen = seen[1] if use_world else None
            pred = infer(model, *seen[0], window=window, overlap=overlap, cancel=cancel, world=world_seen)
            pred = roll_camera(pred, -angle)
            if reverse:
                pred = pred[::-1]
            if mirrored:
                pred = mirror_camera(pred)
            reference = pred if reference is None else reference
            total += align_hemisphere(pred, reference)
        out[a:b] = (total / np.linalg.norm(total, axis=-1, keepdims=True))[a - s : b - s]  # unit to float64 precision
    return hemisphere_continuous(out)


#: frames the ensemble corrects at once (with a window's margin each side): bounds its
#: intermediates, a few KB a frame, on hour-long takes
ENSEMBLE_CHUNK = 4096


def _ensemble_chunks(T: int, window: int, step: int) -> list[tuple[int, int, int, int]]:
    """(s, e, a, b): run on frames [s, e), keep [a, b). The [a, b) tile the take; each [s, e)
    reaches a window past its [a, b) (or the take's end) and starts on a multiple of ``step``
    and ends a multiple of it before T, so infer's windows forwards and backwards are the
    whole take's, and every kept frame is blended from the same windows in the same order."""
    if ENSEMBLE_CHUNK + 2 * window >= T:
        return [(0, T, 0, T)]
    plan = blocks(even_edges(T, ENSEMBLE_CHUNK), T, before=window, after=window, align=step, align_end=True)
    return [(c.first, c.last, c.keep.start, c.keep.stop) for c in plan]


def _root_signs(quats: np.ndarray, mirrored: bool, reverse: bool, angle: float) -> np.ndarray:
    """(T,) +-1: how the ensemble variant's canonical root track (canonical_hemisphere over the
    whole take) differs from its frames taken one at a time, in the original frame order."""
    root = quats[:, :1] * _MIRROR_SIGNS if mirrored else quats[:, :1]  # mirror_camera's root (its own mirror)
    rolled = roll_camera(root[::-1] if reverse else root, angle)[:, 0]
    whole = hemisphere_continuous(rolled)
    if len(whole) and whole[0, 0] < 0:
        whole = -whole
    sign = np.where((whole * rolled).sum(-1) < 0, -1, 1).astype(np.int8)
    return sign[::-1] if reverse else sign


def _variant_input(quats, track, sign, mirrored: bool, reverse: bool, angle: float):
    """One ensemble variant's input for a run of frames: the map (n, 15, 4) and its track
    (n, 15) mirrored / reversed / rolled (canonical_hemisphere, the root's signs ``sign`` (n,)
    from _root_signs instead of its own), and the track as seen."""
    q, t = _seen_as(quats, track, mirrored, reverse)
    rolled = roll_camera(q, angle)
    out = canonical_hemisphere(rolled)
    out[:, 0] = rolled[:, 0] * (sign[::-1] if reverse else sign)[:, None]
    return out, t
