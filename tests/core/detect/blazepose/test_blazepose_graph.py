"""The pose graph's geometry and filters hold their properties on synthetic input."""

import math

import cv2
import numpy as np
import pytest

from challencap_blender.core.detect.blazepose import filters, graph, hands


def test_ssd_anchors_count_and_cover_the_tensor():
    pose = graph.ssd_anchors()
    palm = graph.ssd_anchors(hands.PALM_SIZE, strides=(8, 16, 16, 16))
    assert pose.shape == (2254, 2) and palm.shape == (2016, 2)  # the detectors' output rows
    for a in (pose, palm):
        assert (a > 0).all() and (a < 1).all()
    assert np.allclose(pose[0], [0.5 / 28, 0.5 / 28]) and np.allclose(pose[-1], [6.5 / 7, 6.5 / 7])


def test_weighted_nms_merges_overlaps_by_score_and_keeps_apart_what_is_apart():
    box = np.array([[0.1, 0.1, 0.5, 0.5], [0.12, 0.1, 0.52, 0.5], [0.6, 0.6, 0.9, 0.9]])
    kp = np.stack([box[:, :2], box[:, 2:]], axis=1)
    score = np.array([0.9, 0.6, 0.8])
    out_box, out_kp, out_score = graph.weighted_nms(box, kp, score)
    assert np.allclose(out_score, [0.9, 0.8])
    assert np.allclose(out_box[0], (0.9 * box[0] + 0.6 * box[1]) / 1.5)  # the score-weighted mean
    assert np.allclose(out_kp[1], kp[2])
    empty = graph.weighted_nms(np.zeros((0, 4)), np.zeros((0, 7, 2)), np.zeros(0))
    assert empty[1].shape == (0, 7, 2)


def test_decode_puts_each_box_and_keypoint_on_its_anchor():
    anchors = graph.ssd_anchors()
    raw = np.zeros((len(anchors), 12), np.float32)
    raw[5, 2:4] = 22.4  # a 0.1 x 0.1 box centred on anchor 5
    raw[5, 4:6] = [2.24, -2.24]  # keypoint 0 at +0.01, -0.01 from it
    scores = np.full((len(anchors), 1), -10.0, np.float32)
    scores[5] = 3.0
    box, kp, score = graph.decode_detections(raw, scores, anchors, 0.5)
    assert len(score) == 1 and math.isclose(score[0], 1 / (1 + math.exp(-3.0)), rel_tol=1e-6)
    assert np.allclose(box[0], [*anchors[5] - 0.05, *anchors[5] + 0.05], atol=1e-6)
    assert np.allclose(kp[0, 0], anchors[5] + [0.01, -0.01], atol=1e-6)


def test_the_roi_points_from_start_to_end_and_is_square_in_pixels():
    size = (1080, 1920)
    upright = graph.roi_from_points(np.array([0.5, 0.6]), np.array([0.5, 0.5]), size)  # end straight above
    assert abs(upright.rotation) < 1e-12
    assert math.isclose(upright.width * size[0], 2 * 0.1 * size[1] * graph.ROI_SCALE)
    assert math.isclose(upright.width * size[0], upright.height * size[1])
    lying = graph.roi_from_points(np.array([0.5, 0.5]), np.array([0.6, 0.5]), size)  # end to the right
    assert math.isclose(lying.rotation, math.pi / 2)


@pytest.mark.parametrize("rotation", [0.0, 0.7, -2.5])
def test_landmarks_projected_out_of_the_crop_land_where_the_crop_took_them_from(rotation):
    size = (640, 480)
    rect = graph.Rect(0.45, 0.55, 0.5, 0.5 * 640 / 480, rotation)
    matrix = graph.crop_matrix(rect, size, 256)  # image px -> crop px
    crop_points = np.array([[10.0, 20.0], [128.0, 128.0], [250.0, 3.0]])
    image_points = graph.project_landmarks(np.c_[crop_points / 256, np.zeros(3)], rect)[:, :2] * size
    back = cv2.perspectiveTransform(image_points[None].astype(np.float64), matrix.astype(np.float64))[0]
    assert np.allclose(back, crop_points, atol=1e-3)


def test_the_mask_warps_back_onto_the_crops_footprint():
    size = (320, 240)
    rect = graph.Rect(0.5, 0.5, 0.5, 0.5 * 320 / 240, 0.3)
    full = graph.mask_to_image(np.ones((256, 256), np.float32), rect, size)
    coarse = graph.mask_to_image(np.ones((256, 256), np.float32), rect, size, (160, 120))
    side = 0.5 * 320
    assert abs(full.sum() - side * side) / (side * side) < 0.02  # the rotated square's area, px
    assert abs(coarse.sum() * 4 - side * side) / (side * side) < 0.03


def test_one_euro_passes_a_constant_and_follows_a_step_faster_when_it_moves_fast():
    f = filters.OneEuro(min_cutoff=0.05, beta=80.0)
    assert np.allclose([f(t / 30, np.array([3.0])) for t in range(1, 5)], 3.0)
    slow, fast = filters.OneEuro(0.05, 0.0), filters.OneEuro(0.05, 80.0)
    for f in (slow, fast):
        f(1 / 30, np.array([0.0]), 1.0)
    assert fast(2 / 30, np.array([1.0]), 1.0)[0] > 5 * slow(2 / 30, np.array([1.0]), 1.0)[0] > 0
    assert f(2 / 30, np.array([7.0]))[0] == 7.0  # a repeated timestamp passes the value unfiltered


def test_mask_smoothing_keeps_certain_pixels_and_blends_uncertain_ones():
    current = np.array([[0.0, 1.0, 0.5]], np.float32)
    previous = np.array([[1.0, 0.0, 1.0]], np.float32)
    out = filters.smooth_mask(current, previous, ratio=0.7)
    assert np.allclose(out[0, :2], current[0, :2], atol=1e-3) and math.isclose(out[0, 2], 0.5 + 0.5 * 0.7, rel_tol=1e-5)
    assert filters.smooth_mask(current, None) is current


def test_hand_roi_from_landmarks_is_centred_on_the_hand_and_turned_along_it():
    # an upright hand: wrist below, fingers above, in a square image
    points = np.zeros((21, 3))
    points[:, 0] = 0.5 + np.linspace(-0.05, 0.05, 21)
    points[:, 1] = np.linspace(0.7, 0.3, 21)
    rect = hands.landmarks_rect(points, (224, 224))
    assert abs(graph.normalize_radians(rect.rotation)) < 0.3
    assert 0.3 < rect.y_center < 0.7 and rect.width > 0.4


def test_streams_stepped_together_equal_each_stream_alone():
    from challencap_blender.core.detect.blazepose.solution import BlazePose
    from challencap_blender.core.detect.video import iter_frames
    from challencap_blender.core.pipeline.demo import demo_clip

    frames = [f for _, f in iter_frames(demo_clip()[0], range(12))]
    alone = [BlazePose(), BlazePose()]
    together = BlazePose(streams=2)
    for t in range(6):
        pair = [frames[t], frames[6 + t]]  # two chunks of the clip, stepped in lockstep
        a = [alone[k].process(pair[k]) for k in range(2)]
        b = together.process_streams({0: pair[0], 1: pair[1]})
        for k in range(2):
            assert np.allclose(a[k].landmarks, b[k].landmarks, atol=2e-4)  # batch float order only
    assert together.process_streams({1: frames[0]})[1] is not None  # one stream steps, the other waits
    with pytest.raises(ValueError, match="stream 2"):
        together.process_streams({2: frames[0]})
