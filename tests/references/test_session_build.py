"""references build: a session's views (synthetic here, seen by calibrated cameras, the clips
started apart) made into training takes whose L_sv target is the performance in each view's
frame; every bad session is a one-line error and writes nothing. The real 4-view demo: see
test_the_real_demo_builds_from_three_views."""

import json

import numpy as np
import pytest
from support import reference_sessions as sessions
from support.reference_sessions import STARTS, T

from challencap_blender.core.model.camera import Camera
from challencap_blender.references.calibration import load_calibration
from challencap_blender.references.session import BuildOptions, find_session
from challencap_blender.training import sessions as build_module
from challencap_blender.training.dataset import TakeSet
from challencap_blender.training.sessions import build_session


@pytest.fixture(scope="module")
def performance(skeleton):
    return sessions.performance(skeleton)


def _cameras():
    return sessions.cameras()


def _views(skeleton, performance, cams, blind=None):
    return sessions.views(skeleton, performance, cams, blind)


def _session(tmp_path, cams, names=None, calibration=True):
    return sessions.session_folder(tmp_path, cams, names, calibration)


@pytest.fixture
def fake_capture(monkeypatch):
    def install(views):
        monkeypatch.setattr(
            build_module, "capture_view", lambda video, camera, progress=None, cancel=None: views[video.stem]
        )

    return install


def test_a_session_builds_takes_with_each_views_multiview_target(tmp_path, skeleton, performance, fake_capture):
    cams = _cameras()
    views = _views(skeleton, performance, cams)
    fake_capture(views)
    folder = _session(tmp_path, cams)
    report = build_session(folder, tmp_path / "refs", BuildOptions(max_offset_s=1.0))
    # cam_b's frame f shows cam_a's f + 7 - ... : each view's offset against the first
    expected = [0.0, STARTS["cam_b"] - STARTS["cam_a"], STARTS["cam_c"] - STARTS["cam_a"]]
    assert np.abs(np.array(report["offsets_frames"]) - expected).max() < 0.3, report["offsets_frames"]
    assert report["reprojection_error_px"] < 5.0 and report["calibration"] == "file Calib.toml"
    data = TakeSet.load(tmp_path / "refs" / "takes.npz")
    assert len(data) == 3 and data.clips[1] == "session:cam_b"
    quats, root = performance
    truth = skeleton.joints_from_quats(quats, root)
    first, stop = report["frames"]
    for k, (name, cam) in enumerate(cams.items()):
        take = data.take(k)
        assert len(take["quats_sv"]) == stop - first
        own = slice(STARTS["cam_a"] + first, STARTS["cam_a"] + stop)  # the performance's frames kept
        fitted = skeleton.joints_from_quats(take["quats_sv"], take["root_t_sv"])
        assert np.linalg.norm(fitted - cam.world_to_camera(truth[own]), axis=-1).mean() < 0.02, name
        np.testing.assert_allclose(take["conf"], 1.0)
    assert json.loads((tmp_path / "refs" / "session.json").read_text())["views"] == list(cams)
    assert set(load_calibration(tmp_path / "refs" / "calibration.toml")) == set(cams)


def test_bad_sessions_say_why_and_write_nothing(tmp_path, skeleton, performance, fake_capture):
    cams = _cameras()
    fake_capture(_views(skeleton, performance, cams))
    out = tmp_path / "refs"
    one = tmp_path / "one"
    one.mkdir()
    (one / "cam_a.mp4").write_bytes(b"")
    with pytest.raises(ValueError, match="needs 2-4 videos .* it has 1"):
        build_session(one, out)
    report = build_session(
        _session(tmp_path / "nocal", cams, calibration=False), tmp_path / "selfcal", BuildOptions(max_offset_s=1.0)
    )  # neither a file nor a board: the performer calibrates
    assert report["calibration"] == "self-calibration from the performer" and report["calibration_error_px"] < 3.0
    assert report["reprojection_error_px"] < 5.0, report
    swapped = dict(zip(cams, [cams["cam_b"], cams["cam_a"], cams["cam_c"]], strict=True))
    folder = _session(tmp_path / "swapped", {n: Camera(**{**c.__dict__, "name": n}) for n, c in swapped.items()})
    with pytest.raises(ValueError, match=r"calibration failed: the multi-view fit's reprojection error is \d+"):
        build_session(folder, out, BuildOptions(max_offset_s=1.0))
    with pytest.raises(
        ValueError, match=r"share 4.57 s of footage \(need 10 s\)"
    ):  # frames 7-144 of cam_a: 137 at 30 fps
        build_session(_session(tmp_path / "short", cams), out, BuildOptions(max_offset_s=1.0, min_seconds=10))
    half = np.arange(T) < T // 2
    blind = {"cam_a": half, "cam_b": ~half, "cam_c": np.ones(T, bool)}  # never two views at once
    fake_capture(_views(skeleton, performance, cams, blind))
    with pytest.raises(ValueError, match="never see the performer together"):
        build_session(_session(tmp_path / "apart", cams), out, BuildOptions(synchronized=True))
    other = _views(skeleton, (performance[0][::-1].copy(), performance[1]), cams)
    fake_capture({**_views(skeleton, performance, cams), "cam_b": other["cam_b"]})
    with pytest.raises(ValueError, match="cannot find the views' offset"):
        build_session(_session(tmp_path / "unrelated", cams), out, BuildOptions(max_offset_s=1.0))
    fake_capture(_views(skeleton, performance, cams))
    folder = _session(tmp_path / "snake", cams)
    snake = ("HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n End Site\n {\n"
             "  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.03\n0 0 0\n")  # fmt: skip
    (folder / "snake.bvh").write_text(snake)
    with pytest.raises(ValueError, match="snake.bvh: no humanoid skeleton"):
        build_session(folder, out, BuildOptions(max_offset_s=1.0))
    assert not out.exists() and not list(tmp_path.glob(".refs-*"))  # (only the self-calibrated build wrote)


def test_find_session_lists_views_calibration_and_mocap(tmp_path):
    cams = _cameras()
    folder = _session(tmp_path, cams)
    (folder / "mocap").mkdir()
    (folder / "mocap" / "flip.bvh").write_text("")
    session = find_session(folder)
    assert session.names == list(cams) and session.calibration.name == "Calib.toml"
    assert [p.name for p in session.mocap] == ["flip.bvh"]


@pytest.mark.slow
def test_the_real_demo_builds_from_three_views(tmp_path):
    """pose2sim's 4-view demo (synchronized, Qualisys-calibrated): three of its views built as a
    user builds them, unsynchronized: the offsets found are within a frame and a half of 0, the
    views' calibrated fit reprojects within 2 % of the image."""
    from challencap_blender.cli import main
    from challencap_blender.core.pipeline.demo import demo_clip

    video, _ = demo_clip()
    folder = tmp_path / "demo"
    folder.mkdir()
    for name in ("cam01", "cam02", "cam03"):
        (folder / f"{name}.mp4").symlink_to(video.parent / f"{name}.mp4")
    (folder / "Calib.qca.txt").symlink_to(video.parent.parent / "calibration" / "Calib.qca.txt")
    assert main(["references", "build", str(folder), "--out", str(tmp_path / "refs"), "--min-seconds", "1",
                 "--quiet"]) == 0  # fmt: skip
    report = json.loads((tmp_path / "refs" / "session.json").read_text())
    assert np.abs(report["offsets_frames"]).max() < 1.5, report["offsets_frames"]
    assert report["frames"] == [0, 100] and report["reprojection_error_px"] < 0.02 * np.hypot(1088, 1920)
    data = TakeSet.load(tmp_path / "refs" / "takes.npz")
    assert len(data) == 3 and np.isfinite(data.arrays["quats_sv"]).all() and "world" in data.arrays


@pytest.mark.slow
def test_finetuning_on_a_built_session_learns_its_motion_and_records_it(tmp_path, skeleton, performance, fake_capture,
                                                                        capsys):  # fmt: skip
    """Fine-tuning on a session whose initial fits share one error (a twisted elbow): the held-out
    frames' L_sv falls, the weights load for capture and name their base and references; train
    --finetune runs it, and says what is missing."""
    from challencap_blender.cli import main
    from challencap_blender.core.hybridnet.network import SHIPPED_WEIGHTS, load_generator
    from challencap_blender.training.finetune import FinetuneOptions, file_sha256, finetune

    cams = _cameras()
    fake_capture(_views(skeleton, performance, cams))
    build_session(_session(tmp_path, cams), tmp_path / "refs", BuildOptions(max_offset_s=1.0))
    out = tmp_path / "mine.pt"
    record = finetune(SHIPPED_WEIGHTS, [tmp_path / "refs"], out, FinetuneOptions(epochs=3, iterations=20), log=print)
    _, meta = load_generator(out)
    assert meta["finetune"] == record and record["base"]["sha256"] == file_sha256(SHIPPED_WEIGHTS)
    assert record["references"][0]["sha256"] == file_sha256(tmp_path / "refs" / "takes.npz")
    assert record["held_out_L_sv"] < 0.9 * record["held_out_L_sv_before"], record
    capsys.readouterr()
    assert main(["train", "--finetune", str(SHIPPED_WEIGHTS), "--references", str(tmp_path / "refs"), "--out",
                 str(tmp_path / "cli.pt"), "--epochs", "1", "--quiet"]) == 0  # fmt: skip
    assert "held-out L_sv" in capsys.readouterr().err and (tmp_path / "cli.pt").is_file()
    assert main(["train", "--finetune", str(SHIPPED_WEIGHTS), "--references", str(tmp_path / "refs"), "--out",
                 str(tmp_path / "bad.pt"), "--user-share", "1.5"]) == 2  # fmt: skip
    assert "--user-share in (0, 1]" in capsys.readouterr().err and not (tmp_path / "bad.pt").exists()
    assert main(["train", "--references", str(tmp_path / "refs"), "--out", str(out)]) == 2
    assert main(["train", "--finetune", str(SHIPPED_WEIGHTS), "--references", str(tmp_path), "--out", str(out)]) == 2
    assert "no takes.npz" in capsys.readouterr().err


def test_a_folder_of_mocap_alone_builds_marker_references_that_fine_tune(tmp_path, skeleton, performance, capsys):
    """Mocap files alone (no videos) are unpaired references: the build keeps each file's
    motions apart as marker takes and no views; fine-tuning on them alone (the replay's takes
    stopping it early) writes weights recording them."""
    from challencap_blender.references.bvh import save_bvh
    from challencap_blender.training.finetune import FinetuneOptions, finetune

    folder = tmp_path / "library"
    folder.mkdir()
    quats, root_t = performance
    save_bvh(folder / "one.bvh", skeleton, quats, root_t, 30.0)
    save_bvh(folder / "two.bvh", skeleton, quats[::-1].copy(), root_t[::-1].copy(), 30.0)
    report = build_session(folder, tmp_path / "refs")
    data = TakeSet.load(tmp_path / "refs" / "takes.npz")
    assert report["views"] == [] and len(data) == 0 and data.offsets.tolist() == [0]
    assert len(data.marker_offsets) == 2 * build_module.MARKERS_PER_FILE + 1
    assert np.diff(data.marker_offsets).tolist() == [len(quats)] * 2 * build_module.MARKERS_PER_FILE
    assert not (tmp_path / "refs" / "calibration.toml").exists()
    from challencap_blender.cli import main

    assert main(["references", "build", str(folder), "--out", str(tmp_path / "cli-refs"), "--quiet"]) == 0
    assert "mocap: one.bvh, two.bvh" in capsys.readouterr().err
    record = finetune(None, [tmp_path / "refs"], tmp_path / "mine.pt", FinetuneOptions(epochs=1, iterations=3))
    assert record["references"][0]["marker_frames"] == len(data.markers) and (tmp_path / "mine.pt").is_file()
    with pytest.raises(ValueError, match="videos of the same performance"):
        find_session(tmp_path / "refs")  # (takes.npz and session.json: neither videos nor mocap)


def test_a_view_that_shows_nobody_is_left_out_while_two_remain(tmp_path, skeleton, performance, monkeypatch):
    """A phone that missed the performer: its view is dropped with the reason (session.json and
    the CLI's warning), the other two build; with one view left the build says so and writes nothing."""
    from challencap_blender.core.fit.monocular import NobodyToFitError

    cams = _cameras()
    views = _views(skeleton, performance, cams)
    blind = {"cam_c"}

    def capture_view(video, camera, progress=None, cancel=None):
        if video.stem in blind:
            raise NobodyToFitError("no frame has 6 or more confident keypoints: nobody to fit")
        return views[video.stem]

    monkeypatch.setattr(build_module, "capture_view", capture_view)
    folder = _session(tmp_path, cams)
    report = build_session(folder, tmp_path / "refs", BuildOptions(max_offset_s=1.0))
    assert report["views"] == ["cam_a", "cam_b"] and list(report["dropped_views"]) == ["cam_c"]
    assert len(TakeSet.load(tmp_path / "refs" / "takes.npz")) == 2
    assert set(load_calibration(tmp_path / "refs" / "calibration.toml")) == {"cam_a", "cam_b"}
    blind.add("cam_b")
    with pytest.raises(ValueError, match=r"1 view\(s\) show the performer, a session needs 2 \(cam_b: no frame"):
        build_session(folder, tmp_path / "refs2", BuildOptions(max_offset_s=1.0))
    assert not (tmp_path / "refs2").exists()
