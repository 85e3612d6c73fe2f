#!/usr/bin/env python
"""Build the Blender extension zip (Blender 4.2 LTS - 5.x) that installs with no internet.

    .venv/bin/python scripts/build_extension.py --out DIR [--no-wheels] [--platform linux-x64]

1. ``addon_manifest.toml`` is the source: ``challencap_blender/blender_manifest.toml`` is written
   from it, listing the bundled wheels (``./wheels/NAME.whl``) and the platforms they are for.
2. The wheels of the pinned runtime set are gathered into ``wheels/`` with pip, the way
   scripts/setup.sh resolves them (the CPU torch; mediapipe without its conflicting
   dependencies); numpy is left out (Blender ships it). pip reads your configured index or
   cache: run this where that is reachable, install the zip anywhere.
3. The package (code, shipped HybridNet weights, data files) and the wheels are zipped as
   ``DIR/challencap_blender-VERSION-PLATFORM.zip`` (``-nowheels`` with ``--no-wheels``: for a
   Blender whose Python already has the pinned set). Where a Blender binary is on PATH (or
   ``--blender``), ``blender --command extension validate`` checks the zip.

Install: Blender → Edit → Preferences → Get Extensions → ⌄ → Install from Disk → the zip.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "challencap_blender"
#: what the add-on imports at run time, pinned as scripts/setup.sh installs it (no numpy, bpy)
RUNTIME = [
    "torch==2.13.0",
    "opencv-python-headless==4.11.0.86",
    "scipy==1.17.1",
    "anny==0.6.2",
    "tqdm",
    "absl-py",
    "attrs",
    "flatbuffers",
    "protobuf>=4.25.3,<5",
    "matplotlib",
]
NO_DEPS = ["mediapipe==0.10.21"]
SKIP_WHEELS = ("numpy-",)  # Blender's own
EXCLUDE = ("__pycache__", ".pyc", ".ckpt", ".part")
PLATFORM_TAGS = {"linux-x64": "manylinux2014_x86_64", "windows-x64": "win_amd64", "macos-arm64": "macosx_11_0_arm64"}


def _toml_value(value) -> str:
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return str(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def write_manifest(source: Path, target: Path, wheels: list[str], platforms: list[str] | None) -> dict:
    """blender_manifest.toml (schema 1.0.0) from the source manifest plus wheels/platforms."""
    data = tomllib.loads(source.read_text())
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    plain = {k: v for k, v in data.items() if not isinstance(v, dict)}
    if wheels:
        plain["wheels"] = [f"./wheels/{w}" for w in wheels]
    if platforms:
        plain["platforms"] = platforms
    lines = ["# Written by scripts/build_extension.py from addon_manifest.toml: edit that file instead."]
    lines += [f"{k} = {_toml_value(v)}" for k, v in plain.items()]
    for name, table in tables.items():
        lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    target.write_text("\n".join(lines) + "\n")
    return {**plain, **tables}


def gather_wheels(folder: Path, platform: str, python: str = "3.11") -> list[str]:
    """pip download the runtime set for ``platform`` into ``folder``; returns the wheel names."""
    folder.mkdir(parents=True, exist_ok=True)
    base = [
        sys.executable,
        "-m",
        "pip",
        "download",
        "--quiet",
        "--disable-pip-version-check",
        "--only-binary=:all:",
        "--python-version",
        python,
        "--platform",
        PLATFORM_TAGS[platform],
        "-d",
        str(folder),
    ]
    if platform == "linux-x64":  # manylinux wheels come under several tags
        base[-2:-2] = [
            "--platform",
            "manylinux_2_28_x86_64",
            "--platform",
            "manylinux_2_17_x86_64",
            "--platform",
            "linux_x86_64",
        ]
    with tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False) as constraints:
        constraints.write("numpy==1.26.4\n")
    subprocess.run(base + ["-c", constraints.name] + RUNTIME, check=True)
    subprocess.run(base + ["--no-deps"] + NO_DEPS, check=True)
    Path(constraints.name).unlink()
    for wheel in folder.glob("*.whl"):
        if wheel.name.startswith(SKIP_WHEELS):
            wheel.unlink()
    return sorted(w.name for w in folder.glob("*.whl"))


def build(out: Path, platform: str, with_wheels: bool = True, log=print) -> Path:
    """Build the extension zip into ``out``; returns its path."""
    version = tomllib.loads((ROOT / "addon_manifest.toml").read_text())["version"]
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp) / "challencap_blender"
        shutil.copytree(
            PACKAGE,
            stage,
            ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.ckpt", "*.part*", "blender_manifest.toml"),
        )
        wheels = []
        if with_wheels:
            tick = time.perf_counter()
            wheels = gather_wheels(stage / "wheels", platform)
            size = sum(p.stat().st_size for p in (stage / "wheels").glob("*.whl")) / 1e6
            log(f"gathered {len(wheels)} wheels ({size:.0f} MB) in {time.perf_counter() - tick:.0f} s")
        manifest = write_manifest(
            ROOT / "addon_manifest.toml", stage / "blender_manifest.toml", wheels, [platform] if with_wheels else None
        )
        shutil.copy(stage / "blender_manifest.toml", PACKAGE / "blender_manifest.toml")
        name = f"{manifest['id']}-{version}-{platform if with_wheels else 'nowheels'}.zip"
        target = out / name
        part = target.with_suffix(".part.zip")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
            for path in sorted(stage.rglob("*")):
                if path.is_file():
                    # wheels are compressed already
                    kind = zipfile.ZIP_STORED if path.suffix == ".whl" else zipfile.ZIP_DEFLATED
                    zf.write(path, path.relative_to(stage).as_posix(), compress_type=kind)
        part.replace(target)
    log(f"wrote {target} ({target.stat().st_size / 1e6:.1f} MB)")
    return target


#: the first Blender with extensions (and ``blender --command extension validate``)
EXTENSIONS_SINCE = (4, 2)


def blender_version(exe: str) -> tuple[int, int] | None:
    """(major, minor) of the Blender binary ``exe`` from ``exe --version``, or None if it does
    not say (or does not run)."""
    import re

    try:
        out = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=120).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    m = re.search(r"Blender\s+(\d+)\.(\d+)", out)
    return (int(m.group(1)), int(m.group(2))) if m else None


def validate(zip_path: Path, blender: str | None) -> None:
    """``blender --command extension validate`` on the zip, where a Blender 4.2+ is given or on
    PATH; an older Blender (no extensions) or none is skipped with a one-line message."""
    exe = blender or shutil.which("blender")
    if not exe:
        print("no Blender binary on PATH: skipped `blender --command extension validate`")
        return
    version = blender_version(exe)
    if version is None or version < EXTENSIONS_SINCE:
        found = "an unknown version" if version is None else f"Blender {version[0]}.{version[1]}"
        print(f"{exe} is {found}, older than 4.2 (no extensions): skipped `extension validate`; the zip is written")
        return
    subprocess.run([exe, "--command", "extension", "validate", str(zip_path)], check=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for the zip")
    parser.add_argument("--platform", choices=sorted(PLATFORM_TAGS), default="linux-x64")
    parser.add_argument("--no-wheels", action="store_true", help="code only (Blender's Python has the pinned set)")
    parser.add_argument("--blender", default=None, help="a Blender binary to validate the zip with")
    args = parser.parse_args()
    zip_path = build(args.out, args.platform, not args.no_wheels)
    validate(zip_path, args.blender)


if __name__ == "__main__":
    main()
