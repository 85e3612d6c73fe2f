"""The add-on in a real Blender window (run by tests/blender/test_blender_window.py under Xvfb):

    blender --factory-startup -p 0 0 1600 1000 -P tests/support/blender_gui.py -- OUT_DIR

The add-on is enabled through Blender's legacy add-on path (``bl_info``; the launcher puts a
link to the package in BLENDER_USER_SCRIPTS/addons). Then, driven by a timer and by real input
events sent with xdotool:
1. the sidebar is opened and switched to the ChallenCap tab (Ctrl + wheel over its tabs) until
   the panel draws; a screenshot of it (panel.png);
2. Capture on a short demo slice: the status bar and the panel's status must advance while a
   0.05 s timer keeps firing (its largest gap is the UI's latency under load); a screenshot
   while it runs (capturing.png); then Ctrl+Z must take the capture out of the scene again;
3. a second Capture, cancelled with Esc while it runs: the scene must be as before it.
Everything measured goes to OUT_DIR/gui.json; Blender then quits (exit code 0 unless this
script itself failed)."""

import json
import os
import re
import subprocess
import sys
import time
import traceback
from pathlib import Path

import bpy

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
_site = ROOT / ".venv" / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
if _site.is_dir():
    sys.path.insert(1, str(_site))

OUT = Path(sys.argv[sys.argv.index("--") + 1]) if "--" in sys.argv else ROOT / "out" / "gui"
OUT.mkdir(parents=True, exist_ok=True)
FRAMES = (40, 70)  # the demo slice each capture takes
report: dict = {"blender": bpy.app.version_string, "steps": []}
ticks: list[float] = []  # when the latency timer fired (the UI thread was free)
drawn: list[float] = []  # when the ChallenCap panel drew
jobs: list = []  # the capture jobs the panel made


def log(message: str) -> None:
    report["steps"].append(f"{time.perf_counter():.2f} {message}")
    print("GUI:", message, flush=True)


def save_report() -> None:
    (OUT / "gui.json").write_text(json.dumps(report, indent=2))


def view3d():
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == "VIEW_3D")
    region = next(r for r in area.regions if r.type == "WINDOW")
    sidebar = next(r for r in area.regions if r.type == "UI")
    return win, area, region, sidebar


def xdotool(*args: str) -> None:
    subprocess.run(["xdotool", *args], check=True)


def pointer_at(win, region, dx: float = 0.5, dy: float = 0.5) -> None:
    """The X pointer over a region of the window (Blender's y is from the window's bottom)."""
    x = int(region.x + dx * region.width)
    y = int(win.height - (region.y + dy * region.height))
    xdotool("mousemove", str(x), str(y))  # not --sync: it waits forever where the pointer already is


def screenshot(name: str) -> Path:
    win, area, region, _ = view3d()
    path = OUT / name
    tick = time.perf_counter()
    with bpy.context.temp_override(window=win, area=area, region=region):
        bpy.ops.screen.screenshot(filepath=str(path))
    log(f"screenshot {name} in {time.perf_counter() - tick:.2f} s")
    return path


def state() -> dict:
    return {
        "objects": sorted(bpy.data.objects.keys()),
        "actions": sorted(bpy.data.actions.keys()),
        "meshes": sorted(bpy.data.meshes.keys()),
        "armatures": sorted(bpy.data.armatures.keys()),
        "cameras": sorted(bpy.data.cameras.keys()),
    }


def latency_tick():
    ticks.append(time.perf_counter())
    return 0.05


def _record_panel_draws() -> None:
    """Every draw of the ChallenCap panel appends its time to ``drawn``."""
    from challencap_blender.blender import ui

    original_draw = ui.CHALLENCAP_PT_main.draw

    def recording_draw(self, context):
        drawn.append(time.perf_counter())
        return original_draw(self, context)

    ui.CHALLENCAP_PT_main.draw = recording_draw
    sections = report.setdefault("sections", [])  # the main panel's boxes, in the order its first draw drew them
    for name in ("_draw_video", "_draw_character", "_draw_quality", "_draw_capture", "_draw_review", "_draw_export"):
        original = getattr(ui, name)

        def recording_section(*args, _original=original, _name=name):
            if len(drawn) == 1:
                sections.append(_name.removeprefix("_draw_"))
            return _original(*args)

        setattr(ui, name, recording_section)
    report["advanced_draws"] = 0  # a closed sub-panel draws its header only
    original_advanced = ui.CHALLENCAP_PT_advanced.draw

    def recording_advanced(self, context):
        report["advanced_draws"] += 1
        return original_advanced(self, context)

    ui.CHALLENCAP_PT_advanced.draw = recording_advanced


def _record_modal_events() -> None:
    """The job operators' modal events counted in ``report['modal_events']``, and what Esc did."""
    from challencap_blender.blender import jobs as job_module

    original_modal = job_module.JobOperator.modal
    events = report.setdefault("modal_events", {})

    def recording_modal(self, context, event):
        key = f"{event.type}:{event.value}"
        events[key] = events.get(key, 0) + 1
        out = original_modal(self, context, event)
        if event.type == "ESC":
            job = self._job
            report["esc_job"] = {
                "job": id(job),
                "cancel_set": job.cancel_event.is_set(),
                "jobs": [id(j) for j in jobs],
                "finished": job.finished,
                "returned": sorted(out),
            }
        return out

    job_module.JobOperator.modal = recording_modal


def steps():
    """The script as a generator: each yield is the seconds until the next step."""
    import addon_utils

    from challencap_blender.core.pipeline.demo import demo_clip

    win, area, region, sidebar = view3d()
    pointer_at(win, region, 0.1, 0.5)
    xdotool("key", "Escape")  # close the splash screen, which takes every event while it is up
    yield 0.5
    # Blender calls the draw function a panel class had when it was registered: record it first
    _record_panel_draws()
    _record_modal_events()
    # the legacy add-on path: bl_info, found in BLENDER_USER_SCRIPTS/addons
    addon_utils.enable("challencap_blender", default_set=True, handle_error=None)
    loaded_default, loaded_state = addon_utils.check("challencap_blender")
    report["addon_enabled"] = bool(loaded_state)
    report["addon_file"] = str(sys.modules["challencap_blender"].__file__)
    report["bl_info_blender"] = list(sys.modules["challencap_blender"].bl_info["blender"])
    log(f"add-on enabled: {loaded_state}")
    win, area, region, sidebar = view3d()
    area.spaces.active.show_region_ui = True
    yield 1.0
    screenshot("sidebar.png")
    win, area, region, sidebar = view3d()
    # the sidebar's tabs run down its right edge (Item, Tool, View, then the add-ons'): click
    # down the strip until the ChallenCap panel draws
    top = win.height - (sidebar.y + sidebar.height)
    x = sidebar.x + sidebar.width - 10
    attempt = 0  # clicks down the tabs
    for dy in range(10, min(sidebar.height, 600), 16):
        if drawn:
            break
        attempt += 1
        xdotool("mousemove", str(x), str(top + dy), "click", "1")
        yield 0.4
    report["tab_clicks"] = attempt
    report["panel_drawn"] = len(drawn) > 0
    log(f"panel drawn: {bool(drawn)} after {attempt} clicks down the tabs")
    pointer_at(win, region, 0.5, 0.5)
    yield 0.5
    screenshot("panel.png")
    report["panel_region"] = [sidebar.x, sidebar.y, sidebar.width, sidebar.height, win.width, win.height]

    from challencap_blender.blender import capture_op

    make_job = capture_op.capture_job

    def recording_job(*args, **kwargs):
        if os.environ.get("CHALLENCAP_GUI_THREAD"):  # to measure the UI with the work in a thread instead
            kwargs["in_subprocess"] = False
        jobs.append(make_job(*args, **kwargs))
        return jobs[-1]

    capture_op.capture_job = recording_job
    video, _ = demo_clip()

    def settings():
        s = bpy.context.scene.challencap  # again after an undo, which replaces the scene's data
        s.video, s.frame_start, s.frame_end = str(video), *FRAMES
        s.camera_mode, s.fov_deg = "FOV", 35.0
        return s

    settings()
    before = state()
    from challencap_blender.blender import ui
    from challencap_blender.blender.jobs import current_status
    from challencap_blender.worker import ENGINE

    warm_the_engine = ui._warm_the_engine
    ui._warm_the_engine = lambda: None  # the first capture starts cold: no draw may warm one now
    ENGINE.stop()  # (nor one the panel's first draws started)
    ticks.clear()
    bpy.app.timers.register(latency_tick, first_interval=0.05)
    with bpy.context.temp_override(window=win, area=area, region=region):
        result = bpy.ops.challencap.capture("INVOKE_DEFAULT")
    log(f"capture invoked: {result}")
    statuses, shot = [], False
    start = time.perf_counter()
    timeline = []  # (seconds, status) as the panel showed it
    while time.perf_counter() - start < 300:
        yield 0.25
        text = current_status()
        timeline.append((round(time.perf_counter() - start, 2), text))
        if text and (not statuses or statuses[-1] != text):
            statuses.append(text)
        if not shot and len(statuses) >= 3:
            screenshot("capturing.png")
            shot = True
        if state()["objects"] != before["objects"]:
            break
    run_seconds = time.perf_counter() - start
    ui._warm_the_engine = warm_the_engine
    bpy.app.timers.unregister(latency_tick)
    gaps = [b - a for a, b in zip(ticks, ticks[1:], strict=False)]
    status_at = lambda t: next((x for s_, x in reversed(timeline) if s_ <= t - start), "")  # noqa: E731
    first_frame = next((t for t, x in timeline if re.search(r"detect [1-9]", x or "")), None)
    report["capture"] = {
        "first_frame_s": first_frame,  # from Capture to the first detected frame, the engine cold
        "in_subprocess": bool(jobs and getattr(jobs[0], "in_subprocess", False)),
        "seconds": run_seconds,
        "long_gaps": [(round(b - a, 2), status_at(a)) for a, b in zip(ticks, ticks[1:], strict=False) if b - a > 0.3],
        "statuses": statuses,
        "timer_ticks": len(ticks),
        "timer_gap_max_s": max(gaps) if gaps else None,
        "timer_gap_p95_s": sorted(gaps)[int(0.95 * (len(gaps) - 1))] if gaps else None,
        "new_objects": sorted(set(state()["objects"]) - set(before["objects"])),
    }
    log(f"capture finished in {run_seconds:.1f} s; largest timer gap {report['capture']['timer_gap_max_s']}")
    yield 1.0
    screenshot("captured.png")
    scene = bpy.context.scene
    _, area, _, _ = view3d()
    cube = scene.objects.get("Cube")
    report["shown"] = {
        "camera": scene.camera.name if scene.camera else None,
        "perspective": area.spaces.active.region_3d.view_perspective,
        "active": bpy.context.view_layer.objects.active.name if bpy.context.view_layer.objects.active else None,
        "frame": [scene.frame_current, scene.frame_start, scene.frame_end],
        "cube_hidden": cube is None or cube.hide_get(),
        "background_images": [bool(b.clip or b.image) for b in scene.camera.data.background_images]
        if scene.camera
        else [],
    }
    after_capture = state()
    win, area, region, sidebar = view3d()
    pointer_at(win, region)
    log("Ctrl+Z")
    xdotool("key", "ctrl+z")
    yield 1.5
    log("after Ctrl+Z")
    report["undo"] = {"restored": state() == before, "state": state(), "before": before, "after": after_capture}
    log(f"Ctrl+Z restored the scene: {report['undo']['restored']}")

    settings()  # the undo replaced the scene: the slice is set on the new one
    # the same slice again, as an animator captures it again after a change: Esc comes at its
    # first detected frames, long before its 30 frames are done
    before = state()
    win, area, region, sidebar = view3d()
    with bpy.context.temp_override(window=win, area=area, region=region):
        bpy.ops.challencap.capture("INVOKE_DEFAULT")
    start, cancelled_in = time.perf_counter(), None
    while time.perf_counter() - start < 120:
        yield 0.25
        log(f"second capture: {current_status()!r}")
        if re.search(r"detect [1-9]", current_status() or ""):  # Esc once detection is under way
            cancelled_in = current_status()
            pointer_at(win, region)
            xdotool("keydown", "Escape")
            yield 0.1
            xdotool("keyup", "Escape")
            break
    end = time.perf_counter()
    while time.perf_counter() - end < 60 and current_status():
        yield 0.25
    yield 1.0
    report["esc"] = {
        "first_frame_s": end - start if cancelled_in else None,  # the same, on the warm engine
        "cancelled_in": cancelled_in,
        "seconds_to_stop": time.perf_counter() - end - 1.0,
        "unchanged": state() == before,
        "state": state(),
    }
    log(f"Esc in {cancelled_in!r}: scene unchanged {report['esc']['unchanged']}")
    screenshot("cancelled.png")


_script = steps()


def driver():
    try:
        return next(_script)
    except StopIteration:
        report["ok"] = True
    except Exception:
        report["error"] = traceback.format_exc()
        print(report["error"], flush=True)
    save_report()
    bpy.ops.wm.quit_blender()
    return None


os.environ.setdefault("GLOG_minloglevel", "2")
bpy.app.timers.register(driver, first_interval=2.0)
