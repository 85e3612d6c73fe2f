"""scripts/build_extension.py with whatever Blender is on PATH (issue 17, part 4)."""

import importlib.util
import stat
import sys
from pathlib import Path

from support.paths import ROOT


def _module():
    spec = importlib.util.spec_from_file_location("build_extension", ROOT / "scripts" / "build_extension.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


def test_an_old_blender_on_path_skips_validation_with_one_line(tmp_path, monkeypatch, capsys):
    build = _module()
    _fake_blender(tmp_path, "3.4.1")
    monkeypatch.setenv("PATH", f"{tmp_path}:{__import__('os').environ['PATH']}")
    zip_path = tmp_path / "x.zip"
    zip_path.write_bytes(b"")
    build.validate(zip_path, None)
    out = capsys.readouterr().out
    assert "Blender 3.4, older than 4.2" in out and "skipped" in out and len(out.strip().splitlines()) == 1
    assert not (tmp_path / "called").exists()


def test_a_current_blender_validates_the_zip(tmp_path):
    build = _module()
    exe = _fake_blender(tmp_path, "4.2.3")
    zip_path = tmp_path / "x.zip"
    zip_path.write_bytes(b"")
    build.validate(zip_path, str(exe))
    assert (tmp_path / "called").read_text() == f"--command extension validate {zip_path}"
    assert build.blender_version(str(tmp_path / "nothing")) is None
