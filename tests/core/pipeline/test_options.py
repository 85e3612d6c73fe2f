"""The options schema: strict parsing, round trips, and every option reachable from the three
front ends (command line, batch jobs file, the add-on's panel and preferences)."""

import json
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from support.paths import ROOT

from challencap_blender.cli import build_parser, main, options_from_args
from challencap_blender.core.pipeline.options import FRONT_ENDS, UNREACHABLE, CaptureOptions, file_sha256, option_leaves
from challencap_blender.core.util.schema import flatten

#: options that are only valid together with another one
COMPANIONS = {"sensor_mm": {"focal_mm": 26.0}}


def _sample(leaf, tmp_path: Path):
    """A valid value of the option that differs from its default."""
    if leaf.kind == "bool":
        return not leaf.default
    if leaf.kind == "strs":
        return tuple(leaf.default[:-1]) if leaf.key == "stages" else tuple(leaf.meta["choices"][:2])
    if leaf.meta["choices"] is not None:
        return next(c for c in leaf.meta["choices"] if c != leaf.default)
    if leaf.kind == "str":
        samples = {"frames": "3:9", "intrinsics": "1000,1000,540,960", "person": "640,360", "up": "0,-1,0.2"}
        return samples.get(leaf.key, str(tmp_path / f"{leaf.key}.dat"))
    lo, hi = leaf.meta["min"], leaf.meta["max"]
    base = leaf.default if leaf.default is not None else leaf.meta["panel_default"] or 1.0
    value = base + 1 if leaf.kind == "int" else base * 0.5 if base else 0.25
    if hi is not None and value > hi:
        value = (lo + hi) / 2 if leaf.kind == "float" else hi
    if lo is not None and value < lo:
        value = lo
    assert value != leaf.default, leaf.key
    return value


def test_keys_are_unique_and_every_option_documents_itself():
    leaves = option_leaves()
    assert len({leaf.key for leaf in leaves}) == len(leaves)
    for leaf in leaves:
        assert leaf.help and not leaf.help.endswith("."), leaf.key  # a phrase, as argparse shows it
    # defaults are the pipeline's: the paper's weights, every stage
    options = CaptureOptions()
    assert (options.optimization.lambda_2d, options.optimization.lambda_t, options.optimization.lambda_s) == (
        1.0,
        20.0,
        0.3,
    )
    assert options.stages == ("init", "hybrid", "refine") and options.camera.sensor_mm is None


def test_from_dict_is_strict_and_round_trips():
    with pytest.raises(ValueError, match=r"unknown option\(s\) lamda_t; allowed: .*lambda_t"):
        CaptureOptions.from_dict({"lamda_t": 3})
    with pytest.raises(ValueError, match=r"unknown option\(s\) camera.lambda_t"):
        CaptureOptions.from_dict({"camera": {"lambda_t": 3}})
    with pytest.raises(ValueError, match="'lambda_t' must be in"):
        CaptureOptions.from_dict({"lambda_t": -1})
    with pytest.raises(ValueError, match="'fit_iterations' is a whole number"):
        CaptureOptions.from_dict({"fit_iterations": 2.5})
    with pytest.raises(ValueError, match="'device'.*not one of cpu, cuda"):
        CaptureOptions.from_dict({"device": "tpu"})
    with pytest.raises(ValueError, match="sensor_mm goes with focal_mm"):
        CaptureOptions.from_dict({"sensor_mm": 24})
    with pytest.raises(ValueError, match="at most one of fov"):
        CaptureOptions.from_dict({"fov_deg": 40, "focal_mm": 30})
    with pytest.raises(ValueError, match="must include 'init'"):
        CaptureOptions.from_dict({"stages": "hybrid"})
    # flat keys, aliases and nested groups mean the same
    a = CaptureOptions.from_dict({"fov": 40, "lambda_t": 10, "fit_iterations": 5, "stages": "init,refine"})
    b = CaptureOptions.from_dict(
        {
            "camera": {"fov_deg": 40.0},
            "optimization": {"lambda_t": 10.0},
            "fit": {"iterations": 5},
            "stages": ["init", "refine"],
        }
    )
    assert a == b and a.camera.fov_deg == 40.0 and a.fit.iterations == 5
    back = CaptureOptions.from_dict(json.loads(json.dumps(a.to_dict())))
    assert back == a
    # base + overrides
    c = CaptureOptions.from_dict({"lambda_s": 0.1}, base=a)
    assert c.optimization.lambda_s == 0.1 and c.optimization.lambda_t == 10.0


def test_a_quality_preset_sets_its_options_unless_they_are_given():
    from challencap_blender.core.pipeline.options import QUALITY_PRESETS

    assert CaptureOptions.from_dict({"quality": "balanced"}) == CaptureOptions()  # the defaults
    for name, preset in QUALITY_PRESETS.items():
        o = CaptureOptions.from_dict({"quality": name})
        assert o.quality == name and all(getattr(o, k) == v for k, v in preset.items()), name
    fast = CaptureOptions.from_dict({"quality": "fast", "pose_model": "heavy"})
    assert fast.pose_model == "heavy" and not fast.silhouettes  # the option given wins over the preset
    again = CaptureOptions.from_dict(json.loads(json.dumps(fast.to_dict())))  # a saved capture reruns as it ran
    assert again == fast
    assert CaptureOptions.from_dict({"quality": "fast"}, base=fast).pose_model == "lite"
    with pytest.raises(ValueError, match="'quality'.*not one of fast, balanced, best"):
        CaptureOptions.from_dict({"quality": "ultra"})


def test_every_option_reaches_the_command_line(tmp_path):
    parser = build_parser()
    for leaf in option_leaves():
        if leaf.key in UNREACHABLE.get("cli", {}):
            continue
        value = _sample(leaf, tmp_path)
        flag = leaf.flag
        if leaf.kind == "bool":
            argv = [flag if value else "--no-" + flag[2:]]
        else:
            argv = [flag, ",".join(value) if isinstance(value, tuple) else str(value)]
        for key, other in COMPANIONS.get(leaf.key, {}).items():
            argv += ["--" + key.replace("_", "-"), str(other)]
        args = parser.parse_args(["capture", "--demo", "--out", str(tmp_path), *argv])
        assert flatten(options_from_args(args))[leaf.key] == value, leaf.key


@pytest.mark.parametrize("command", ["capture", "bake", "synth", "rig", "retarget", "train"])
def test_every_commands_help_prints_and_lists_its_options(command, capsys):
    """--help exits 0 with every option's flag (argparse %-formats help: a '50 %' in an option's
    help once made `capture --help` a traceback)."""
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and "usage:" in out
    if command == "capture":
        for leaf in option_leaves():
            if leaf.key not in UNREACHABLE.get("cli", {}):
                assert leaf.flag in out, leaf.key


def test_every_option_reaches_the_batch_jobs_file(tmp_path):
    from challencap_blender.batch import capture_options, load_jobs

    video = tmp_path / "clip.mp4"
    video.write_bytes(b"")
    for leaf in option_leaves():
        if leaf.key in UNREACHABLE.get("batch", {}):
            continue
        value = _sample(leaf, tmp_path)
        jobs = tmp_path / "jobs.toml"
        toml_value = json.dumps(list(value) if isinstance(value, tuple) else value)
        text = f'[[take]]\nvideo = "clip.mp4"\n{leaf.key} = {toml_value}\n'
        text += "".join(f"{key} = {json.dumps(other)}\n" for key, other in COMPANIONS.get(leaf.key, {}).items())
        tomllib.loads(text)
        jobs.write_text(text)
        batch = load_jobs(jobs)
        assert flatten(capture_options(batch.takes[0]))[leaf.key] == value, leaf.key
    # and as a group table in the defaults
    jobs.write_text('[defaults.optimization]\nlambda_t = 7.0\n[[take]]\nvideo = "clip.mp4"\n')
    assert capture_options(load_jobs(jobs).takes[0]).optimization.lambda_t == 7.0


def test_every_option_reaches_the_panel_or_is_listed_with_a_reason(tmp_path):
    bpy = pytest.importorskip("bpy")
    import challencap_blender
    from challencap_blender.blender.props import CAMERA_MODES, PREFERENCE_KEYS, capture_options

    bpy.ops.wm.read_factory_settings(use_empty=True)
    challencap_blender.register()
    try:
        reached = set()
        for leaf in option_leaves():
            if leaf.key in UNREACHABLE["panel"]:
                assert UNREACHABLE["panel"][leaf.key]
                continue
            value = _sample(leaf, tmp_path)
            s = bpy.context.scene.challencap
            prefs = SimpleNamespace(weights="", device="cpu")
            if leaf.key in PREFERENCE_KEYS:
                setattr(prefs, leaf.key, value)
            elif leaf.key == "template":
                s.template_source, s.template_file = "FILE", value
            elif leaf.key == "frames":
                s.frame_start, s.frame_end = 3, 9
            elif leaf.key == "stages":
                s.use_refine = False
            else:
                mode = next((m for m, keys in CAMERA_MODES.items() if leaf.key in keys), None)
                if mode is not None:
                    s.camera_mode = mode
                setattr(s, leaf.key, set(value) if leaf.kind == "strs" else value)
            got = flatten(capture_options(s, prefs))[leaf.key]
            assert got == pytest.approx(value) if leaf.kind == "float" else got == value, leaf.key
            reached.add(leaf.key)
            bpy.ops.wm.read_factory_settings(use_empty=True)
            challencap_blender.unregister()
            challencap_blender.register()
        assert set(FRONT_ENDS["panel"]) <= reached
    finally:
        challencap_blender.unregister()


def test_version_is_one_everywhere():
    import challencap_blender

    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    manifest = tomllib.loads((ROOT / "addon_manifest.toml").read_text())
    assert challencap_blender.__version__ == pyproject["project"]["version"] == manifest["version"]
    legacy = ".".join(str(v) for v in challencap_blender.bl_info["version"])
    assert legacy == challencap_blender.__version__
    assert manifest["tagline"] == challencap_blender.bl_info["description"]


@pytest.mark.slow
def test_motion_keeps_its_provenance_and_reruns_from_it(demo_capture, tmp_path):
    from challencap_blender.core.hybridnet.network import SHIPPED_WEIGHTS
    from challencap_blender.core.io.motion import Motion

    record = json.loads(str(Motion.load(demo_capture / "motion.npz").extras["options"]))
    assert record["version"] == "0.1.0" and record["demo"] is True
    assert record["hybridnet_weights_sha256"] == file_sha256(SHIPPED_WEIGHTS)
    assert record["options"]["frames"] == "40:50" and record["options"]["export"]["blender"] is True
    # rerun from the saved options: the same settings, a flag given beside them wins
    out = tmp_path / "again"
    assert (
        main(
            [
                "capture",
                "--options-from",
                str(demo_capture / "motion.npz"),
                "--out",
                str(out),
                "--stages",
                "init",
                "--no-blender",
                "--quiet",
            ]
        )
        == 0
    )
    again = json.loads(str(Motion.load(out / "motion.npz").extras["options"]))
    expected = dict(record["options"], stages=["init"], export={**record["options"]["export"], "blender": False})
    assert again["options"] == expected and again["demo"] is True
    first, init_only = Motion.load(demo_capture / "motion.npz"), Motion.load(out / "motion.npz")
    np.testing.assert_allclose(init_only.keypoints2d, first.keypoints2d)
    # --stages init ran the initial fit alone
    np.testing.assert_array_equal(init_only.quats, init_only.extras["quats_init"])
    assert "quats_hybrid" not in init_only.extras and str(init_only.extras["stages"]) == "init"
    assert main(["capture", "--options-from", str(tmp_path / "nothing.npz"), "--out", str(out), "--quiet"]) == 2


def test_device_is_checked_before_detection(monkeypatch, tmp_path):
    import torch

    from challencap_blender.core.pipeline import capture as pipeline
    from challencap_blender.core.pipeline.demo import demo_clip

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")

    def no_detection(*args, **kwargs):
        raise AssertionError("detection ran before the device was checked")

    monkeypatch.setattr(pipeline, "detect_video", no_detection)  # what capture detects with
    video, _ = demo_clip()
    with pytest.raises(ValueError, match="sees no CUDA GPU"):
        pipeline.capture(video, CaptureOptions.from_dict({"device": "cuda", "frames": "0:5"}))
    with pytest.raises(FileNotFoundError, match="HybridNet weights"):
        pipeline.capture(video, CaptureOptions.from_dict({"weights": str(tmp_path / "none.pt"), "frames": "0:5"}))
