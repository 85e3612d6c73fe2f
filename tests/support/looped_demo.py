"""The chunked detection tests' one check, on the looped demo clip
(core.pipeline.demo.looped_demo_clip): chunks give one stream's keypoints."""

import numpy as np


def assert_like_one_stream(one, chunked, first_chunk: int) -> None:
    """``chunked`` detections match ``one`` stream's within mediapipe's noise (median gap under
    1 % of the body's height, not another track), and its first chunk is one stream's exactly."""
    assert len(chunked.keypoints) == len(one.keypoints) and len(chunked.silhouettes) == len(one.keypoints)
    ok = (one.confidence > 0.5) & (chunked.confidence > 0.5)
    assert ok.mean() > 0.8
    gap = np.linalg.norm(one.keypoints - chunked.keypoints, axis=-1)[ok]
    height = float(np.median(np.ptp(one.keypoints[:, :, 1], axis=1)))  # the body's height in px
    assert np.median(gap) < 0.01 * height, np.median(gap)
    np.testing.assert_array_equal(one.keypoints[:first_chunk], chunked.keypoints[:first_chunk])
