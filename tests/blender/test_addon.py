"""The add-on in Blender (bpy module): registration, the panel's settings, the Capture operator
end to end on 10 demo frames, and a cancelled or failing capture leaving the scene unchanged."""

import json
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.blender
bpy = pytest.importorskip("bpy")

from support.paths import ROOT  # noqa: E402

import challencap_blender  # noqa: E402
from challencap_blender.core.pipeline.demo import demo_clip  # noqa: E402


@pytest.fixture
def addon():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    challencap_blender.register()
    yield bpy.context.scene
    challencap_blender.unregister()


def _state():
    return {
        kind: sorted(b.name for b in getattr(bpy.data, kind))
        for kind in ("objects", "actions", "armatures", "meshes", "cameras")
    }


def test_register_unregister_register_again():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for _ in range(2):
        challencap_blender.register()
        assert hasattr(bpy.types.Scene, "challencap")
        assert hasattr(bpy.types, "CHALLENCAP_PT_main") and hasattr(bpy.types, "CHALLENCAP_OT_capture")
        assert bpy.context.scene.challencap.lambda_t == 20.0
        challencap_blender.unregister()
        assert not hasattr(bpy.types.Scene, "challencap")
        assert not hasattr(bpy.types, "CHALLENCAP_PT_main")


def test_panel_settings_drive_the_capture_options(addon):
    from challencap_blender.blender.props import capture_options

    s = addon.challencap
    s.video = "/nowhere.mp4"
    s.camera_mode, s.fov_deg = "FOV", 40.0
    s.frame_start, s.frame_end = 40, 50
    s.use_hybrid, s.lambda_s = False, 0.5
    options = capture_options(s)
    assert options.camera.fov_deg == 40.0 and options.frames == "40:50"
    assert options.stages == ("init", "refine") and options.optimization.lambda_s == 0.5
    s.frame_end = 30
    with pytest.raises(ValueError, match="empty"):
        capture_options(s)


@pytest.mark.slow
def test_capture_operator_bakes_a_new_action_on_10_demo_frames(addon, tmp_path):
    video, _ = demo_clip()
    s = addon.challencap
    s.video, s.frame_start, s.frame_end = str(video), 40, 50
    s.camera_mode, s.fov_deg = "FOV", 35.0
    before = _state()
    assert bpy.ops.challencap.capture() == {"FINISHED"}
    after = _state()
    new_arms = [o for o in bpy.data.objects if o.type == "ARMATURE" and o.name not in before["objects"]]
    assert len(new_arms) == 1 and len(after["actions"]) == len(before["actions"]) + 1
    action = new_arms[0].animation_data.action
    assert action is not None and addon.frame_end - addon.frame_start + 1 == 10
    # the capture is undoable as one step (the operator is REGISTER | UNDO) and exports
    assert "UNDO" in bpy.types.CHALLENCAP_OT_capture.bl_options
    bpy.context.view_layer.objects.active = new_arms[0]
    new_arms[0].select_set(True)
    # Export writes the active armature and its mesh in the three formats
    s.output_dir = str(tmp_path)
    assert "fbx_preset" in [p.identifier for p in bpy.ops.challencap.export.get_rna_type().properties]
    assert bpy.ops.challencap.export(fbx_preset="unreal") == {"FINISHED"}
    for suffix in (".fbx", ".glb", ".bvh"):
        path = tmp_path / f"{new_arms[0].name}{suffix}"
        assert path.is_file() and path.stat().st_size > 0, suffix
    # Refine Again: the saved capture's optimization only, with a new smoothness: a new action on
    # the same armature, the capture's one stashed, the camera still the capture's
    from challencap_blender.blender.bake import STASH_TRACK
    from challencap_blender.blender.capture_op import CAPTURE_DIR_PROP

    arm = new_arms[0]
    assert (Path(arm[CAPTURE_DIR_PROP]) / "detections.npz").is_file()
    s.smoothness = 0.9
    objects = set(bpy.data.objects.keys())
    assert bpy.ops.challencap.refine_again() == {"FINISHED"}
    refined = arm.animation_data.action
    assert refined is not None and refined != action and set(bpy.data.objects.keys()) == objects
    assert any(st.action == action for st in arm.animation_data.nla_tracks[STASH_TRACK].strips)
    saved = json.loads(str(np.load(Path(arm[CAPTURE_DIR_PROP]) / "motion.npz")["options"]))
    assert saved["options"]["smoothness"] == pytest.approx(0.9)
    # a change Refine Again cannot make is a clear error, and the scene stays as it was
    s.frame_start = 41
    with pytest.raises(RuntimeError, match="frames needs a new capture"):
        bpy.ops.challencap.refine_again()
    assert arm.animation_data.action == refined


@pytest.mark.slow
def test_failed_and_cancelled_captures_leave_the_scene_unchanged(addon, tmp_path):
    from challencap_blender.blender.capture_op import apply_capture, capture_job
    from challencap_blender.core.pipeline.options import CaptureOptions
    from challencap_blender.worker import CaptureWork

    s = addon.challencap
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"this is not a video")
    s.video = str(bad)
    before = _state()
    # an operator reporting an error raises in scripts; the user sees the same message
    with pytest.raises(RuntimeError, match="not a video"):
        bpy.ops.challencap.capture()
    assert _state() == before
    s.video = str(tmp_path / "missing.mp4")
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.challencap.capture()
    assert _state() == before
    # the worker cancelled while it runs: apply reports it and touches nothing
    video, _ = demo_clip()
    job = capture_job(CaptureWork(str(video), CaptureOptions.from_dict({"frames": "0:60", "fov_deg": 35.0}))).start()
    job.cancel()
    job.wait(120)
    assert job.finished
    status, message = apply_capture(bpy.context, job)
    assert status == {"CANCELLED"} and "cancelled" in message
    assert _state() == before
    # a finished worker's result bakes; a baking failure removes what it made
    options = CaptureOptions.from_dict({"frames": "40:45", "fov_deg": 35.0, "stages": "init"})
    job = capture_job(CaptureWork(str(video), options)).start()
    job.wait(300)
    assert job.error is None and job.stage in ("fit", "shape", "detect") and np.isfinite(job.fps)
    job.result.motion.quats[:] = np.nan  # a broken result: baking must fail cleanly
    status, message = apply_capture(bpy.context, job)
    assert status == {"CANCELLED"} and "could not be baked" in message, message
    assert _state() == before


@pytest.mark.parametrize(
    "video,template_file,message",
    [
        ("missing.mp4", None, "does not exist"),
        ("zero.mp4", None, "not a video"),
        ("text.mp4", None, "not a video"),
        ("truncated.mp4", None, "not a video"),
        ("nobody.mp4", None, "no person was detected"),
        ("demo", "garbage.npz", "garbage.npz"),
        ("demo", "empty.obj", "has no triangles"),
        ("demo", "degenerate.obj", "a body scan has thousands"),
    ],
)
def test_each_bad_input_is_reported_and_leaves_the_scene_unchanged(
    addon, bad_videos, tmp_path, video, template_file, message
):
    """The bad-input matrix from the panel: the operator reports what is wrong (in scripts it
    raises), Blender carries on, and nothing is added to the scene."""
    s = addon.challencap
    s.video = str(demo_clip()[0] if video == "demo" else bad_videos / video)
    if video == "demo":
        s.frame_start, s.frame_end = 40, 45
    if template_file:
        (tmp_path / "garbage.npz").write_bytes(np.random.default_rng(0).bytes(3000))
        (tmp_path / "empty.obj").write_text("")
        (tmp_path / "degenerate.obj").write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n")
        s.template_source, s.template_file = "FILE", str(tmp_path / template_file)
    bpy.ops.mesh.primitive_cube_add()  # the user's scene
    before = _state()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.challencap.capture()
    assert _state() == before and bpy.context.mode == "OBJECT"


def test_built_extension_registers_under_blenders_extension_namespace(tmp_path):
    """scripts/build_extension.py's zip (code only here; the wheels are the same pip set) holds
    a valid manifest, and the package registers from it as bl_ext.<repo>.challencap_blender."""
    import importlib
    import subprocess
    import sys
    import tomllib
    import types
    import zipfile

    root = ROOT
    subprocess.run(
        [sys.executable, str(root / "scripts" / "build_extension.py"), "--out", str(tmp_path), "--no-wheels"],
        check=True,
        capture_output=True,
    )
    (zip_path,) = tmp_path.glob("challencap_blender-*-nowheels.zip")
    with zipfile.ZipFile(zip_path) as zf:
        names = zf.namelist()
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
        zf.extractall(tmp_path / "user_default" / "challencap_blender")
    assert (
        "__init__.py" in names
        and "weights/hybridnet.pt" in names
        and "weights/confidence.json" in names
        and "blender/ui.py" in names
    )
    assert not any("__pycache__" in n for n in names)
    source = tomllib.loads((root / "addon_manifest.toml").read_text())
    assert manifest["schema_version"] == "1.0.0" and manifest["id"] == source["id"] == "challencap_blender"
    assert manifest["blender_version_min"] == "4.2.0" and isinstance(manifest["permissions"], dict)
    # Blender imports an installed extension as bl_ext.<repository>.<id>
    for name, path in (("bl_ext", tmp_path), ("bl_ext.user_default", tmp_path / "user_default")):
        module = types.ModuleType(name)
        module.__path__ = [str(path)]
        sys.modules[name] = module
    try:
        ext = importlib.import_module("bl_ext.user_default.challencap_blender")
        bpy.ops.wm.read_factory_settings(use_empty=True)
        for _ in range(2):
            ext.register()
            assert hasattr(bpy.types.Scene, "challencap") and hasattr(bpy.ops.challencap, "capture")
            props = importlib.import_module("bl_ext.user_default.challencap_blender.blender.props")
            assert props.CHALLENCAP_AP_preferences.bl_idname == "bl_ext.user_default.challencap_blender"
            ext.unregister()
            assert not hasattr(bpy.types.Scene, "challencap")
    finally:
        for name in [n for n in sys.modules if n == "bl_ext" or n.startswith("bl_ext.")]:
            del sys.modules[name]


def test_in_blender_runner_passes_pytest_arguments_and_exit_code():
    """tests/run_in_blender.py (what `blender -b -P` runs) hands its arguments after `--` to
    pytest and exits with pytest's code; run here with this Python instead of Blender's."""
    import subprocess
    import sys

    runner = ROOT / "tests" / "run_in_blender.py"
    ok = subprocess.run(
        [sys.executable, str(runner), "--", "-q", "tests/core/model/test_metrics.py"], capture_output=True, text=True
    )
    assert ok.returncode == 0 and "passed" in ok.stdout, ok.stdout[-2000:]
    bad = subprocess.run(
        [sys.executable, str(runner), "--", "-q", "tests/core/model/test_metrics.py", "-k", "no_such_test"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode != 0


def _wait_for_stage(job, stage: str, timeout: float = 120.0) -> None:
    import time

    start = time.monotonic()
    while job.stage != stage and not job.finished and time.monotonic() - start < timeout:
        time.sleep(0.05)
    assert job.stage == stage, (job.stage, job.error)


@pytest.mark.slow
def test_a_selected_mesh_is_rigged_inside_the_capture_job_and_esc_stops_it(addon, template):
    """Rigging the template mesh is the capture job's first stage, not work on the UI thread;
    a cancel during it leaves the scene as it was. Rig Template's job cancels the same way."""
    from challencap_blender.blender.capture_op import _job_from_settings
    from challencap_blender.blender.jobs import BackgroundJob, unsuccessful
    from challencap_blender.blender.operators import scan_from_object
    from challencap_blender.rigging.rig import rig_scan

    mesh = bpy.data.meshes.new("performer")
    mesh.from_pydata(template.vertices[:, [0, 2, 1]].tolist(), [], template.faces.tolist())  # Z up
    obj = bpy.data.objects.new("performer", mesh)
    addon.collection.objects.link(obj)
    video, _ = demo_clip()
    s = addon.challencap
    s.video, s.frame_start, s.frame_end = str(video), 40, 50
    s.template_source, s.template_object = "OBJECT", obj
    before = _state()
    job = _job_from_settings(bpy.context)
    assert job.stage == "starting"  # preparing the job rigged nothing
    job.start()
    _wait_for_stage(job, "fit body")
    job.cancel()
    job.wait(60)
    assert job.finished and job.cancelled
    assert unsuccessful(job, "Capture") == ({"CANCELLED"}, "Capture cancelled; the scene is unchanged")
    assert _state() == before
    # Rig Template's job: the same class, the same cancel
    scan = scan_from_object(obj)
    rig = BackgroundJob(lambda progress, cancel: rig_scan(scan, progress=progress, cancel=cancel), "Rig Template")
    rig.start()
    _wait_for_stage(rig, "fit body")
    assert rig.status().startswith("Rig Template: fit body") and rig.status().endswith("Esc to cancel")
    rig.cancel()
    rig.wait(60)
    assert rig.finished and rig.cancelled and _state() == before


class _Layout:
    """Stands in for bpy's UILayout: records what the panel draws and fails on a property the
    settings do not have (Blender would draw an error row there)."""

    def __init__(self, drawn: list):
        self.drawn = drawn

    def box(self, **kwargs):
        return self

    column = row = box

    def label(self, **kwargs):
        pass

    def operator(self, idname, **kwargs):
        self.drawn.append(idname)

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, name
        self.drawn.append(name)


def test_the_panel_draws_every_generated_option(addon):
    from types import SimpleNamespace

    from challencap_blender.blender.props import panel_leaves
    from challencap_blender.blender.ui import classes

    s = addon.challencap
    drawn: list = []
    s.target_armature = bpy.data.objects.new("target", bpy.data.armatures.new("target"))
    for source in ("ANNY", "OBJECT", "FILE"):
        for mode in ("DEFAULT", "FOV", "LENS", "INTRINSICS"):
            s.template_source, s.camera_mode = source, mode
            for panel in classes:  # the main panel and Advanced
                panel.draw(SimpleNamespace(layout=_Layout(drawn)), bpy.context)
    s.target_armature = None
    assert {leaf.key for leaf in panel_leaves()} <= set(drawn)
    assert {"challencap.capture", "challencap.export", "challencap.rig_template", "challencap.retarget"} <= set(drawn)


def test_the_panel_is_in_the_animators_order_with_advanced_closed(addon):
    from types import SimpleNamespace

    from challencap_blender.blender.ui import CHALLENCAP_PT_advanced, CHALLENCAP_PT_main

    drawn: list = []
    CHALLENCAP_PT_main.draw(SimpleNamespace(layout=_Layout(drawn)), bpy.context)
    order = [drawn.index(k) for k in ("video", "template_source", "quality", "challencap.capture", "challencap.export")]
    assert order == sorted(order), drawn
    assert "lambda_t" not in drawn and "body_height" not in drawn  # the raw weights and sliders are Advanced's
    assert CHALLENCAP_PT_advanced.bl_parent_id == CHALLENCAP_PT_main.bl_idname
    assert "DEFAULT_CLOSED" in CHALLENCAP_PT_advanced.bl_options


def test_a_quality_preset_sets_the_panels_controls(addon):
    from challencap_blender.core.pipeline.options import QUALITY_PRESETS

    s = addon.challencap
    for name, preset in QUALITY_PRESETS.items():
        s.quality = name
        assert all(getattr(s, k) == v for k, v in preset.items()), name
    s.quality = "balanced"


def test_find_people_shows_them_numbered_and_a_pick_sets_the_person(addon):
    video, _ = demo_clip()
    s = addon.challencap
    s.video, s.frame_start, s.frame_end = str(video), 0, 60
    assert bpy.ops.challencap.find_people() == {"FINISHED"}
    image = bpy.data.images["ChallenCap People"]
    assert s.people_found >= 2 and 512 in tuple(image.size)
    assert bpy.ops.challencap.pick_person(index=2) == {"FINISHED"} and s.person == "2"
    s.person = str(s.people_found + 1)
    with pytest.raises(RuntimeError, match=f"no person {s.people_found + 1}"):
        bpy.ops.challencap.find_people()


def test_the_references_sub_panel_builds_trains_and_uses_weights(addon, tmp_path, skeleton, monkeypatch):
    """References: Build a session (its views' captures stand in: synthetic, see
    support/reference_sessions.py), Train a short fine-tune, Use the weights; a missing session
    and a Train before any Build are errors."""
    from support import reference_sessions as sessions

    from challencap_blender.core.hybridnet.network import read_weights
    from challencap_blender.training import finetune as finetune_module
    from challencap_blender.training import sessions as build_module

    s = addon.challencap
    assert "CHALLENCAP_PT_references" in dir(bpy.types) and bpy.types.CHALLENCAP_PT_references.bl_options == {
        "DEFAULT_CLOSED"
    }
    s.references_out = str(tmp_path / "refs")
    s.references_weights = str(tmp_path / "mine.pt")
    with pytest.raises(RuntimeError, match="choose the session folder first"):
        bpy.ops.challencap.references_build()
    with pytest.raises(RuntimeError, match="Build the session first"):
        bpy.ops.challencap.references_train()
    cams = sessions.cameras()
    views = sessions.views(skeleton, sessions.performance(skeleton), cams)

    def capture_view(video, camera, progress=None, cancel=None):
        return views[video.stem]

    monkeypatch.setattr(build_module, "capture_view", capture_view)
    short = finetune_module.FinetuneOptions(epochs=1, iterations=3)
    monkeypatch.setattr(finetune_module, "FinetuneOptions", lambda: short)  # a short run: the path, not the learning
    s.references_session = str(sessions.session_folder(tmp_path, cams))
    assert bpy.ops.challencap.references_build() == {"FINISHED"}
    assert (tmp_path / "refs" / "takes.npz").is_file()
    assert bpy.ops.challencap.references_train() == {"FINISHED"}
    record = read_weights(tmp_path / "mine.pt")["finetune"]
    assert record["references"][0]["path"] == str((tmp_path / "refs" / "takes.npz").resolve())

    class Prefs:  # the add-on's preferences (registered here as a module, not an enabled add-on)
        weights = ""

    prefs = Prefs()
    monkeypatch.setattr("challencap_blender.blender.props.preferences", lambda context=None: prefs)
    assert bpy.ops.challencap.references_use() == {"FINISHED"} and prefs.weights == str(tmp_path / "mine.pt")
    (tmp_path / "evil.pt").write_bytes(b"not weights")
    s.references_weights = str(tmp_path / "evil.pt")
    with pytest.raises(RuntimeError, match="not a readable HybridNet weights file"):
        bpy.ops.challencap.references_use()
    assert prefs.weights == str(tmp_path / "mine.pt")
