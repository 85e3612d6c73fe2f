import json

import numpy as np
import pytest

from challencap_blender.core.detect.keypoints import (
    SPINE_CONFIDENCE_SCALE,
    PoseDetector,
    SubjectTracker,
)
from challencap_blender.core.detect.openpose import load_openpose, save_openpose
from challencap_blender.core.model.skeleton import JOINT_INDEX, NUM_JOINTS

J = JOINT_INDEX


def _person(rng, centre, height):
    """A plausible standing person's 15 keypoints (px) around ``centre``, ``height`` px tall."""
    base = np.array(
        [
            [0, 0],
            [0, -0.15],
            [0, -0.3],
            [0.1, -0.3],
            [0.15, -0.15],
            [0.18, 0],
            [-0.1, -0.3],
            [-0.15, -0.15],
            [-0.18, 0],
            [0.06, 0],
            [0.07, 0.25],
            [0.07, 0.5],
            [-0.06, 0],
            [-0.07, 0.25],
            [-0.07, 0.5],
        ]
    )
    kp = np.asarray(centre) + base * height + rng.normal(0, 1, (15, 2))
    kp[J["pelvis"]] = 0.5 * (kp[J["l_hip"]] + kp[J["r_hip"]])
    kp[J["neck"]] = 0.5 * (kp[J["l_shoulder"]] + kp[J["r_shoulder"]])
    kp[J["spine"]] = 0.5 * (kp[J["pelvis"]] + kp[J["neck"]])
    return kp, rng.uniform(0.6, 1.0, 15)


def test_openpose_round_trip(tmp_path, rng):
    people = [_person(rng, (500 + 3 * t, 600), 800) for t in range(6)]
    save_openpose(tmp_path, [[p] for p in people])
    kp, conf = load_openpose(tmp_path)
    assert kp.shape == (6, NUM_JOINTS, 2) and conf.shape == (6, NUM_JOINTS)
    for t, (k, c) in enumerate(people):
        direct = [i for i in range(NUM_JOINTS) if i != J["spine"]]
        np.testing.assert_allclose(kp[t, direct], k[direct], atol=1e-3)
        np.testing.assert_allclose(conf[t, direct], c[direct], atol=1e-4)
        # spine: midpoint of the measured pelvis and neck, at reduced confidence
        np.testing.assert_allclose(kp[t, J["spine"]], 0.5 * (kp[t, J["pelvis"]] + kp[t, J["neck"]]))
        assert conf[t, J["spine"]] == pytest.approx(
            SPINE_CONFIDENCE_SCALE * min(conf[t, J["pelvis"]], conf[t, J["neck"]])
        )
    # a frame range picks files by the frame number in their names; missing frames are empty
    sub, sub_conf = load_openpose(tmp_path, range(2, 8))
    np.testing.assert_allclose(sub[:4], kp[2:6])
    assert (sub_conf[4:] == 0).all()
    with pytest.raises(ValueError, match="no keypoint file"):
        load_openpose(tmp_path, range(100, 110))


def test_openpose_keeps_the_main_subject_not_the_bystander(tmp_path, rng):
    frames = []
    for t in range(8):
        subject = _person(rng, (500 + 5 * t, 700), 900)
        bystander = _person(rng, (150, 400), 300)
        people = [bystander, subject] if t % 2 else [subject, bystander]
        if t == 4:
            people = [bystander]  # the subject is hidden: nobody, rather than the bystander
        if t == 5:
            people = []
        frames.append(people)
    save_openpose(tmp_path, frames)
    kp, conf = load_openpose(tmp_path)
    for t in range(8):
        if t in (4, 5):
            assert (conf[t] == 0).all()
        else:
            assert abs(kp[t, J["pelvis"], 0] - (500 + 5 * t)) < 10


def test_openpose_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_openpose(tmp_path / "missing")
    with pytest.raises(ValueError, match="no OpenPose"):
        load_openpose(tmp_path)
    (tmp_path / "f_000000000000_keypoints.json").write_text("{not json")
    with pytest.raises(ValueError, match="not an OpenPose JSON"):
        load_openpose(tmp_path)
    (tmp_path / "f_000000000000_keypoints.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [1, 2, 3]}]}))
    with pytest.raises(ValueError, match="BODY_25 needs 75"):
        load_openpose(tmp_path)


def test_subject_tracker_first_pick_is_the_largest_person(rng):
    tracker = SubjectTracker()
    small, big = _person(rng, (100, 300), 200), _person(rng, (600, 700), 900)
    assert tracker.choose([small, big]) == 1
    assert tracker.choose([_person(rng, (610, 700), 900), small][::-1]) == 1


def test_subject_tracker_refuses_whoever_walks_in_front_and_finds_the_subject_where_they_went(rng):
    """A subject walking left at 8 px a frame; a nearer person (torso 1.8x) steps in front and
    the subject is hidden for 12 frames: the nearer one is never taken, neither at once nor
    creeping up over several frames, and the subject is found again where their speed took them.
    A bow (the torso shortened to 40 %) is still the subject."""
    tracker = SubjectTracker(keep=True)
    x = 600.0
    for _ in range(10):
        assert tracker.choose([_person(rng, (x, 400), 300)]) == 0
        x -= 8.0
    assert abs(tracker.velocity[0] + 8.0) < 2.0
    near = _person(rng, (x, 420), 540)
    assert tracker.choose([near]) is None  # in front of them: larger
    for k in range(1, 5):  # the video tracker sliding from one onto the other: a first step is like growing
        took = tracker.choose([_person(rng, (x - 3 * k, 400 + 5 * k), 300 + 60 * k)])
        assert took is None or k == 1
    for _ in range(7):
        assert tracker.choose([]) is None
    x -= 12 * 8.0
    expected = tracker.expected_box()
    assert abs((expected[0] + expected[2]) / 2 - x) < 40.0  # where they should be by now
    assert tracker.choose([near, _person(rng, (x, 400), 300)]) == 1
    kp, conf = _person(rng, (x - 8, 400), 300)
    kp[[3, 6], 1] = 0.4 * kp[[3, 6], 1] + 0.6 * kp[[9, 12], 1]  # a bow: shoulders towards the hips, 40 % left
    assert tracker.choose([(kp, conf)]) == 0


def test_subject_tracker_finds_the_subject_again_after_only_part_of_them_was_seen(rng):
    """Passing behind someone, the subject is seen only from the hips up for a few frames,
    then as scraps of detections around their head: where they are expected keeps their full
    size, so they are found again where they come out (were it the last scrap's box, the whole
    person would overlap it too little)."""
    tracker = SubjectTracker(keep=True)
    x = 600.0
    for _ in range(20):
        assert tracker.choose([_person(rng, (x, 400), 300)]) == 0
        x -= 8.0
    for _ in range(3):  # only the upper body: the legs have no confidence
        kp, conf = _person(rng, (x, 400), 300)
        conf[[10, 11, 13, 14]] = 0.0
        assert tracker.choose([(kp, conf)]) == 0
        x -= 8.0
    for _ in range(10):
        kp, conf = _person(rng, (x, 330), 80)  # a scrap where the head was (its torso a quarter of theirs)
        tracker.choose([(kp, conf)])
        x -= 8.0
    expected = tracker.expected_box()
    assert expected[3] - expected[1] > 200  # their full height (240 px), not the last glimpse's
    assert tracker.choose([_person(rng, (x, 400), 300)]) == 0


@pytest.fixture(scope="module")
def demo_frames():
    from challencap_blender.core.detect.video import iter_frames
    from challencap_blender.core.pipeline.demo import demo_clip

    video, _ = demo_clip()
    return [f for _, f in iter_frames(video, range(0, 6))]


def test_mediapipe_finds_the_performer_and_nobody_in_a_blank_frame(demo_frames):
    with PoseDetector() as det:
        results = [det.detect(f) for f in demo_frames]
        blank_kp, blank_conf = det.detect(np.zeros_like(demo_frames[0]))
    for kp, conf in results:
        assert (conf[[J["l_shoulder"], J["r_hip"], J["l_knee"]]] > 0.8).all()
        # the performer stands in the middle of the portrait frame (the bystander is at x < 200)
        assert 300 < kp[J["pelvis"], 0] < 700 and 500 < kp[J["pelvis"], 1] < 1000
        assert kp[J["neck"], 1] < kp[J["pelvis"], 1] < kp[J["l_ankle"], 1]
        # facing the camera: the left shoulder is on the image's right
        assert kp[J["l_shoulder"], 0] > kp[J["r_shoulder"], 0]
    with PoseDetector() as det:
        kp, conf = det.detect(np.zeros_like(demo_frames[0]))
    assert (conf == 0).all() and np.isfinite(kp).all()
    assert det.last_mask is None and np.isnan(det.last_world).all()


def test_mediapipe_mask_and_world_joints_belong_to_the_performer(demo_frames):
    from challencap_blender.core.detect.silhouette import mask_shape

    h, w = demo_frames[0].shape[:2]
    (mh, mw), scale = mask_shape((w, h))
    with PoseDetector() as det:
        for frame in demo_frames[:3]:
            kp, conf = det.detect(frame)
            mask, world = det.last_mask, det.last_world
            assert mask.shape == (mh, mw) and 0.02 < mask.mean() < 0.4
            for j in ("pelvis", "neck", "l_knee"):  # the subject's joints are inside the mask
                u, v = ((kp[J[j]] + 0.5) * scale - 0.5).round().astype(int)
                assert mask[v, u], j
            # the bystander (x < 200 px) is not in the subject's mask
            assert not mask[:, : int(150 * scale)].any()
            # metric, hip-centred, y down: the neck is 0.4-0.7 m above the pelvis
            assert np.linalg.norm(world[J["pelvis"]]) < 0.02
            assert 0.4 < world[J["pelvis"], 1] - world[J["neck"], 1] < 0.7


def test_frames_are_shrunk_for_the_tracker_but_answered_in_the_frames_own_pixels(demo_frames):
    """Shrunk to 960 px for the tracker (``input_max_side``), the keypoints and mask are still
    those of the decoded frame, within a few pixels of the tracker fed the whole 1080 x 1920."""
    from challencap_blender.core.detect.silhouette import mask_shape
    from challencap_blender.core.util.images import fit_within

    frame, side = demo_frames[0], 960
    small = fit_within(frame, side)
    assert max(small.shape[:2]) == side < max(frame.shape[:2])
    assert small.shape[0] / small.shape[1] == pytest.approx(frame.shape[0] / frame.shape[1], rel=0.01)
    assert fit_within(small, side) is small
    odd = np.ascontiguousarray(frame[:1917, :1001])  # sizes that do not halve evenly
    found = {}
    for max_side in (0, side):
        with PoseDetector(input_max_side=max_side) as det:
            for f in demo_frames[:3]:
                kp, conf = det.detect(f)
            found[max_side] = kp, conf, det.last_mask
        with PoseDetector(input_max_side=max_side) as det:
            det.detect(odd)
            assert det.last_mask.shape == mask_shape((1001, 1917))[0]
    (kp0, conf0, mask0), (kp1, conf1, mask1) = found[0], found[side]
    ok = (conf0 > 0.5) & (conf1 > 0.5)
    assert ok.sum() >= 12
    assert np.median(np.linalg.norm(kp1 - kp0, axis=-1)[ok]) < 5.0  # px of the 1920 px frame
    assert (mask0 & mask1).sum() / (mask0 | mask1).sum() > 0.9


def _walking_person(rng, T=80):
    """A person walking across the frame, arms and legs swinging: (T, 15, 2) px, (T, 15)."""
    frames = [_person(rng, (500 + 4 * t, 700), 900) for t in range(T)]
    kp = np.stack([k for k, _ in frames])
    conf = np.stack([c for _, c in frames])
    swing = 60 * np.sin(np.arange(T) / 6)
    for side, sign in (("l", 1), ("r", -1)):
        kp[:, J[f"{side}_wrist"], 0] += sign * swing
        kp[:, J[f"{side}_ankle"], 0] -= sign * swing
        kp[:, J[f"{side}_knee"], 0] -= 0.5 * sign * swing
    return kp, conf


def test_label_swaps_are_undone_per_half_but_real_turns_kept(rng):
    from challencap_blender.core.detect.keypoints import fix_label_flips
    from challencap_blender.core.model.skeleton import LEFT_RIGHT_SWAP, LEGS_SWAP, UPPER_SWAP

    kp, conf = _walking_person(rng)
    bad = kp.copy()
    bad[20:35] = bad[20:35][:, LEFT_RIGHT_SWAP]  # the whole body, 15 frames (whole-frame BlazePose)
    bad[41] = bad[41][UPPER_SWAP]  # the crop path: the arms a frame before the legs...
    bad[42:60] = bad[42:60][:, LEFT_RIGHT_SWAP]  # ...then the whole body
    bad[66:70] = bad[66:70][:, LEGS_SWAP]  # the legs alone
    low = conf.copy()
    low[50] = 0.05  # a frame the detector is unsure of, inside a run
    fixed, _, flips = fix_label_flips(bad, low)
    sure = low.min(1) > 0.1
    np.testing.assert_allclose(fixed[sure], kp[sure])
    want = np.zeros((len(kp), 2), bool)
    want[20:35] = want[42:60] = True
    want[41, 0] = True
    want[66:70, 1] = True
    np.testing.assert_array_equal(flips, want)
    # a clip that starts swapped: the short run is the odd one out
    start = kp.copy()
    start[:12] = start[:12][:, LEFT_RIGHT_SWAP]
    fixed, _, flips = fix_label_flips(start, conf)
    np.testing.assert_allclose(fixed, kp)
    # a performer turning round slowly: left and right genuinely change sides, nothing is swapped
    angles = np.linspace(0, np.pi, len(kp))
    turning = kp.copy()
    centre = turning[:, :1, 0]
    turning[..., 0] = centre + (turning[..., 0] - centre) * np.cos(angles)[:, None]
    _, _, flips = fix_label_flips(turning, conf)
    assert not flips.any()


def test_openpose_keypoints_get_the_same_fix(rng, tmp_path):
    from challencap_blender.core.detect.detection import Detections
    from challencap_blender.core.detect.observations import score_detections
    from challencap_blender.core.detect.openpose import load_openpose, save_openpose
    from challencap_blender.core.model.skeleton import LEFT_RIGHT_SWAP

    kp, conf = _walking_person(rng, 40)
    bad = kp.copy()
    bad[10:25] = bad[10:25][:, LEFT_RIGHT_SWAP]
    save_openpose(tmp_path, [[(k, c)] for k, c in zip(bad, conf, strict=True)])
    loaded, visibility = load_openpose(tmp_path, range(40))
    seen = score_detections(Detections(loaded, visibility, None, None, {}), 30.0, confidence="visibility")
    ok = conf > 0.1
    assert np.median(np.linalg.norm(seen.keypoints - kp, axis=-1)[ok]) < 2.0
    np.testing.assert_array_equal(seen.flips, np.isin(np.arange(40), np.arange(10, 25)))


def _spun(frame: np.ndarray, degrees: float, side: int = 720):
    """The frame shrunk to ``side`` px on its longer side, centred on a black square canvas and
    turned by ``degrees`` about its centre: (image, the (2, 3) affine map from the shrunk frame's px)."""
    import cv2

    from challencap_blender.core.util.images import fit_within

    small = fit_within(frame, side)
    h, w = small.shape[:2]
    canvas = np.zeros((side, side, 3), np.uint8)
    x0, y0 = (side - w) // 2, (side - h) // 2
    canvas[y0 : y0 + h, x0 : x0 + w] = small
    turn = cv2.getRotationMatrix2D((side / 2, side / 2), degrees, 1.0)
    shift = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
    return cv2.warpAffine(canvas, turn, (side, side)), (turn @ shift)


@pytest.fixture(scope="module")
def demo_clip_frames():
    from challencap_blender.core.detect.video import iter_frames
    from challencap_blender.core.pipeline.demo import demo_clip

    video, _ = demo_clip()
    return [f for _, f in iter_frames(video, range(0, 30))]


def test_a_spinning_body_is_tracked_all_the_way_round(demo_clip_frames):
    """The demo performer turned 20 degrees more each frame (a cartwheel's spin in the image):
    the tracker carries its ROI on at the spin and keeps every frame within a few px of the
    upright frame's keypoints turned with it; mediapipe's graph (turned=False) lags the spin
    and loses the body's joints on many frames."""
    from challencap_blender.core.util.images import fit_within

    with PoseDetector(segmentation=False, turned=False) as upright:
        reference = [upright.detect(fit_within(f, 720)) for f in demo_clip_frames]
    good = {}
    for turned in (True, False):
        errors = []
        with PoseDetector(segmentation=False, turned=turned) as det:
            for i, frame in enumerate(demo_clip_frames):
                image, to_image = _spun(frame, 20.0 * i)
                kp, conf = det.detect(image)
                kp0, conf0 = reference[i]
                truth = kp0 @ to_image[:, :2].T + to_image[:, 2]
                ok = (conf > 0.5) & (conf0 > 0.5)
                errors.append(np.median(np.linalg.norm(kp - truth, axis=1)[ok]) if ok.sum() >= 8 else np.inf)
        good[turned] = np.mean(np.array(errors) < 20.0)
    assert good[True] >= 0.95, good
    assert good[False] < good[True] - 0.15, good


def test_a_pose_found_in_a_turned_image_is_put_back_in_the_image(demo_frames):
    from challencap_blender.core.detect.blazepose.solution import BlazePose, PoseSettings, unturned
    from challencap_blender.core.model.metrics import mask_iou

    frame = fit_within_side(demo_frames[0], 640)
    h, w = frame.shape[:2]
    still = BlazePose(PoseSettings(static_image_mode=True, enable_segmentation=True, mask_max_side=160))
    upright = still.process(frame)
    for turns in (1, 2, 3):
        found = unturned(still.process(np.ascontiguousarray(np.rot90(frame, turns))), turns)
        px = np.linalg.norm((found.landmarks[:, :2] - upright.landmarks[:, :2]) * [w, h], axis=1)
        assert np.median(px) < 4.0, turns
        assert np.abs(found.world - upright.world).mean() < 0.03  # metres, the camera's own axes
        assert found.mask.shape == upright.mask.shape
        assert mask_iou(found.mask > 0.5, upright.mask > 0.5) > 0.8
        np.testing.assert_allclose(found.aux[:, :2], upright.aux[:, :2], atol=8.0 / max(w, h))


def fit_within_side(frame: np.ndarray, side: int) -> np.ndarray:
    from challencap_blender.core.util.images import fit_within

    return np.ascontiguousarray(fit_within(frame, side))
