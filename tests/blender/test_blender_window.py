"""The add-on in a real Blender window: Debian's Blender 3.4 under Xvfb, the add-on enabled
through the legacy add-on path, driven by real input events (tests/support/blender_gui.py does the
driving; this checks what it saw). The screenshots stay in out/artifacts/blender_window/.

Needs ``blender``, ``xvfb-run`` and ``xdotool`` (.ci/run installs them); skipped without them,
unless CHALLENCAP_REQUIRE_BLENDER=1 (as in CI), where their absence fails."""

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from support.paths import ROOT

ARTIFACTS = ROOT / "out" / "artifacts" / "blender_window"
pytestmark = [pytest.mark.slow, pytest.mark.blender, pytest.mark.window]


def _blender_version(exe: str) -> tuple[int, ...] | None:
    try:
        text = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired):
        return None
    m = re.search(r"Blender (\d+)\.(\d+)", text)
    return (int(m.group(1)), int(m.group(2))) if m else None


@pytest.fixture(scope="module")
def window_run(tmp_path_factory):
    tools = {name: shutil.which(name) for name in ("blender", "xvfb-run", "xdotool")}
    missing = [name for name, path in tools.items() if path is None]
    if missing:
        if os.environ.get("CHALLENCAP_REQUIRE_BLENDER"):
            pytest.fail(f"{', '.join(missing)} not installed (.ci/run installs Debian's blender, xvfb, xdotool)")
        pytest.skip(f"no {', '.join(missing)} here")
    version = _blender_version(tools["blender"])
    assert version is not None, "blender --version printed no version"
    scripts = tmp_path_factory.mktemp("blender_scripts")
    (scripts / "addons").mkdir()
    (scripts / "addons" / "challencap_blender").symlink_to(ROOT / "challencap_blender")
    out = tmp_path_factory.mktemp("window")
    env = dict(os.environ, BLENDER_USER_SCRIPTS=str(scripts), CHALLENCAP_CACHE=str(out / "cache"))
    command = [
        tools["xvfb-run"], "-a", "-s", "-screen 0 1600x1000x24", tools["blender"], "--factory-startup",
        "-p", "0", "0", "1600", "1000", "-P", str(ROOT / "tests" / "support" / "blender_gui.py"), "--", str(out),
    ]  # fmt: skip
    proc = subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)
    crashed = proc.returncode in (139, -11) and not (out / "gui.json").is_file()
    if crashed:  # Blender 3.4 itself segfaulted (seen once in 5 runs): once more, the crash kept
        report = Path("/tmp/blender.crash.txt")  # where Blender writes its backtrace
        if report.is_file():
            shutil.copy(report, out / "first-run-crash.txt")
        proc = subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    for crash in out.glob("*.txt"):
        shutil.copy(crash, ARTIFACTS / crash.name)
    for png in out.glob("*.png"):
        shutil.copy(png, ARTIFACTS / png.name)
    (ARTIFACTS / "blender.log").write_text(proc.stdout[-20000:] + proc.stderr[-20000:])
    report_file = out / "gui.json"
    assert report_file.is_file(), f"the window script wrote no report (exit {proc.returncode}): {proc.stdout[-2000:]}"
    report = json.loads(report_file.read_text())
    shutil.copy(report_file, ARTIFACTS / "gui.json")
    assert "error" not in report, report.get("error")
    report["version"], report["out"] = version, out
    return report


def test_the_addon_loads_through_the_legacy_path_and_its_panel_draws(window_run):
    import cv2

    assert window_run["addon_enabled"]
    assert window_run["addon_file"].endswith("challencap_blender/__init__.py")
    if window_run["version"] < (4, 2):
        assert tuple(window_run["bl_info_blender"])[:2] <= window_run["version"]
    assert window_run["panel_drawn"]
    x, y, w, h, win_w, win_h = window_run["panel_region"]
    before = cv2.imread(str(window_run["out"] / "sidebar.png"))
    panel = cv2.imread(str(window_run["out"] / "panel.png"))
    assert panel.shape[:2] == (win_h, win_w)
    crop = lambda im: im[win_h - (y + h) : win_h - y, x : x + w].astype(float)  # noqa: E731
    drawn = crop(panel)
    assert drawn.std() > 10.0  # widgets and text, not a blank region
    assert np.abs(drawn - crop(before)).mean() > 5.0  # other contents than the tab it replaced


def test_the_panel_is_in_the_animators_order_and_advanced_is_closed(window_run):
    assert window_run["sections"] == ["video", "character", "quality", "capture", "review", "export"]
    assert window_run["advanced_draws"] == 0  # only its header was drawn until someone opens it


def test_capture_advances_in_the_status_bar_while_the_ui_keeps_running(window_run):
    run = window_run["capture"]
    assert run["in_subprocess"]  # the heavy stages in a child process, not a thread holding the GIL
    stages = {m.group(1) for s in run["statuses"] if (m := re.match(r"ChallenCap: (\w+)", s))}
    # the panel is sampled every 0.25 s: short stages (the fit, HybridNet) may fall between samples
    assert {"people", "detect", "refine"} <= stages and len(run["statuses"]) >= 6, run["statuses"]
    assert run["timer_gap_max_s"] <= 0.5, run["long_gaps"]  # timers kept firing: the UI responded
    assert {"cam01", "cam01_camera"} <= set(run["new_objects"])


def test_after_a_capture_the_viewport_looks_through_the_capture_camera_ready_to_play(window_run):
    shown = window_run["shown"]
    assert shown["camera"] == "cam01_camera" and shown["perspective"] == "CAMERA", shown
    assert shown["active"] == "cam01" and shown["cube_hidden"], shown
    assert shown["frame"][0] == shown["frame"][1] and shown["frame"][2] > shown["frame"][1], shown
    assert any(shown["background_images"]), shown  # the video behind the performer


def test_capturing_the_clip_again_on_the_warm_engine_reaches_its_first_frame_sooner(window_run):
    """The second capture of the same slice runs on the warm engine (imports, networks and the
    person scan are not paid again)."""
    cold, warm = window_run["capture"]["first_frame_s"], window_run["esc"]["first_frame_s"]
    assert cold is not None and warm is not None, (cold, warm)
    assert warm < cold - 2.0, (cold, warm)


def test_ctrl_z_undoes_a_finished_capture(window_run):
    assert window_run["undo"]["restored"], window_run["undo"]


def test_esc_cancels_a_running_capture_and_leaves_the_scene_unchanged(window_run):
    esc = window_run["esc"]
    assert esc["cancelled_in"] and "detect" in esc["cancelled_in"]
    assert esc["unchanged"], esc["state"]
