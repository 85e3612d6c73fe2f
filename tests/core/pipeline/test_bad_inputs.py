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


def test_an_unwritable_output_folder_fails_before_any_work(tmp_path, capsys, monkeypatch):
    """A folder that cannot be written (as root here, where permissions do not stop writes,
    the filesystem's refusal is simulated at the write)."""
    import os
    import pathlib

    locked = tmp_path / "locked"
    locked.mkdir()
    if os.geteuid() == 0:
        original_write, original_mkdir = pathlib.Path.write_bytes, pathlib.Path.mkdir

        def refuse(path):
            if locked in path.parents:
                raise PermissionError(13, "Permission denied", str(path))

        def write_bytes(self, *args):
            refuse(self)
            return original_write(self, *args)

        def mkdir(self, *args, **kwargs):
            refuse(self)
            return original_mkdir(self, *args, **kwargs)

        monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)
        monkeypatch.setattr(pathlib.Path, "mkdir", mkdir)
    else:
        locked.chmod(0o500)
    try:
        for out in (locked, locked / "new"):
            code, err = _run(capsys, "capture", "--demo", "--out", str(out), "--quiet", "--no-blender")
            line = _one_line_error(err)
            assert code == 2 and "cannot write into" in line and "Permission denied" in line, line
    finally:
        locked.chmod(0o700)
    assert list(locked.iterdir()) == []


def test_a_full_disk_is_one_line_and_leaves_no_partial_file(tmp_path, capsys, monkeypatch):
    """Every output is written under a temporary name and renamed; a disk that fills up (ENOSPC
    at the rename, as a write hook) leaves no temporary twin and no motion.npz (files finished
    before it, such as the overlay, may stay: each is complete)."""
    import os

    from challencap_blender.core.util import files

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


@pytest.fixture(scope="module")
def demo_people(tmp_path_factory):
    """The demo's frames 40:46 as (keypoints, conf) per frame, from a short keypoint-only capture."""
    from challencap_blender.core.io.motion import Motion

    out = tmp_path_factory.mktemp("demo_kp")
    assert main(["capture", "--demo", "--frames", "40:46", "--stages", "init", "--out", str(out), "--quiet",
                 "--no-blender"]) == 0  # fmt: skip
    m = Motion.load(out / "motion.npz")
    return [(k, c) for k, c in zip(m.keypoints2d, m.keypoints_conf, strict=False)]


def _openpose_capture(capsys, folder, out):
    return _run(capsys, "capture", "--demo", "--frames", "40:46", "--keypoints", str(folder), "--stages", "init",
                "--out", str(out), "--quiet", "--no-blender")  # fmt: skip


def test_openpose_folders_with_nan_extra_people_or_no_matching_frame(demo_people, tmp_path, capsys):
    import json

    from challencap_blender.core.detect.openpose import save_openpose

    # NaN coordinates count as undetected joints: the capture runs, everything finite
    nan = tmp_path / "nan"
    save_openpose(nan, [[p] for p in demo_people], first_frame=40)
    for path in sorted(nan.glob("*.json"))[::2]:
        d = json.loads(path.read_text())
        d["people"][0]["pose_keypoints_2d"][3:6] = [float("nan")] * 3
        path.write_text(json.dumps(d))
    code, err = _openpose_capture(capsys, nan, tmp_path / "o1")
    assert code == 0, err
    with np.load(tmp_path / "o1" / "motion.npz") as data:
        assert np.isfinite(data["quats"]).all() and np.isfinite(data["keypoints2d"]).all()
    # an extra, smaller person beside the subject: the subject is followed
    extra = tmp_path / "extra"
    save_openpose(extra, [[p, (p[0] * 0.5 + 600, p[1])] for p in demo_people], first_frame=40)
    code, err = _openpose_capture(capsys, extra, tmp_path / "o2")
    assert code == 0, err
    with np.load(tmp_path / "o2" / "motion.npz") as data:
        kp = np.array([k for k, _ in demo_people])
        assert np.median(np.linalg.norm(data["keypoints2d"] - kp, axis=-1)) < 1.0
    # files for other frames, or a file that is not JSON: one line naming the folder or file
    other = tmp_path / "other"
    save_openpose(other, [[p] for p in demo_people], first_frame=5000)
    code, err = _openpose_capture(capsys, other, tmp_path / "o3")
    line = _one_line_error(err)
    assert code == 2 and str(other) in line and "no keypoint file for frames 40..45" in line
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "frame_000000000040_keypoints.json").write_text("{not json")
    code, err = _openpose_capture(capsys, broken, tmp_path / "o4")
    line = _one_line_error(err)
    assert code == 2 and "frame_000000000040_keypoints.json: not an OpenPose JSON file" in line


@pytest.mark.parametrize("kind", ["bvh", "jobs", "rig", "weights"])
def test_malformed_files_are_one_line_errors_naming_them(tmp_path, capsys, kind):
    bad = tmp_path / {"bvh": "bad.bvh", "jobs": "jobs.toml", "rig": "rig.npz", "weights": "w.pt"}[kind]
    bad.write_bytes(np.random.default_rng(0).bytes(300))
    out = tmp_path / "out"
    argv = {
        "bvh": ["synth", "--bvh", str(bad), "--out", str(out), "--quiet"],
        "jobs": ["bake", "--jobs", str(bad)],
        "rig": ["capture", "--demo", "--template", str(bad), "--out", str(out), "--quiet", "--no-blender"],
        "weights": ["capture", "--demo", "--weights", str(bad), "--out", str(out), "--quiet", "--no-blender"],
    }[kind]
    code, err = _run(capsys, *argv)
    line = _one_line_error(err)
    assert code == 2 and str(bad) in line, line
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.slow
@pytest.mark.parametrize("frames", ["40:41", "40:42"])
def test_clips_of_one_and_two_frames_capture_through_every_stage(tmp_path, capsys, frames):
    code, err = _run(capsys, "capture", "--demo", "--frames", frames, "--out", str(tmp_path), "--quiet", "--no-blender")
    assert code == 0, err
    with np.load(tmp_path / "motion.npz") as data:
        T = int(frames.split(":")[1]) - int(frames.split(":")[0])
        assert data["quats"].shape == (T, 15, 4) and np.isfinite(data["quats"]).all()
        assert str(data["stages"]) == "init,hybrid,refine"


@pytest.mark.slow
def test_a_320x240_video_captures(tmp_path, capsys):
    """A small input (the demo scaled to 240 x 320 px, its intrinsics scaled with it)."""
    import cv2

    from challencap_blender.core.detect.video import iter_frames
    from challencap_blender.core.pipeline.demo import demo_clip

    demo, camera = demo_clip()
    small = tmp_path / "small.mp4"
    writer = cv2.VideoWriter(str(small), cv2.VideoWriter_fourcc(*"mp4v"), 30, (240, 320))
    for _, frame in iter_frames(demo, range(40, 52), rgb=False):
        writer.write(cv2.resize(frame, (240, 320), interpolation=cv2.INTER_AREA))
    writer.release()
    s = 240 / camera.width
    intrinsics = f"{camera.K[0, 0] * s},{camera.K[1, 1] * s},{camera.K[0, 2] * s},{camera.K[1, 2] * s}"
    code, err = _run(capsys, "capture", str(small), "--intrinsics", intrinsics, "--out", str(tmp_path / "o"),
                     "--quiet", "--no-blender")  # fmt: skip
    assert code == 0, err
    with np.load(tmp_path / "o" / "motion.npz") as data:
        assert np.isfinite(data["joints3d_cam"]).all() and (data["keypoints_conf"] > 0.5).mean() > 0.5


def test_empty_degenerate_and_wrongly_scaled_scans_say_what_is_wrong(tmp_path, capsys, template):
    """rig SCAN: a mesh with no triangles, a degenerate handful of vertices, and a body in
    millimetres declared as metres; each one line naming the scan, before any body fit."""
    (tmp_path / "empty.obj").write_text("")
    (tmp_path / "degenerate.obj").write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n")
    with open(tmp_path / "body_mm.obj", "w") as f:
        f.writelines(f"v {x:.2f} {y:.2f} {z:.2f}\n" for x, y, z in template.vertices * 1000)
        f.writelines(f"f {a} {b} {c}\n" for a, b, c in template.faces + 1)
    for name, units, message in (
        ("empty.obj", "m", "has no triangles"),
        ("degenerate.obj", "m", "a body scan has thousands"),
        ("body_mm.obj", "m", "not a plausible person"),
    ):
        out = tmp_path / f"{name}.npz"
        code, err = _run(capsys, "rig", str(tmp_path / name), "--units", units, "--up", "y", "--out", str(out),
                         "--quiet")  # fmt: skip
        line = _one_line_error(err)
        assert code == 2 and name in line and message in line, line
        assert not out.exists()


def _write(path, frames, fps=30.0):
    """An mp4 of BGR frames (OpenCV's mp4v writer: its moov box follows the media data)."""
    import cv2

    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


@pytest.mark.parametrize("degrees", [90, 180, 270])
def test_rotation_metadata_turns_frames_upright(tmp_path, degrees):
    """A phone's portrait clip is stored sideways with a display rotation: probe and every
    frame come out as displayed (OpenCV's own auto-rotation is off, so no backend turns twice)."""
    import cv2
    from support.mp4_edit import set_rotation

    from challencap_blender.core.detect.video import iter_frames, probe

    upright = np.zeros((96, 64, 3), np.uint8)  # portrait, as displayed: a white block top-left
    upright[:24, :16] = 255
    undo = {90: cv2.ROTATE_90_COUNTERCLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_CLOCKWISE}[degrees]
    path = _write(tmp_path / "phone.mp4", [cv2.rotate(upright, undo)] * 5)
    set_rotation(path, degrees)
    info = probe(path)
    assert (info.width, info.height, info.rotation) == (64, 96, degrees)
    for _, frame in iter_frames(path, rgb=False):
        assert frame.shape == (96, 64, 3)
        assert frame[:24, :16].mean() > 200 and frame[48:, 32:].mean() < 40  # the block where it was shot


def test_a_variable_frame_rate_is_detected_from_the_frame_times(tmp_path):
    from support.mp4_edit import set_sample_durations, timescale

    from challencap_blender.core.detect.detection import frame_rate_spread
    from challencap_blender.core.detect.video import iter_frames

    frames = [np.full((48, 64, 3), 10 * i, np.uint8) for i in range(20)]
    steady = _write(tmp_path / "steady.mp4", frames)
    times: list = []
    assert len(list(iter_frames(steady, times=times))) == 20
    assert np.allclose(np.diff(times), 1 / 30, atol=1e-3) and frame_rate_spread(np.array(times)) is None
    dropped = np.arange(300) / 30.0
    dropped[100:] += 1 / 30
    dropped[200:] += 1 / 30  # two dropped frames in ten seconds of a steady stream: not a variable rate
    assert frame_rate_spread(dropped) is None
    vfr = _write(tmp_path / "vfr.mp4", frames)
    tick = timescale(vfr) // 60  # a phone's 1/60 s and 1/20 s frames, the same total length
    set_sample_durations(vfr, [tick, 3 * tick] * 10)
    times = []
    assert len(list(iter_frames(vfr, times=times))) == 20
    shortest, longest = frame_rate_spread(np.array(times))
    assert shortest == pytest.approx(1 / 60, abs=2e-3) and longest == pytest.approx(1 / 20, abs=2e-3)


@pytest.fixture(scope="module")
def demo_variants(tmp_path_factory):
    """Demo frames 40:70 re-encoded: as they are; stored sideways with a 90° rotation tag (a
    phone's portrait); at a variable frame rate; upscaled to 4K; with the performer gone from
    frames 10-19 (the background of another frame pasted in: they leave and come back)."""
    import cv2
    from support.mp4_edit import set_rotation, set_sample_durations, timescale

    from challencap_blender.core.detect.video import iter_frames
    from challencap_blender.core.pipeline.demo import demo_clip

    folder = tmp_path_factory.mktemp("variants")
    demo, camera = demo_clip()
    frames = [f for _, f in iter_frames(demo, range(40, 70), rgb=False)]
    empty = np.full_like(frames[0], np.median(frames[0].reshape(-1, 3), axis=0).astype(np.uint8))
    paths = {"plain": _write(folder / "plain.mp4", frames)}
    paths["rotated"] = _write(folder / "rotated.mp4", [cv2.rotate(f, cv2.ROTATE_90_COUNTERCLOCKWISE) for f in frames])
    set_rotation(paths["rotated"], 90)
    paths["vfr"] = _write(folder / "vfr.mp4", frames)
    tick = timescale(paths["vfr"]) // 60
    set_sample_durations(paths["vfr"], [tick, 3 * tick] * 15)
    paths["4k"] = _write(folder / "4k.mp4", [cv2.resize(f, (2160, 3840)) for f in frames[:6]])
    paths["leaves"] = _write(folder / "leaves.mp4", [empty if 10 <= i < 20 else f for i, f in enumerate(frames)])
    return paths, camera


def _capture(capsys, video, out, *flags):
    code, err = _run(capsys, "capture", str(video), "--out", str(out), "--quiet", "--no-blender", "--fov", "40",
                     *flags)  # fmt: skip
    assert code == 0, err
    with np.load(out / "motion.npz") as data:
        return {k: data[k] for k in data.files}, err


@pytest.mark.slow
def test_a_portrait_clip_with_rotation_metadata_captures_upright(demo_variants, tmp_path, capsys):
    paths, _ = demo_variants
    plain, _ = _capture(capsys, paths["plain"], tmp_path / "plain", "--stages", "init")
    turned, _ = _capture(capsys, paths["rotated"], tmp_path / "rotated", "--stages", "init")
    assert tuple(turned["image_size"]) == tuple(plain["image_size"])  # as displayed, not as stored
    ok = (plain["keypoints_conf"] > 0.5) & (turned["keypoints_conf"] > 0.5)
    gap = np.linalg.norm(plain["keypoints2d"] - turned["keypoints2d"], axis=-1)[ok]
    assert ok.mean() > 0.8 and np.median(gap) < 5.0  # the same person, the same pixels (re-encoding aside)


@pytest.mark.slow
def test_a_variable_frame_rate_clip_captures_with_a_warning_and_its_frame_times(demo_variants, tmp_path, capsys):
    paths, _ = demo_variants
    motion, err = _capture(capsys, paths["vfr"], tmp_path / "vfr", "--stages", "init")
    assert "variable frame rate" in err and "re-encode" in err
    assert len(motion["frame_times"]) == 30 and len(set(np.round(np.diff(motion["frame_times"]), 3))) == 2
    plain, err = _capture(capsys, paths["plain"], tmp_path / "plain", "--stages", "init")
    assert "variable frame rate" not in err


@pytest.mark.slow
def test_a_4k_clip_captures(demo_variants, tmp_path, capsys):
    paths, _ = demo_variants
    motion, _ = _capture(capsys, paths["4k"], tmp_path / "4k")
    assert tuple(motion["image_size"]) == (2160, 3840)
    assert np.isfinite(motion["joints3d_cam"]).all() and (motion["keypoints_conf"] > 0.5).mean() > 0.5


@pytest.mark.slow
def test_a_performer_who_leaves_and_comes_back_is_followed_again(demo_variants, tmp_path, capsys):
    paths, _ = demo_variants
    motion, _ = _capture(capsys, paths["leaves"], tmp_path / "leaves")
    hidden = motion["subject_hidden"]
    assert hidden[10:20].all() and not hidden[:10].any() and not hidden[22:].any()
    assert not motion["fitted"][10:20].any() and motion["fitted"][22:].all()  # gone: interpolated
    assert np.isfinite(motion["joints3d_cam"]).all()
    assert motion["identity_switches"].size == 0
