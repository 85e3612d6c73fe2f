"""Cancel reaches every long stage: once the cancel flag is up, each stage stops at its next
check - within one unit of its work (a frame, an LM iteration, a HybridNet pass, a body-fit
step) - raises CancelledError, and nothing after it runs. (The seconds that unit takes are measured
in scripts/bench/stages.py, not asserted here.)"""

import threading

import pytest

from challencap_blender.core.detect import keypoints
from challencap_blender.core.fit import monocular as fit
from challencap_blender.core.hybridnet import network as hybridnet
from challencap_blender.core.optimize import solver
from challencap_blender.core.pipeline.capture import capture
from challencap_blender.core.pipeline.demo import demo_clip
from challencap_blender.core.pipeline.options import CaptureOptions
from challencap_blender.core.util.progress import CancelledError

pytestmark = pytest.mark.slow  # end to end on the real demo video

#: the stage, and the function one unit of its work calls once (counted after the cancel)
UNITS = {
    "detect": (keypoints.PoseDetector, "detect"),
    "fit": (fit, "levenberg_marquardt"),
    "hybrid": (hybridnet, "infer"),
    "refine": (solver, "normal_equations"),
}


def _count_calls(monkeypatch, owner, name, flag: threading.Event) -> list:
    calls = []
    original = getattr(owner, name)

    def counted(*args, **kwargs):
        if flag.is_set():
            calls.append(name)
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, name, counted)
    return calls


@pytest.mark.parametrize("stage", list(UNITS))
def test_a_cancelled_stage_stops_within_one_unit_of_work(stage, monkeypatch, template):
    video, camera = demo_clip()
    flag = threading.Event()
    units = _count_calls(monkeypatch, *UNITS[stage], flag)
    reported_after = []

    def progress(name, done, total):
        if flag.is_set():
            reported_after.append((name, done, total))
        elif name == stage:
            flag.set()  # the user presses Esc as the stage starts

    options = CaptureOptions.from_dict({"frames": "30:70"})
    with pytest.raises(CancelledError):
        capture(video, options, progress=progress, cancel=flag.is_set, calibrated_camera=camera, template=template)
    assert len(units) <= 1, f"{stage} did {len(units)} more units of work after the cancel"
    assert reported_after == []


def test_rigging_stops_within_one_body_fit_step(template):
    from challencap_blender.rigging.rig import rig_scan
    from challencap_blender.rigging.scan import normalize_scan

    scan = normalize_scan(template.vertices, template.faces, units="m", up="y")
    flag = threading.Event()
    steps = []

    def progress(stage, done, total):
        steps.append(done)
        if done >= 2:
            flag.set()

    with pytest.raises(CancelledError):
        rig_scan(scan, progress=progress, cancel=flag.is_set)
    assert steps[-1] == 2  # the step after the cancel never reported: it raised at its check


def test_rigging_reports_and_stops_inside_the_weight_transfer(template, monkeypatch):
    """The weight transfer (minutes on a photogrammetry scan) reports its own stage up to its
    total, and a cancel there stops it at the next report."""
    from challencap_blender.rigging import transfer
    from challencap_blender.rigging.fit_body import BodyFitOptions
    from challencap_blender.rigging.rig import rig_scan
    from challencap_blender.rigging.scan import normalize_scan

    monkeypatch.setattr(transfer, "CLOSEST_CHUNK", 4000)  # several chunks on the template's body
    scan = normalize_scan(template.vertices, template.faces, units="m", up="y")
    quick = BodyFitOptions(stage1_steps=1, stage2_steps=1, stage3_steps=1, local_changes=False)
    reports = []
    rig_scan(scan, quick, progress=lambda stage, done, total: reports.append((stage, done, total)))
    moves = [(done, total) for stage, done, total in reports if stage == "transfer weights"]
    assert len(moves) >= 3 and moves[-1][0] == moves[-1][1]
    assert all(b[0] >= a[0] for a, b in zip(moves, moves[1:], strict=False))

    flag = threading.Event()
    seen = []

    def progress(stage, done, total):
        if stage == "transfer weights":
            seen.append(done)
            flag.set()

    with pytest.raises(CancelledError):
        rig_scan(scan, quick, progress=progress, cancel=flag.is_set)
    assert len(seen) == 1
