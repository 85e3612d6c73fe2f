"""Our BlazePose equals mediapipe 0.10.21's legacy solutions (the test oracle; skipped where it
is not installed, as in the NumPy 2 tier) on real video: the demo clip, video mode."""

import numpy as np
import pytest

from challencap_blender.core.detect.blazepose.hands import BlazeHand
from challencap_blender.core.detect.blazepose.solution import BlazePose, PoseSettings
from challencap_blender.core.detect.silhouette import downsample_mask
from challencap_blender.core.detect.video import iter_frames
from challencap_blender.core.pipeline.demo import demo_clip

mp = pytest.importorskip("mediapipe")
pytestmark = pytest.mark.slow
FRAMES = 40


def _frames():
    video, _ = demo_clip()
    return [f for _, (_, f) in zip(range(FRAMES), iter_frames(video), strict=False)]


@pytest.fixture(scope="module")
def frames():
    return _frames()


@pytest.mark.parametrize("static", [True, False], ids=["still", "video"])
def test_pose_landmarks_world_visibility_and_masks_equal_mediapipes(frames, static):
    ours = BlazePose(PoseSettings(static_image_mode=static, mask_max_side=512))
    theirs = mp.solutions.pose.Pose(static_image_mode=static, model_complexity=1, enable_segmentation=True)
    px, world, vis, iou = [], [], [], []
    for frame in frames:
        h, w = frame.shape[:2]
        a, b = ours.process(frame), theirs.process(frame)
        assert a is not None and b.pose_landmarks is not None
        lm = b.pose_landmarks.landmark
        px.append(np.linalg.norm(a.landmarks[:, :2] * [w, h] - [[p.x * w, p.y * h] for p in lm], axis=1))
        world.append(np.linalg.norm(a.world - [[p.x, p.y, p.z] for p in b.pose_world_landmarks.landmark], axis=1))
        vis.append(np.abs(a.visibility - [p.visibility for p in lm]))
        ma, mb = downsample_mask(a.mask, image_size=(w, h)), downsample_mask(b.segmentation_mask)
        iou.append((ma & mb).sum() / (ma | mb).sum())
    px, world, vis = map(np.concatenate, (px, world, vis))
    if static:  # no tracking loop to carry float rounding from frame to frame
        assert np.median(px) < 0.05 and px.max() < 2.0  # a heatmap window edge can still flip a point
    assert np.median(px) < 1.0 and np.percentile(px, 99) < 4.0
    assert np.median(world) < 0.002 and np.median(vis) < 0.02
    assert min(iou) >= 0.98


def test_hand_landmarks_equal_mediapipes(frames):
    import cv2

    from challencap_blender.core.detect.fingers import hand_box

    pose = BlazePose()
    ours, theirs = BlazeHand(), mp.solutions.hands.Hands(max_num_hands=1, model_complexity=1)
    px, world = [], []
    for frame in frames:
        h, w = frame.shape[:2]
        p = pose.process(frame)
        box = hand_box(np.c_[p.landmarks[:, :2] * [w, h], p.visibility], "r", (w, h))
        if box is None:
            continue
        x0, y0, x1, y1 = box.astype(int)
        crop = cv2.resize(np.ascontiguousarray(frame[y0:y1, x0:x1]), (224, 224))
        a, b = ours.process(crop), theirs.process(crop)
        if a is None or not b.multi_hand_landmarks:
            continue
        px.append(
            np.linalg.norm(
                a.landmarks[:, :2] * 224 - [[q.x * 224, q.y * 224] for q in b.multi_hand_landmarks[0].landmark], axis=1
            )
        )
        world.append(
            np.linalg.norm(a.world - [[q.x, q.y, q.z] for q in b.multi_hand_world_landmarks[0].landmark], axis=1)
        )
    assert len(px) > FRAMES // 2
    px, world = np.concatenate(px), np.concatenate(world)
    assert np.median(px) < 1.0 and np.median(world) < 0.002
