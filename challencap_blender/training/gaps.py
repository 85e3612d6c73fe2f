"""Training windows with their inputs dropped the way the detector drops them.

Where capture's detection loses the body (a flip's inverted frames, a roll's tuck), those frames
reach HybridNet with confidence 0, a motion map bridged from the frames around them, and no
world landmarks. A prior that must fill such a gap has to have learnt it, so a share of the
training windows is masked alike: single frames at random (``FRAME_RATE`` of them), and one run
of ``RUN_FRAMES`` frames centred on the window's fastest turn of the root (the hardest phase of
the move, from the reference motion) or, for a third of the windows, anywhere. Masked frames get
confidence 0, their motion map bridged per joint (normalized lerp, sign-aligned) between the
nearest kept frames on both sides (held at the window's ends), and a blank world map.

Shapes: motion maps (B, W, 60) = 15 wxyz quaternions per frame, confidences (B, W, 15).
"""

from __future__ import annotations

import torch

#: the share of frames of a masked window dropped one by one
FRAME_RATE = 0.05
#: the dropped run's length range, frames (both ends included)
RUN_FRAMES = (3, 12)


def root_turn_speed(quats: torch.Tensor) -> torch.Tensor:
    """(B, W) radians the root turns from each frame to the next (the last frame repeats)."""
    root = quats[..., :4]
    dot = (root[:, 1:] * root[:, :-1]).sum(-1).abs().clamp(max=1.0)
    speed = 2.0 * torch.arccos(dot)
    return torch.cat([speed, speed[:, -1:]], dim=1)


def gap_masks(reference: torch.Tensor, share: float, generator: torch.Generator) -> torch.Tensor:
    """(B, W) bool: the frames to drop, in ``share`` of the windows (the module docstring),
    placed by the reference motion maps (B, W, 60)."""
    B, W, _ = reference.shape
    masked = torch.rand(B, generator=generator) < share
    drop = (torch.rand(B, W, generator=generator) < FRAME_RATE) & masked[:, None]
    lo, hi = RUN_FRAMES
    length = torch.randint(lo, hi + 1, (B,), generator=generator).clamp(max=max(1, W - 2))
    fastest = root_turn_speed(reference).argmax(dim=1)
    anywhere = torch.randint(0, W, (B,), generator=generator)
    centre = torch.where(torch.rand(B, generator=generator) < 1 / 3, anywhere, fastest)
    start = (centre - length // 2).clamp(min=0)
    start = torch.minimum(start, W - length)
    frames = torch.arange(W)[None]
    run = (frames >= start[:, None]) & (frames < (start + length)[:, None])
    return drop | (run & masked[:, None])


def bridge_maps(quats: torch.Tensor, drop: torch.Tensor) -> torch.Tensor:
    """Motion maps (B, W, 60) with the ``drop`` (B, W) frames bridged per joint between the
    nearest kept frames (normalized lerp, the later one's sign turned to the earlier's), held
    at the ends; a window with no kept frame is left as it was."""
    B, W, D = quats.shape
    kept = ~drop
    frames = torch.arange(W).expand(B, W)
    big = W + 1
    prev = torch.where(kept, frames, torch.full_like(frames, -1)).cummax(dim=1).values
    nxt = torch.where(kept, frames, torch.full_like(frames, big)).flip(1).cummin(dim=1).values.flip(1)
    has_prev, has_next = prev >= 0, nxt < big
    prev_i = torch.where(has_prev, prev, nxt).clamp(0, W - 1)
    next_i = torch.where(has_next, nxt, prev).clamp(0, W - 1)
    q = quats.reshape(B, W, D // 4, 4)
    a = torch.gather(q, 1, prev_i[..., None, None].expand(B, W, D // 4, 4))
    b = torch.gather(q, 1, next_i[..., None, None].expand(B, W, D // 4, 4))
    b = torch.where(((a * b).sum(-1, keepdim=True) < 0), -b, b)
    span = (next_i - prev_i).clamp(min=1).to(quats.dtype)
    u = ((frames - prev_i).to(quats.dtype) / span).clamp(0.0, 1.0)[..., None, None]
    mixed = (1 - u) * a + u * b
    mixed = mixed / mixed.norm(dim=-1, keepdim=True).clamp(min=1e-8)
    usable = (has_prev | has_next) & drop
    return torch.where(usable[..., None], mixed.reshape(B, W, D), quats)


def mask_windows(q_init, conf, q_w, v_w, reference, share: float, generator: torch.Generator):
    """(q_init, conf, q_w, v_w) with ``share`` of the windows' frames dropped (gap_masks on the
    reference maps): confidence 0, motion map bridged, world map blank (rest pose, validity 0;
    ``q_w``/``v_w`` may be None)."""
    if share <= 0:
        return q_init, conf, q_w, v_w
    from ..core.hybridnet.network import no_world_map

    drop = gap_masks(reference, share, generator)
    if not drop.any():
        return q_init, conf, q_w, v_w
    q_init = bridge_maps(q_init, drop)
    conf = conf.masked_fill(drop[..., None], 0.0)
    if q_w is not None:
        rest, _ = no_world_map(q_w)
        q_w = torch.where(drop[..., None], rest, q_w)
        v_w = v_w.masked_fill(drop[..., None], 0.0)
    return q_init, conf, q_w, v_w


__all__ = ["FRAME_RATE", "RUN_FRAMES", "bridge_maps", "gap_masks", "mask_windows", "root_turn_speed"]
