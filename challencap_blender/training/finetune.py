"""Fine-tuning HybridNet on a user's reference sessions (``train --finetune W --references DIR...``):
the paper trains its network on references of the challenging motion itself; here the shipped
(or any) weights go on learning from takes ``references build`` made, mixed with a replay of the
shipped training set (weights/replay.npz, scripts/models/make_replay.py) so the prior does not
forget, stopping early on a held-out part of the sessions (each take's last frames).

The weights written record what they learned from: the base weights' and every takes.npz's
SHA-256, the sessions' views, and the held-out loss before and after.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from ..core.hybridnet.network import SHIPPED_WEIGHTS, MotionDiscriminator, normalize_quats, read_weights
from ..core.pipeline.options import file_sha256
from ..core.util.paths import WEIGHTS
from ..core.util.progress import CancelFn, ProgressFn, check_cancel, no_progress
from .dataset import TakeSet
from .losses import discriminator_loss, generator_loss, sparse_view_loss
from .train import Config, _Batches, build_generator, save_generator

#: the replay of the shipped training set mixed into every fine-tuning
REPLAY = WEIGHTS / "replay.npz"


@dataclass(frozen=True)
class FinetuneOptions:
    """``epochs`` (at most) of ``iterations`` steps at learning rate ``lr`` (the base's is
    1e-3); ``holdout``: each reference take's share (its last frames) kept out to stop early,
    after ``patience`` epochs without a better held-out loss; ``user_share``: the reference
    takes' share of each batch's windows (the rest: the replay set)."""

    epochs: int = 15
    iterations: int = 40
    lr: float = 2e-4
    holdout: float = 0.2
    patience: int = 3
    user_share: float = 0.5
    seed: int = 0


def load_references(folders: list[str | Path]) -> tuple[TakeSet, list[dict]]:
    """Every folder's takes.npz (references build's) as one TakeSet, and a record of each
    (path, SHA-256, takes, frames, marker frames). FileNotFoundError naming a folder without one."""
    sets, records = [], []
    for folder in folders:
        path = Path(folder) / "takes.npz"
        if not path.is_file():
            raise FileNotFoundError(f"{folder}: no takes.npz (make one with: references build SESSION --out {folder})")
        data = TakeSet.load(path)
        sets.append(data)
        records.append({"path": str(path.resolve()), "sha256": file_sha256(path), "takes": len(data),
                        "frames": int(data.offsets[-1]), "marker_frames": int(len(data.markers)),
                        "views": list(data.clips)})  # fmt: skip
    return concat(sets), records


def concat(sets: list[TakeSet]) -> TakeSet:
    """TakeSets one after another (the arrays all share; markers concatenated)."""
    keys = [k for k in sets[0].arrays if all(k in s.arrays for s in sets)]
    lengths = np.concatenate([np.diff(s.offsets) for s in sets])
    mlengths = np.concatenate([np.diff(s.marker_offsets) for s in sets])
    return TakeSet(
        {k: np.concatenate([np.asarray(s.arrays[k], bool if k == "visible" else np.float32) for s in sets])
         for k in keys},
        np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        [c for s in sets for c in s.clips],
        np.concatenate([s.rest_joints for s in sets]),
        np.concatenate([np.asarray(s.markers, np.float32).reshape(-1, 15, 4) for s in sets]),
        np.concatenate([[0], np.cumsum(mlengths)]).astype(np.int64),
    )  # fmt: skip


def split_holdout(
    data: TakeSet, share: float, window: int, groups: np.ndarray | None = None
) -> tuple[TakeSet, TakeSet]:
    """(training part, held-out part). With takes from three or more sessions (``groups``: each
    take's session), whole sessions are held out (every third, at least one, from the end): a
    performance never trained on, as the captures to come are. Else each take's last ``share`` of
    frames (at least a window of them) is held out, the rest and every marker kept for training;
    where a take is too short to leave a window on each side, whole takes are held out instead
    (every third, at least one, from the end: another view of the same performance). ValueError
    with one short take."""
    spans = [(int(data.offsets[i]), int(data.offsets[i + 1])) for i in range(len(data))]
    usable = [i for i, (a, b) in enumerate(spans) if b - a >= window]
    sessions = sorted({int(groups[i]) for i in usable}) if groups is not None else []
    if len(sessions) >= 3:
        held_sessions = set(sessions[::-3][: max(1, len(sessions) // 3)])
        held = [i for i in usable if groups[i] in held_sessions]
        kept = [i for i in usable if groups[i] not in held_sessions]
        return (_rows(data, [spans[i] for i in kept], kept, True),
                _rows(data, [spans[i] for i in held], held, False))  # fmt: skip
    held_of = [max(window, int(math.ceil(share * (b - a)))) for a, b in spans]
    if all(b - a - h >= window for (a, b), h in zip(spans, held_of, strict=True)):
        every = list(range(len(spans)))
        return (_rows(data, [(a, b - h) for (a, b), h in zip(spans, held_of, strict=True)], every, True),
                _rows(data, [(b - h, b) for (a, b), h in zip(spans, held_of, strict=True)], every, False))  # fmt: skip
    if len(usable) < 2:
        raise ValueError(f"the references have {len(usable)} take(s) of {window} frames or more: too few to train "
                         f"on one and hold another out (record a longer session)")  # fmt: skip
    held = sorted(set(usable[::-3][: max(1, len(usable) // 3)]))
    kept = [i for i in usable if i not in held]
    return (_rows(data, [spans[i] for i in kept], kept, True),
            _rows(data, [spans[i] for i in held], held, False))  # fmt: skip


def _rows(data: TakeSet, spans: list[tuple[int, int]], takes: list[int], markers: bool) -> TakeSet:
    """The frames ``spans`` of the takes ``takes`` (one span each), with or without the markers."""
    lengths = [b - a for a, b in spans]
    return TakeSet(
        {k: np.concatenate([v[a:b] for a, b in spans]) for k, v in data.arrays.items()},
        np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        [data.clips[i] for i in takes],
        data.rest_joints[takes],
        data.markers if markers else np.zeros((0, 15, 4), np.float32),
        data.marker_offsets if markers else np.zeros(1, np.int64),
    )


def mixed(user: TakeSet, replay: TakeSet | None, user_share: float) -> TakeSet:
    """The reference takes and the replay, the smaller repeated so that the reference takes are
    about ``user_share`` of the frames (windows are drawn evenly over frames), and likewise the
    references' marker frames among the replay's (the discriminator's real motion)."""
    if replay is None or user_share >= 1.0:
        return user
    mine, theirs = _repeats(int(user.offsets[-1]), int(replay.offsets[-1]), user_share)
    takes = concat([replay] * theirs + [user] * mine)
    mine, theirs = _repeats(len(user.markers), len(replay.markers), user_share)
    sets = [replay] * theirs + [user] * mine
    lengths = np.concatenate([np.diff(s.marker_offsets) for s in sets])
    return replace(takes, markers=np.concatenate([s.markers for s in sets]).astype(np.float32),
                   marker_offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64))  # fmt: skip


def _repeats(mine: int, theirs: int, share: float) -> tuple[int, int]:
    """How often to repeat ``mine`` and ``theirs`` (frames) so that mine are about ``share`` of them."""
    if not mine:
        return 0, 1
    ratio = share / max(1.0 - share, 1e-6) * theirs / mine
    return (max(1, round(ratio)), 1) if ratio >= 1.0 else (1, max(1, round(1.0 / ratio)))


def _held_out_windows(batches: _Batches, window: int, most: int = 256):
    """Every held-out window's network inputs and L_sv target (at most ``most``, evenly picked)."""
    starts = batches.start[np.linspace(0, len(batches.start) - 1, min(most, len(batches.start))).astype(int)]
    s = torch.as_tensor(starts)[:, None] + batches.idx
    world = (batches.q_w[s], batches.v_w[s]) if batches.q_w is not None else (None, None)
    return batches.q_init[s], batches.conf[s], batches.q_sv[s], *world


def held_out_loss(G, windows) -> float:
    """L_sv of the generator on the held-out windows."""
    q_init, conf, q_sv, q_w, v_w = windows
    G.eval()
    with torch.no_grad():
        return float(sparse_view_loss(G(q_init, conf, q_w, v_w), q_sv))


def finetune(base: str | Path | None, references: list[str | Path], out: str | Path,
             options: FinetuneOptions | None = None, log: Callable[[str], None] = print,
             cancel: CancelFn | None = None, progress: ProgressFn | None = None) -> dict:  # fmt: skip
    """Fine-tune ``base`` weights (None: the shipped ones) on the reference folders, write ``out``
    (.pt); returns the record the weights keep (``finetune``). ``progress('fine-tune', epoch,
    epochs)`` after each epoch; ``cancel`` checked between epochs (CancelledError: nothing written)."""
    options = options or FinetuneOptions()
    progress = progress or no_progress
    base = Path(base or SHIPPED_WEIGHTS)
    state = read_weights(base)
    config = Config.from_dict(state["config"])
    tc = config.train
    user, records = load_references(references)
    replay = TakeSet.load(REPLAY) if REPLAY.is_file() else None
    if len(user):
        groups = np.repeat(np.arange(len(records)), [r["takes"] for r in records])
        train_user, held = split_holdout(user, options.holdout, tc.window, groups)
    elif len(user.markers) and replay is not None:  # mocap alone: the replay's own takes stop it early
        replay, held = split_holdout(replay, options.holdout, tc.window)
        train_user = user
    else:
        raise ValueError("the references hold neither takes nor marker mocap: nothing to fine-tune on")
    data = mixed(train_user, replay, options.user_share)
    rng = np.random.default_rng(options.seed)
    torch.manual_seed(options.seed)
    world = config.model.world_input
    batches = _Batches(data, tc.window, rng, world=world)
    held_windows = _held_out_windows(_Batches(held, tc.window, np.random.default_rng(0), world=world), tc.window)
    G = build_generator(config.model)
    G.load_state_dict(state["generator"])
    use_adv = tc.use_adv and batches.q_mb is not None
    D = MotionDiscriminator(config.model.discriminator_hidden)
    opt_g = torch.optim.Adam(G.parameters(), lr=options.lr)
    opt_d = torch.optim.Adam(D.parameters(), lr=tc.lr_discriminator * options.lr / tc.lr_generator)
    before = held_out_loss(G, held_windows)
    keeper = _BestEpoch(G, before, options.patience, FORGETTING_TOLERANCE if not len(user) else None)
    history = []
    log(f"held-out L_sv {before:.4f} before fine-tuning ({int(held.offsets[-1])} frames of {len(held)} takes)")
    for epoch in range(1, options.epochs + 1):
        G.train()
        D.train()
        losses = []
        for _ in range(options.iterations):
            losses.append(_step(G, D, opt_g, opt_d, batches, tc, use_adv))
            check_cancel(cancel)
        progress("fine-tune", epoch, options.epochs)
        score = held_out_loss(G, held_windows)
        history.append({"epoch": epoch, "L_sv": float(np.mean(losses)), "held_out_L_sv": score})
        log(f"epoch {epoch}/{options.epochs}: L_sv {np.mean(losses):.4f}  held-out L_sv {score:.4f}")
        if keeper.offer(epoch, score, G):
            log(f"stopped early: no better held-out loss for {options.patience} epochs")
            break
    G.load_state_dict(keeper.state)
    best_epoch, best = keeper.epoch, keeper.score
    record = {"base": {"path": str(base.resolve()), "sha256": file_sha256(base)}, "references": records,
              "replay": {"path": str(REPLAY), "sha256": file_sha256(REPLAY)} if replay is not None else None,
              "options": asdict(options), "best_epoch": best_epoch, "held_out_L_sv_before": before,
              "held_out_L_sv": best}  # fmt: skip
    save_generator(G, config, list(state.get("history", [])) + history, out, extra={"finetune": record})
    return record


#: with mocap alone, how much worse than the base's the replay's held-out L_sv may get
FORGETTING_TOLERANCE = 0.05


class _BestEpoch:
    """Which epoch's weights to keep: the best held-out L_sv, stopping after ``patience`` epochs
    without a better one; with mocap alone (a ``tolerance``), the latest epoch whose held-out L_sv
    (the replay's) stays within ``tolerance`` of the base's ``before``: the discriminator's lesson
    does not show in L_sv, which then only guards against forgetting."""

    def __init__(self, G, before: float, patience: int, tolerance: float | None = None):
        self.score, self.epoch, self.before, self.patience, self.tolerance = before, 0, before, patience, tolerance
        self.state, self.waited = {k: v.clone() for k, v in G.state_dict().items()}, 0

    def offer(self, epoch: int, score: float, G) -> bool:
        """Take this epoch's weights if they are the ones to keep; True: stop now."""
        within = self.tolerance is not None and score <= self.before * (1.0 + self.tolerance)
        if within or (self.tolerance is None and score < self.score - 1e-6):
            self.score, self.epoch, self.waited = score, epoch, 0
            self.state = {k: v.clone() for k, v in G.state_dict().items()}
            return False
        self.waited += 1
        return self.waited >= self.patience


def _step(G, D, opt_g, opt_d, batches: _Batches, tc, use_adv: bool) -> float:
    """One step of D (with markers) then G on a batch; its L_sv."""
    q_init, conf, q_sv, q_mb, q_w, v_w = batches.sample(tc.batch, tc.roll_share, tc.world_dropout, tc.gap_share)
    q_hat = G(q_init, conf, q_w, v_w)
    if use_adv:
        d_loss = discriminator_loss(D(q_mb), D(normalize_quats(q_hat).detach()))
        opt_d.zero_grad()
        d_loss.backward()
        opt_d.step()
    loss = generator_loss(q_hat, q_sv, D(normalize_quats(q_hat)) if use_adv else None, use_sv=True, use_adv=use_adv)
    opt_g.zero_grad()
    loss.backward()
    opt_g.step()
    return float(sparse_view_loss(q_hat.detach(), q_sv))
