"""capture --resume on the real demo clip: a capture cancelled in a stage keeps the stages it
finished, and resuming it computes only what was left (the finished stages' work is never
called again), giving the same motion, bit for bit, as a capture never interrupted. The
command line's side: the exit code, what it says, the checkpoints gone once all is written."""

import threading

import numpy as np
import pytest

from challencap_blender.core.detect import keypoints
from challencap_blender.core.fit import monocular as fit
from challencap_blender.core.hybridnet import network as hybridnet
from challencap_blender.core.io.checkpoints import Checkpoints
from challencap_blender.core.optimize import solver
from challencap_blender.core.pipeline.capture import capture
from challencap_blender.core.pipeline.demo import demo_clip
from challencap_blender.core.pipeline.options import CaptureOptions
from challencap_blender.core.util.progress import CancelledError

pytestmark = pytest.mark.slow  # end to end on the real demo video

FRAMES = "30:60"
#: each stage, and a function its work calls (so a resumed run can be seen not to redo it)
WORK = {
    "detect": (keypoints.PoseDetector, "detect"),
    "fit": (fit, "levenberg_marquardt"),
    "hybrid": (hybridnet, "infer"),
    "refine": (solver, "normal_equations"),
}
ORDER = list(WORK)


def _counting(monkeypatch, calls: dict) -> None:
    for stage, (owner, name) in WORK.items():
        original = getattr(owner, name)

        def counted(*args, _stage=stage, _original=original, **kwargs):
            calls[_stage] = calls.get(_stage, 0) + 1
            return _original(*args, **kwargs)

        monkeypatch.setattr(owner, name, counted)


@pytest.fixture(scope="module")
def uninterrupted(template):
    video, camera = demo_clip()
    return capture(video, CaptureOptions.from_dict({"frames": FRAMES}), calibrated_camera=camera, template=template)


@pytest.mark.parametrize("cancelled_in", ["fit", "hybrid", "refine"])
def test_a_resumed_capture_redoes_nothing_it_finished_and_matches_an_uninterrupted_one(
    cancelled_in, uninterrupted, template, tmp_path, monkeypatch
):
    video, camera = demo_clip()
    options = CaptureOptions.from_dict({"frames": FRAMES})
    flag = threading.Event()

    def progress(stage, done, total):
        if stage == cancelled_in:
            flag.set()  # Esc as the stage starts

    with pytest.raises(CancelledError):
        capture(
            video, options, progress=progress, cancel=flag.is_set, calibrated_camera=camera, template=template,
            checkpoints=Checkpoints(tmp_path, resume=False),
        )  # fmt: skip
    store = Checkpoints(tmp_path, resume=True)
    finished = ORDER[: ORDER.index(cancelled_in)]
    assert [s.split("-")[0] for s in store.stages() if s != "shape"] == sorted(finished)

    calls: dict = {}
    _counting(monkeypatch, calls)
    resumed = capture(video, options, calibrated_camera=camera, template=template, checkpoints=store)
    for stage in ORDER:
        if stage in finished:
            assert calls.get(stage, 0) == 0, f"resuming redid {stage}"
        else:
            assert calls.get(stage, 0) > 0, f"resuming skipped {stage}, which had not finished"
    np.testing.assert_array_equal(resumed.motion.quats, uninterrupted.motion.quats)
    np.testing.assert_array_equal(resumed.motion.root_t, uninterrupted.motion.root_t)
    for key in ("quats_init", "quats_hybrid", "template_phenotype", "contacts", "ground_plane"):
        np.testing.assert_array_equal(resumed.motion.extras[key], uninterrupted.motion.extras[key])


def test_other_options_on_resume_compute_the_solving_stages_again_but_not_detection(
    uninterrupted, template, tmp_path, monkeypatch
):
    video, camera = demo_clip()
    store = Checkpoints(tmp_path)
    capture(video, CaptureOptions.from_dict({"frames": FRAMES}), calibrated_camera=camera, template=template,
            checkpoints=store)  # fmt: skip
    calls: dict = {}
    _counting(monkeypatch, calls)
    store = Checkpoints(tmp_path, resume=True)
    changed = CaptureOptions.from_dict({"frames": FRAMES, "smoothness": 0.7})
    result = capture(video, changed, calibrated_camera=camera, template=template, checkpoints=store)
    assert calls.get("detect", 0) == 0 and calls["fit"] > 0 and calls["refine"] > 0
    assert not np.array_equal(result.motion.quats, uninterrupted.motion.quats)


def test_the_command_line_keeps_a_cancelled_capture_for_resume_then_finishes_it(tmp_path, monkeypatch, capsys):
    from challencap_blender.cli import main
    from challencap_blender.core.pipeline import stages

    out = tmp_path / "take"
    original = stages.refine_motion

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt  # Ctrl-C in the optimization

    monkeypatch.setattr(stages, "refine_motion", interrupted)
    argv = ["capture", "--demo", "--frames", FRAMES, "--out", str(out), "--no-blender", "--quiet"]
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert "--resume" in err and "Traceback" not in err
    assert not (out / "motion.npz").exists()  # no partial output under a final name
    assert Checkpoints.in_output(out).stages()

    monkeypatch.setattr(stages, "refine_motion", original)
    assert main(argv + ["--resume"]) == 0
    err = capsys.readouterr().err
    assert "resumed: 1 detection chunk, initial fit, HybridNet, body fit" in err
    assert (out / "motion.npz").is_file()
    assert not Checkpoints.in_output(out).folder.exists()  # complete: the checkpoints are gone

    (out / "motion.npz").unlink()
    assert main(argv + ["--resume"]) == 0  # nothing left to resume: a fresh capture, with a note
    err = capsys.readouterr().err
    assert "nothing to resume" in err and "starting afresh" in err and "resumed:" not in err
    assert (out / "motion.npz").is_file()


@pytest.mark.parametrize("where", ["detect", "fit", "hybrid", "refine", "overlay"])
def test_ctrl_c_in_any_stage_exits_130_with_no_partial_output(where, tmp_path, monkeypatch, capsys):
    from challencap_blender.cli import main
    from challencap_blender.core.pipeline import stages
    from challencap_blender.core.render import overlay

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    owner, name = {
        "detect": (keypoints.PoseDetector, "detect"),
        "fit": (stages, "fit_monocular"),
        "hybrid": (stages, "run_hybridnet"),
        "refine": (stages, "refine_motion"),
        "overlay": (overlay, "draw_skeleton"),
    }[where]
    monkeypatch.setattr(owner, name, interrupt)
    out = tmp_path / "take"
    assert main(["capture", "--demo", "--frames", "40:50", "--out", str(out), "--no-blender", "--quiet"]) == 130
    err = capsys.readouterr().err
    assert "cancelled" in err and "Traceback" not in err
    visible = sorted(p.name for p in out.iterdir()) if out.exists() else []
    assert visible == ([".challencap-resume"] if where != "detect" else []), visible  # nothing under a final name
    assert ("--resume" in err) == (where != "detect")
