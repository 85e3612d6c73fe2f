"""Holding out part of the reference takes for early stopping: the tail of each long take, or
whole takes when they are short; too little is a clear error."""

import numpy as np
import pytest

from challencap_blender.training.dataset import TakeSet
from challencap_blender.training.finetune import split_holdout


def _takes(lengths):
    T = sum(lengths)
    arrays = {"quats_init": np.arange(T, dtype=float)[:, None, None] * np.ones((1, 15, 4))}
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    clips = [f"v{i}" for i in range(len(lengths))]
    return TakeSet(arrays, offsets, clips, np.zeros((len(lengths), 15, 3)), np.ones((10, 15, 4)), np.array([0, 10]))


def test_long_takes_hold_out_their_tails_short_ones_whole_takes():
    train, held = split_holdout(_takes([200, 100]), 0.2, 32)
    assert list(np.diff(train.offsets)) == [160, 68] and list(np.diff(held.offsets)) == [40, 32]
    assert held.arrays["quats_init"][0, 0, 0] == 160 and len(train.markers) == 10 and len(held.markers) == 0
    train, held = split_holdout(_takes([60, 60, 60]), 0.2, 32)  # 60 frames cannot spare a 32-frame tail
    assert list(np.diff(train.offsets)) == [60, 60] and list(np.diff(held.offsets)) == [60]
    assert held.arrays["quats_init"][0, 0, 0] == 120 and held.clips == ["v2"]  # the last view held out
    assert train.clips == ["v0", "v1"] and len(train.rest_joints) == 2 and len(train.windows(32)) == 2 * 29
    with pytest.raises(ValueError, match="too few to train on one and hold another out"):
        split_holdout(_takes([60, 20]), 0.2, 32)


def test_the_smaller_of_the_references_and_the_replay_is_repeated_to_the_share_asked():
    from challencap_blender.training.finetune import mixed

    small, large = _takes([50, 50]), _takes([400, 400])
    for user, replay in ((small, large), (large, small)):
        both = mixed(user, replay, 0.5)
        user_frames = sum(n for n, c in zip(np.diff(both.offsets), both.clips, strict=True) if c in user.clips and
                          n == np.diff(user.offsets)[0])  # fmt: skip
        assert abs(user_frames / both.offsets[-1] - 0.5) < 0.1, (user_frames, both.offsets[-1])


def test_the_references_marker_frames_are_mixed_to_the_share_asked_and_kept_apart():
    """The discriminator's real motion: the references' marker frames repeated to about the share
    asked among the replay's, each motion its own marker take; none of them: the replay's alone."""
    from challencap_blender.training.finetune import mixed

    user, replay = _takes([50, 50]), _takes([400, 400])
    replay.markers, replay.marker_offsets = np.zeros((90, 15, 4)), np.array([0, 40, 90])
    both = mixed(user, replay, 0.5)
    assert abs(float(both.markers[:, 0, 0].mean()) - 0.5) < 0.1  # the user's are ones, the replay's zeros
    assert both.marker_offsets[-1] == len(both.markers) and set(np.diff(both.marker_offsets)) == {10, 40, 50}
    user.markers, user.marker_offsets = np.zeros((0, 15, 4)), np.zeros(1, np.int64)
    assert len(mixed(user, replay, 0.5).markers) == 90


def test_three_sessions_or_more_hold_out_a_whole_session():
    """Several sessions (performances): the early stop is measured on a session never trained on,
    every view of it; two sessions keep the tail split."""
    data = _takes([200, 200, 200, 200, 200, 200, 200, 200, 200])  # three sessions of three views
    groups = np.repeat([0, 1, 2], 3)
    train, held = split_holdout(data, 0.2, 32, groups)
    assert held.clips == ["v6", "v7", "v8"] and train.clips == [f"v{i}" for i in range(6)]
    assert list(np.diff(held.offsets)) == [200] * 3 and len(train.markers) == 10
    train, held = split_holdout(_takes([200] * 6), 0.2, 32, np.repeat([0, 1], 3))
    assert list(np.diff(held.offsets)) == [40] * 6


def test_with_mocap_alone_the_latest_epoch_within_the_forgetting_tolerance_is_kept():
    import torch

    from challencap_blender.training.finetune import _BestEpoch

    G = torch.nn.Linear(2, 2)
    keeper = _BestEpoch(G, 1.0, patience=2, tolerance=0.05)
    assert not keeper.offer(1, 0.99, G) and not keeper.offer(2, 1.04, G) and keeper.epoch == 2
    assert not keeper.offer(3, 1.2, G) and keeper.offer(4, 1.3, G) and keeper.epoch == 2
    best = _BestEpoch(G, 1.0, patience=2)
    assert not best.offer(1, 0.9, G) and not best.offer(2, 0.95, G) and best.offer(3, 0.92, G) and best.epoch == 1
