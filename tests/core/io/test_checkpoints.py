"""The pieces of capture --resume and of the chunked detection pass, without a video: the
checkpoint store (keys, damaged files), the chunk plan, the stitching's identity check and the
detections' round trip through a checkpoint."""

import numpy as np
import pytest

from challencap_blender.core.detect import detection
from challencap_blender.core.detect.detection import (
    Detections,
    auto_workers,
    chunk_name,
    detections_arrays,
    detections_from_arrays,
    plan_chunks,
    same_person,
)
from challencap_blender.core.detect.silhouette import Silhouettes
from challencap_blender.core.io.checkpoints import CHECKPOINT_FOLDER, Checkpoints
from challencap_blender.core.model.skeleton import JOINT_INDEX, NUM_JOINTS
from challencap_blender.core.util.digest import digest


def test_a_checkpoint_comes_back_only_for_its_own_key_and_only_when_resuming(tmp_path):
    store = Checkpoints.in_output(tmp_path)
    assert store.folder == tmp_path / CHECKPOINT_FOLDER
    arrays = {"quats": np.random.default_rng(0).normal(size=(5, 15, 4)), "skipped": None}
    store.save("fit", "key-a", arrays, {"note": "x"})
    assert store.load("fit", "key-a") is None  # not resuming: computed afresh
    resumed = Checkpoints.in_output(tmp_path, resume=True)
    got, meta = resumed.load("fit", "key-a")
    np.testing.assert_array_equal(got["quats"], arrays["quats"])  # bit for bit
    assert "skipped" not in got and meta == {"note": "x"}
    assert resumed.load("fit", "key-b") is None  # other inputs or options
    assert resumed.load("hybrid", "key-a") is None
    assert resumed.loaded == ["fit"]
    assert resumed.stages() == ["fit"]
    resumed.clear()
    assert not store.folder.exists() and store.stages() == []


def test_a_damaged_checkpoint_is_computed_again_not_an_error(tmp_path):
    store = Checkpoints(tmp_path / "ck", resume=True)
    store.save("fit", "k", {"a": np.arange(3)})
    path = store.path("fit")
    path.write_bytes(path.read_bytes()[:40])  # a crash mid-write cannot do this (atomic), a bad disk can
    assert store.load("fit", "k") is None
    path.write_bytes(b"not a zip at all")
    assert store.load("fit", "k") is None


def test_digest_tells_arrays_apart_by_values_dtype_and_shape():
    a = np.arange(6, dtype=float)
    assert digest(a) == digest(a.copy())
    assert digest(a) != digest(a.reshape(2, 3))
    assert digest(a) != digest(a.astype(np.float32))
    b = a.copy()
    b[3] += 1e-12
    assert digest(a) != digest(b)
    assert digest({"x": 1, "y": [1, 2]}) == digest({"y": [1, 2], "x": 1})


@pytest.mark.parametrize("count,workers", [(100, 1), (1000, 2), (1001, 3), (20000, 2), (50, 4), (31000, 1)])
def test_chunks_cover_every_frame_once_with_a_warm_up_before_each_but_the_first(count, workers):
    chunks = plan_chunks(count, workers, chunk_frames=9000, warmup=30)
    kept = [i for c in chunks for i in c.keep]
    assert kept == list(range(count))
    assert chunks[0].first == 0
    for c in chunks[1:]:
        assert c.first == c.keep.start - 30
        assert len(c.keep) >= 60  # longer than twice its warm-up
    assert max(len(c.keep) for c in chunks) <= 9000 or len(chunks) == 1
    if workers > 1 and count >= 2 * 60 * workers:
        assert len(chunks) % workers == 0  # no process idles while the last chunks run
    assert len({chunk_name(c) for c in chunks}) == len(chunks)
    decoded = [c.keep.stop - c.first for c in chunks]  # every process decodes as many frames
    assert max(decoded) - min(decoded) <= 1, decoded


def test_short_clips_stay_in_one_stream(monkeypatch):
    assert auto_workers(detection.PARALLEL_MIN_FRAMES - 1, 8) == 1
    assert auto_workers(10_000, 3) == 3
    monkeypatch.setattr(detection, "thread_budget", lambda: 16)
    assert auto_workers(10_000) == detection.MAX_AUTO_WORKERS
    monkeypatch.setattr(detection, "thread_budget", lambda: 1)  # a budget of one core: one stream
    assert auto_workers(10_000) == 1


def _person(T, centre, torso=100.0, rng=None):
    """Detections of one standing person (T frames) with their torso's centre at ``centre`` px."""
    kp = np.zeros((T, NUM_JOINTS, 2))
    cx, cy = centre
    for name, (dx, dy) in {
        "l_shoulder": (20, -torso / 2), "r_shoulder": (-20, -torso / 2), "l_hip": (15, torso / 2),
        "r_hip": (-15, torso / 2),
    }.items():  # fmt: skip
        kp[:, JOINT_INDEX[name]] = (cx + dx, cy + dy)
    if rng is not None:
        kp += rng.normal(0, 2.0, kp.shape)
    conf = np.ones((T, NUM_JOINTS))
    return Detections(kp, conf, None, np.zeros((T, NUM_JOINTS, 3)), {})


def test_the_stitch_tells_the_same_person_from_someone_else(rng):
    a = _person(30, (500, 400), rng=rng)
    assert same_person(a, _person(30, (505, 398), rng=rng)) is True  # the same person, other noise
    assert same_person(a, _person(30, (800, 400), rng=rng)) is False  # a bystander 3 torsos away
    nobody = _person(30, (500, 400))
    nobody.confidence[:] = 0.0
    assert same_person(a, nobody) is None  # nothing to compare: accepted as it is


def test_detections_round_trip_through_a_checkpoint(tmp_path, rng):
    T = 7
    d = _person(T, (300, 200), rng=rng)
    masks = rng.random((T, 16, 9)) > 0.5
    masks[2] = False
    d.silhouettes = Silhouettes(masks, 0.125, (72, 128))
    d.landmarks, d.landmarks_world = rng.normal(size=(T, 33, 3)), rng.normal(size=(T, 33, 3))
    d.timings = {"decode": 1.5, "detect": 2.5}
    store = Checkpoints(tmp_path, resume=True)
    store.save("detect-0000000-0000007", "k", detections_arrays(d))
    back = detections_from_arrays(store.load("detect-0000000-0000007", "k")[0])
    for name in ("keypoints", "confidence", "world", "landmarks", "landmarks_world"):
        np.testing.assert_array_equal(getattr(back, name), getattr(d, name))
    np.testing.assert_array_equal(back.silhouettes.masks, masks)
    np.testing.assert_array_equal(back.silhouettes.valid, d.silhouettes.valid)
    assert back.silhouettes.scale == 0.125 and back.silhouettes.image_size == (72, 128)
    assert back.hands_world is None and back.timings == {"decode": 1.5, "detect": 2.5}
