"""The detection pass over overlapping chunks in two processes, on real decoding and mediapipe:
the same keypoints as one stream where one person is in view, and the same person kept across
every seam where two are, whether a chunk's process finds them itself or is detected again
following the previous chunk's person. (Its speed: scripts/bench/detection.py.)"""

import numpy as np
import pytest

from challencap_blender.core.detect import detection
from challencap_blender.core.detect.detection import DetectOptions, detect_video
from challencap_blender.core.util.threads import scoped_budget

pytestmark = pytest.mark.slow  # real video, mediapipe in spawned processes

FRAMES = 120


@pytest.fixture
def small_chunks(monkeypatch):
    """Chunks of a 120-frame clip: two of 60 frames, the second's process starting 15 earlier."""
    monkeypatch.setattr(detection, "PARALLEL_MIN_FRAMES", 10)
    monkeypatch.setattr(detection, "WARMUP_FRAMES", 15)


@pytest.fixture(scope="module")
def two_people(template, tmp_path_factory):
    from support.two_people import two_people_clip

    path = tmp_path_factory.mktemp("two") / "two_people.mp4"
    return path, two_people_clip(template, path, frames=FRAMES)


def _gap(found, joints) -> float:
    seen = found.confidence > 0.3
    return float(np.nanmedian(np.linalg.norm(found.keypoints - joints, axis=-1)[seen]))


@pytest.fixture(scope="module")
def looped(tmp_path_factory):
    from challencap_blender.core.pipeline.demo import looped_demo_clip

    # forth and back: a continuous motion, real footage
    return looped_demo_clip(tmp_path_factory.mktemp("looped") / "looped.mp4", FRAMES)


@pytest.mark.parametrize("side", [0, 640], ids=["as decoded", "shrunk"])
def test_two_chunks_give_one_streams_keypoints_of_the_demo_clip(side, small_chunks, looped):
    """Also with the frames shrunk for the tracker (detect_max_side): the workers shrink them as
    the one stream does (its first chunk is the one stream's exactly, at the same thread count)."""
    from support.looped_demo import assert_like_one_stream

    with scoped_budget(2):  # each chunk on 1 thread of 2: the one stream too, so the first chunk is its bit for bit
        with scoped_budget(detection.chunk_threads(2)):
            one = detect_video(looped, range(FRAMES), DetectOptions(input_max_side=side, workers=1))
        two = detect_video(looped, range(FRAMES), DetectOptions(input_max_side=side, workers=2))
    assert two.timings["chunks"] == 2 and one.timings["chunks"] == 1
    assert two.timings["threads"] == one.timings["threads"] == 1
    assert_like_one_stream(one, two, first_chunk=60)


def test_the_default_pass_is_deterministic_and_one_streams_at_its_thread_count(small_chunks, looped):
    """On 2 cores the default (detect_workers 0) is 2 processes of 1 thread each (the thread
    budget split, not 2 threads each on 2 cores): twice the same landmarks bit for bit, and
    within 0.01 px median of one stream's on the same thread count. (At another thread count
    the float sums differ and video mode's tracking carries that on: ~0.2 px median.)"""
    with scoped_budget(2):
        first = detect_video(looped, range(FRAMES), DetectOptions())
        again = detect_video(looped, range(FRAMES), DetectOptions())
        with scoped_budget(1):
            one = detect_video(looped, range(FRAMES), DetectOptions(workers=1))
    assert first.timings["processes"] == 2 and first.timings["threads"] == 1 and one.timings["threads"] == 1
    np.testing.assert_array_equal(first.landmarks, again.landmarks)
    np.testing.assert_array_equal(first.confidence, again.confidence)
    seen = (first.landmarks[..., 2] > 0.5) & (one.landmarks[..., 2] > 0.5)
    gap = np.linalg.norm(first.landmarks[..., :2] - one.landmarks[..., :2], axis=-1)[seen]
    assert seen.mean() > 0.8 and np.median(gap) < 0.01, np.median(gap)


@pytest.mark.parametrize("follow", ["far", "near", None])
def test_every_chunk_follows_the_same_person(follow, small_chunks, two_people):
    """None: nobody chosen, mediapipe's tracker locks on the far performer (alone at first); the
    second chunk's process, starting where both are in view, may find the near one, and is
    then detected again following the far one."""
    from support.two_people import NEAR_ENTERS

    path, truth = two_people
    box = None
    if follow is not None:
        start = NEAR_ENTERS + 2 if follow == "near" else 0
        joints = truth[follow][start]
        box = np.concatenate([joints.min(0), joints.max(0)])
    frames = range(NEAR_ENTERS + 2 if follow == "near" else 0, FRAMES)
    found = detect_video(path, frames, DetectOptions(subject_box=box, workers=2))
    if follow is None:  # the pinned mediapipe's second-chunk tracker takes the near performer: redone
        assert found.timings["redetected_chunks"] == 1
    expected = follow or "far"
    other = "near" if expected == "far" else "far"
    for name, rows in (("first chunk", slice(0, 50)), ("second chunk", slice(-50, None))):
        part = detection._subset(found, rows)
        wanted, elsewhere = truth[expected][frames][rows], truth[other][frames][rows]
        # the far performer is small: one stream's own error on them is ~20 px late in the clip
        assert _gap(part, wanted) < 40.0 and _gap(part, elsewhere) > 150.0, (name, follow)


def test_a_stream_killed_mid_detection_resumes_from_its_last_segment(monkeypatch, tmp_path):
    """One chunk (a clip under PARALLEL_MIN_FRAMES) saves its work every SEGMENT_SECONDS; killed
    after 70 of 120 frames, a resumed pass takes the saved frames back (the one stream's, bit for
    bit), detects only the rest from WARMUP_FRAMES before it, and matches one stream's keypoints."""
    from support.looped_demo import assert_like_one_stream

    from challencap_blender.core.io.checkpoints import Checkpoints
    from challencap_blender.core.pipeline.demo import looped_demo_clip
    from challencap_blender.core.util.progress import CancelledError

    monkeypatch.setattr(detection, "SEGMENT_SECONDS", 0.3)
    monkeypatch.setattr(detection, "WARMUP_FRAMES", 15)
    path = looped_demo_clip(tmp_path / "looped.mp4", FRAMES)
    one = detect_video(path, range(FRAMES), DetectOptions(workers=1))

    seen = []

    def killed_at_70(_stage, done, _total):
        seen.append(done)
        if done >= 70:
            raise CancelledError("killed")

    with pytest.raises(CancelledError):
        detect_video(path, range(FRAMES), DetectOptions(workers=1), progress=killed_at_70,
                     checkpoints=Checkpoints(tmp_path / "ck"), key="take")  # fmt: skip
    store = Checkpoints(tmp_path / "ck", resume=True)
    segments = [s for s in store.stages() if "-seg-" in s]
    assert segments and all(s.startswith("detect-0000000-0000120-seg-") for s in segments)
    saved_until = max(int(s.rsplit("-", 1)[1]) for s in segments)
    assert 15 < saved_until <= 70

    first_frames, original = [], detection.detect_keypoints

    def counted(video, frames, *args, **kwargs):
        first_frames.append(frames.start)
        return original(video, frames, *args, **kwargs)

    monkeypatch.setattr(detection, "detect_keypoints", counted)
    resumed = detect_video(path, range(FRAMES), DetectOptions(workers=1), checkpoints=store, key="take")
    assert first_frames == [saved_until - 15]  # only the rest, with its warm-up
    assert any("-seg-" in s for s in store.loaded)
    assert_like_one_stream(one, resumed, first_chunk=saved_until)
    assert [s for s in store.stages() if "-seg-" in s] == [] and "detect-0000000-0000120" in store.stages()
