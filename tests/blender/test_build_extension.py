"""scripts/build_extension.py: six targets (two Blender lines x three platforms), each resolved
under its own markers into a lock file, with the right manifest; validation with whatever
Blender tooling exists. Nothing here downloads the wheels."""

import importlib.util
import stat
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from support.paths import ROOT


def _module():
    spec = importlib.util.spec_from_file_location("build_extension", ROOT / "scripts" / "build_extension.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["build_extension"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


build = _module()
TARGETS = [(b, p) for b in build.BLENDERS for p in build.PLATFORMS]


def _fake_blender(folder: Path, version: str) -> Path:
    """A 'blender' that prints ``version`` for --version and records any other call."""
    exe = folder / "blender"
    exe.write_text(
        f"#!{sys.executable}\nimport sys, pathlib\n"
        f"if sys.argv[1:] == ['--version']:\n    print('Blender {version}')\n"
        f"else:\n    pathlib.Path({str(folder / 'called')!r}).write_text(' '.join(sys.argv[1:]))\n"
    )
    exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    return exe


@pytest.mark.parametrize("blender, platform", TARGETS)
def test_each_target_has_a_lock_of_exact_pins_with_our_runtime_and_no_mediapipe(blender, platform):
    lock = build.lock_path(blender, platform)
    assert lock.is_file(), f"{lock} missing: scripts/build_extension.py --lock"
    lines = [ln for ln in lock.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    pins = dict(build.read_lock(lock))
    assert len(pins) == len(lines), "every line of a lock is one name==version"
    for need in ("torch", "opencv-python-headless", "scipy", "anny", "tflite", "flatbuffers"):
        assert need in pins, need
    assert pins["torch"].startswith("2.13.0") and pins["scipy"] == "1.17.1"
    assert "mediapipe" not in pins and "numpy" not in pins  # never bundled; Blender ships numpy
    cuda = [n for n in pins if n.startswith(("nvidia-", "triton"))]
    if platform != "linux-x64":
        assert not cuda, cuda  # torch's CUDA markers are Linux's: a Windows/macOS resolve never has them
    if (blender, platform) == ("4.2-5.0", "linux-x64"):
        assert pins["torch"] == "2.13.0+cpu" and not cuda  # the CPU build, not PyPI's CUDA one


@pytest.mark.parametrize("blender", sorted(build.BLENDERS))
def test_the_manifest_states_the_blender_range_of_its_python(tmp_path, blender):
    out = tmp_path / "blender_manifest.toml"
    build.write_manifest(ROOT / "addon_manifest.toml", out, ["torch-2.13.0-cp313-cp313-win_amd64.whl"],
                         ["windows-x64"], blender)  # fmt: skip
    data = tomllib.loads(out.read_text())
    if blender == "4.2-5.0":  # Python 3.11: the Blenders before 5.1
        assert (data["blender_version_min"], data["blender_version_max"]) == ("4.2.0", "5.1.0")
    else:  # Python 3.13: 5.1 and later
        assert data["blender_version_min"] == "5.1.0" and "blender_version_max" not in data
    assert data["wheels"] == ["./wheels/torch-2.13.0-cp313-cp313-win_amd64.whl"]
    assert data["platforms"] == ["windows-x64"] and data["schema_version"] == "1.0.0"


def test_wheel_tags_are_checked_against_the_target():
    fits = build.wheel_fits
    assert fits("torch-2.13.0-cp313-cp313-win_amd64.whl", "3.13", "windows-x64")
    assert not fits("torch-2.13.0-cp311-cp311-win_amd64.whl", "3.13", "windows-x64")
    assert not fits("torch-2.13.0-cp313-cp313-manylinux_2_28_x86_64.whl", "3.13", "windows-x64")
    assert fits("torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl", "3.11", "linux-x64")
    assert fits("torch-2.13.0-cp313-none-macosx_14_0_arm64.whl", "3.13", "macos-arm64")
    assert fits("opencv_python_headless-4.11.0.86-cp37-abi3-win_amd64.whl", "3.13", "windows-x64")
    assert not fits("opencv_python_headless-4.11.0.86-cp37-abi3-macosx_13_0_x86_64.whl", "3.13", "macos-arm64")
    assert fits("tqdm-4.70.2-py3-none-any.whl", "3.11", "macos-arm64")
    assert fits("charset_normalizer-3.5.3-cp311-cp311-macosx_10_9_universal2.whl", "3.11", "macos-arm64")
    assert fits("nvidia_cuda_cupti-13.0.85-py3-none-manylinux_2_25_x86_64.whl", "3.13", "linux-x64")
    assert not fits("x-1.0-cp313-cp313-manylinux_2_34_x86_64.whl", "3.13", "linux-x64")  # newer than glibc 2.28


def test_a_lock_that_pins_mediapipe_is_refused_by_name(tmp_path, monkeypatch):
    monkeypatch.setattr(build, "LOCKS", tmp_path)
    build.lock_path("5.1+", "windows-x64").write_text("mediapipe==0.10.21\n")
    with pytest.raises(SystemExit, match="mediapipe"):
        build.gather_wheels(tmp_path / "w", "5.1+", "windows-x64")
    (tmp_path / build.lock_path("5.1+", "windows-x64").name).unlink()
    with pytest.raises(SystemExit, match="run with --lock"):
        build.gather_wheels(tmp_path / "w", "5.1+", "windows-x64")


def test_an_old_blender_and_no_bpy_skips_validation_with_one_line(tmp_path, monkeypatch, capsys):
    _fake_blender(tmp_path, "3.4.1")
    monkeypatch.setenv("PATH", f"{tmp_path}:{__import__('os').environ['PATH']}")
    monkeypatch.setattr(build, "bpy_extension_tool", lambda: None)
    zip_path = tmp_path / "x.zip"
    zip_path.write_bytes(b"")
    build.validate(zip_path, None)
    out = capsys.readouterr().out
    assert "Blender 3.4, older than 4.2" in out and "skipped" in out and len(out.strip().splitlines()) == 1
    assert not (tmp_path / "called").exists()


def test_a_current_blender_validates_the_zip(tmp_path):
    exe = _fake_blender(tmp_path, "4.2.3")
    zip_path = tmp_path / "x.zip"
    zip_path.write_bytes(b"")
    build.validate(zip_path, str(exe))
    assert (tmp_path / "called").read_text() == f"--command extension validate {zip_path}"
    assert build.blender_version(str(tmp_path / "nothing")) is None


@pytest.mark.blender
def test_blenders_own_extension_tool_passes_the_zip_and_catches_a_broken_manifest(tmp_path):
    tool = build.bpy_extension_tool()
    if tool is None:
        pytest.skip("no bpy module")
    zip_path = build.build(tmp_path, "5.1+", "windows-x64", with_wheels=False, log=lambda *_: None)
    with zipfile.ZipFile(zip_path) as z:
        names = z.namelist()
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
    assert manifest["blender_version_min"] == "5.1.0"
    assert any(n.startswith("models/pose_landmark_heavy") for n in names)  # the pinned networks travel
    assert not any("mediapipe" in n for n in names)
    build.validate(zip_path, str(tmp_path / "no-blender"), tool)  # raises on a failed validation
    broken = tmp_path / "broken.zip"
    with zipfile.ZipFile(zip_path) as src, zipfile.ZipFile(broken, "w") as dst:
        for n in names:
            data = src.read(n)
            if n == "blender_manifest.toml":
                data = data.replace(b'schema_version = "1.0.0"', b'schema_version = "nope"')
            dst.writestr(n, data)
    with pytest.raises(Exception):  # noqa: B017 - CalledProcessError from the tool
        build.validate(broken, str(tmp_path / "no-blender"), tool)
