"""The bad-input matrix on the command line (issue 17, part 1, so far): each case ends with exit
code 2 and one line that names the file and says what to do, no traceback, no partial output."""

import errno

import numpy as np
import pytest

from challencap_blender.cli import main


def _run(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err.strip()
    return code, err


def _one_line_error(err: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def bad_videos(tmp_path_factory):
    import cv2

    from challencap_blender.core.pipeline import demo_clip

    folder = tmp_path_factory.mktemp("bad")
    (folder / "zero.mp4").write_bytes(b"")
    (folder / "text.mp4").write_text("this is not a video\n")
    demo, _ = demo_clip()
    (folder / "truncated.mp4").write_bytes(demo.read_bytes()[:20000])
    writer = cv2.VideoWriter(str(folder / "nobody.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (320, 240))
    for _ in range(10):
        writer.write(np.full((240, 320, 3), 120, np.uint8))
    writer.release()
    return folder


@pytest.mark.parametrize(
    "name,message",
    [
        ("missing.mp4", "video not found"),
        ("zero.mp4", "not a video"),
        ("text.mp4", "not a video"),
        ("truncated.mp4", "not a video"),
        ("nobody.mp4", "no person was detected"),
    ],
)
def test_bad_videos_are_one_line_errors_with_nothing_written(bad_videos, tmp_path, capsys, name, message):
    out = tmp_path / "out"
    code, err = _run(capsys, "capture", str(bad_videos / name), "--out", str(out), "--quiet", "--no-blender")
    line = _one_line_error(err)
    assert code == 2 and message in line and name in line, line
    assert not out.exists()  # the folder the run created is gone again


def test_a_person_choice_with_nobody_to_choose_says_where_to_start(bad_videos, tmp_path, capsys):
    code, err = _run(capsys, "capture", str(bad_videos / "nobody.mp4"), "--out", str(tmp_path / "o"), "--person",
                     "2", "--quiet", "--no-blender")  # fmt: skip
    line = _one_line_error(err)
    assert code == 2 and "nobody.mp4" in line and "nobody in the first second" in line and "--frames" in line


def test_an_output_that_is_a_file_fails_before_any_work(tmp_path, capsys):
    file = tmp_path / "taken"
    file.write_text("x")
    for out in (file, file / "sub"):
        code, err = _run(capsys, "capture", "--demo", "--out", str(out), "--quiet", "--no-blender")
        line = _one_line_error(err)
        assert code == 2 and str(file) in line and ("give --out a folder" in line), line
    assert file.read_text() == "x"


def test_a_full_disk_is_one_line_and_leaves_no_partial_file(tmp_path, capsys, monkeypatch):
    """Every output is written under a temporary name and renamed; a disk that fills up (ENOSPC
    at the rename, as a write hook) leaves no temporary twin and no motion.npz (files finished
    before it, such as the overlay, may stay: each is complete)."""
    import os

    from challencap_blender.core import files

    real = os.replace

    def full(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device", str(dst))

    monkeypatch.setattr(files.os, "replace", full)
    out = tmp_path / "out"
    code, err = _run(capsys, "capture", "--demo", "--frames", "40:43", "--stages", "init", "--out", str(out),
                     "--quiet", "--no-blender")  # fmt: skip
    monkeypatch.setattr(files.os, "replace", real)
    line = _one_line_error(err)
    assert code == 2 and "the disk is full writing" in line and "choose another --out" in line, line
    leftovers = sorted(p.name for p in out.rglob("*")) if out.exists() else []
    # no temporary twins, and no motion.npz: it is written last, so it means a complete run
    assert not [n for n in leftovers if ".part" in n or n == "motion.npz"], leftovers
