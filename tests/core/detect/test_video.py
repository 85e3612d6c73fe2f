import numpy as np
import pytest

from challencap_blender.core.detect.video import VideoError, iter_frames, parse_frame_range, probe


@pytest.fixture
def small_video(tmp_path):
    import cv2

    path = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (64, 48))
    for i in range(12):
        frame = np.full((48, 64, 3), i * 20, np.uint8)
        writer.write(frame)
    writer.release()
    return path


def test_probe_and_stream(small_video):
    info = probe(small_video)
    assert (info.width, info.height, info.fps, info.frame_count) == (64, 48, 25.0, 12)
    frames = list(iter_frames(small_video, range(3, 9, 2)))
    assert [i for i, _ in frames] == [3, 5, 7]
    assert frames[0][1].shape == (48, 64, 3) and frames[0][1].dtype == np.uint8
    # brightness tells the frames apart: the right ones were decoded
    assert abs(float(frames[1][1].mean()) - 100) < 8


def test_missing_unreadable_and_empty_videos_are_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="video not found"):
        probe(tmp_path / "nope.mp4")
    bad = tmp_path / "notes.mp4"
    bad.write_text("this is not a video")
    with pytest.raises(VideoError):
        probe(bad)
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    with pytest.raises(VideoError):
        probe(empty)
    with pytest.raises(VideoError, match="not a video file"):
        probe(tmp_path)


def test_frame_ranges():
    assert parse_frame_range(None, 10) == range(10)
    assert parse_frame_range("2:5", 10) == range(2, 5)
    assert parse_frame_range(":-2", 10) == range(0, 8)
    assert parse_frame_range("7:", 10) == range(7, 10)
    with pytest.raises(ValueError, match="A:B"):
        parse_frame_range("5", 10)
    with pytest.raises(ValueError, match="selects no frames"):
        parse_frame_range("20:30", 10)
