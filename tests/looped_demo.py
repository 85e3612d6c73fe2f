"""The demo clip played forth and back (real footage, a continuous motion) for the chunked
detection tests, and their one check: chunks give one stream's keypoints."""

from pathlib import Path

import numpy as np


def looped_demo(path: Path, frames: int) -> Path:
    """The demo clip forth and back to ``frames`` frames, written to ``path`` (.mp4)."""
    import cv2

    from challencap_blender.core.pipeline import demo_clip
    from challencap_blender.core.video import iter_frames, probe

    video, _ = demo_clip()
    info = probe(video)
    images = [im for _, im in iter_frames(video, rgb=False)]
    order = (list(range(len(images))) + list(range(len(images) - 2, 0, -1)))[:frames]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), info.fps, (info.width, info.height))
    for i in order:
        writer.write(images[i])
    writer.release()
    return path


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
