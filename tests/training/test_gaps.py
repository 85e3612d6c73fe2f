import numpy as np
import torch
from scipy.spatial.transform import Rotation

from challencap_blender.training.gaps import RUN_FRAMES, bridge_maps, gap_masks, mask_windows, root_turn_speed


def _maps(B: int, W: int, seed: int = 0) -> torch.Tensor:
    """Smooth random motion maps (B, W, 60): every joint turning at its own steady rate."""
    rng = np.random.default_rng(seed)
    out = np.empty((B, W, 15, 4))
    for b in range(B):
        for j in range(15):
            rate = rng.normal(0, 0.05, 3)
            xyzw = (
                Rotation.from_rotvec(np.outer(np.arange(W), rate)) * Rotation.random(random_state=seed + j)
            ).as_quat()
            out[b, :, j] = np.roll(xyzw, 1, axis=-1)
    return torch.as_tensor(out.reshape(B, W, 60), dtype=torch.float32)


def test_dropped_frames_are_bridged_between_their_kept_neighbours_and_held_at_the_ends():
    q = _maps(2, 16)
    drop = torch.zeros(2, 16, dtype=torch.bool)
    drop[0, 5:9] = True  # a run inside
    drop[1, :3] = True  # the window's start
    out = bridge_maps(q, drop)
    assert torch.equal(out[~drop], q[~drop])
    # on the run: the normalized lerp from frame 4 to frame 9, joint by joint
    a, b = q[0, 4].reshape(15, 4), q[0, 9].reshape(15, 4)
    b = torch.where((a * b).sum(-1, keepdim=True) < 0, -b, b)
    for k, t in enumerate(range(5, 9), start=1):
        mid = (1 - k / 5) * a + k / 5 * b
        torch.testing.assert_close(out[0, t].reshape(15, 4), mid / mid.norm(dim=-1, keepdim=True))
    torch.testing.assert_close(out[1, :3], q[1, 3:4].expand(3, 60))
    norms = out.reshape(2, 16, 15, 4).norm(dim=-1)
    torch.testing.assert_close(norms, torch.ones_like(norms))


def test_runs_fall_on_the_fastest_turn_and_only_in_the_share_of_windows_asked():
    q = _maps(64, 32, seed=1)
    # every window's root turns fastest at frame 20
    root = q[:, :, :4].clone()
    root[:, 21:] = root[:, 20:21].expand(-1, 11, -1)
    root[:, 20] = torch.tensor([0.0, 1.0, 0.0, 0.0])
    q[:, :, :4] = root
    assert (root_turn_speed(q).argmax(1) >= 19).all()
    g = torch.Generator().manual_seed(0)
    assert not gap_masks(q, 0.0, g).any()
    drop = gap_masks(q, 1.0, g)
    assert drop.any(1).all()
    on_turn = drop[:, 19] | drop[:, 20]
    assert on_turn.float().mean() > 0.55  # two in three windows centre their run there
    runs = [max(len(r) for r in np.split(np.flatnonzero(d), np.flatnonzero(np.diff(np.flatnonzero(d)) > 1) + 1))
            for d in drop.numpy()]  # fmt: skip
    assert min(runs) >= RUN_FRAMES[0]
    half = gap_masks(q, 0.5, torch.Generator().manual_seed(1)).any(1).float().mean()
    assert 0.3 < half < 0.7


def test_masked_windows_lose_their_confidence_and_world_map_where_dropped():
    q = _maps(8, 24, seed=2)
    conf = torch.rand(8, 24, 15)
    q_w, v_w = _maps(8, 24, seed=3), torch.ones(8, 24, 15)
    q2, c2, w2, v2 = mask_windows(q, conf, q_w, v_w, q, 1.0, torch.Generator().manual_seed(0))
    dropped = c2.sum(-1) == 0
    assert dropped.any() and (v2[dropped] == 0).all() and (v2[~dropped] == 1).all()
    rest = torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(15)
    assert torch.equal(w2[dropped], rest.expand(int(dropped.sum()), 60))
    assert torch.equal(q2[~dropped], q[~dropped]) and not torch.equal(q2[dropped], q[dropped])
    same = mask_windows(q, conf, None, None, q, 0.0, torch.Generator())
    assert same[0] is q and same[1] is conf
