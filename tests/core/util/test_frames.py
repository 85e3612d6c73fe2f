"""Per-frame work on long takes in chunks of frames (core/util/frames.py): the same answer."""

import numpy as np
import pytest

from challencap_blender.core.util import frames
from challencap_blender.references import synthetic_motion as synthetic


def test_chunks_give_the_one_call_answer_and_refuse_ragged_inputs():
    a, b = np.arange(23.0)[:, None] * np.ones((1, 3)), np.arange(23)
    one = frames.in_frame_chunks(lambda x, y: (x * 2, x.sum(1) + y), a, b, chunk=100)
    chunked = frames.in_frame_chunks(lambda x, y: (x * 2, x.sum(1) + y), a, b, chunk=5)
    for u, v in zip(one, chunked, strict=False):
        np.testing.assert_array_equal(u, v)
    with pytest.raises(ValueError, match="different lengths"):
        frames.in_frame_chunks(lambda x, y: x, a, b[:-1])


def test_landmarks_flat_feet_and_ground_are_the_same_in_chunks(template, rng, monkeypatch):
    """The long-take stages that pose the body per frame give the same answer chunked."""
    from challencap_blender.core.model import landmarks
    from challencap_blender.core.optimize import ground as floor
    from challencap_blender.core.pipeline import stages

    sk = template.skeleton
    T = 11
    quats = sk.angles_to_quats(synthetic.random_poses(rng, T, 0.4, skeleton=sk), np.tile([np.pi, 0, 0], (T, 1)))
    t = np.tile([0.0, 0.3, 3.0], (T, 1)) + rng.normal(0, 0.05, (T, 3))
    c = rng.uniform(0, 1, (T, 4))
    reg = landmarks.load_landmark_regressor()
    ground = stages.ground_plane(template, quats, t, c)
    whole = (landmarks.posed_landmarks(template, quats, t, reg), floor.flatten_feet(sk, quats, t, c, ground))
    monkeypatch.setattr(frames, "FRAME_CHUNK", 4)
    np.testing.assert_allclose(stages.ground_plane(template, quats, t, c), ground, atol=1e-12)
    np.testing.assert_allclose(landmarks.posed_landmarks(template, quats, t, reg), whole[0], atol=1e-12)
    np.testing.assert_allclose(floor.flatten_feet(sk, quats, t, c, ground), whole[1], atol=1e-12)
