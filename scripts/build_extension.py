#!/usr/bin/env python
"""Build the Blender extension zip that installs with no internet, for one Blender line and one
platform (six zips in all).

    .venv/bin/python scripts/build_extension.py --out DIR --blender 4.2-5.0|5.1+ \
        --platform linux-x64|windows-x64|macos-arm64 [--no-wheels] [--validate-with BLENDER]
    .venv/bin/python scripts/build_extension.py --lock     # re-resolve scripts/extension_locks/

1. ``addon_manifest.toml`` is the source: ``challencap_blender/blender_manifest.toml`` is written
   from it, with the Blender range of the target (4.2-5.0: Python 3.11, ``blender_version_max``
   5.1.0; 5.1+: Python 3.13, no maximum), its platform and the bundled wheels.
2. Each target's wheel set is a lock file in ``scripts/extension_locks/``, resolved once with
   ``uv pip compile --python-version --python-platform`` so every environment marker is the
   target's, not this machine's (``--lock``). A build downloads exactly those pins with
   ``pip download --no-deps`` for that Python and platform, checks every wheel's tags against the
   target, and leaves numpy out (Blender ships it). mediapipe is never bundled: the pose and hand
   networks run on our own runtime from the pinned model files in ``challencap_blender/models``.
3. The package (code, weights, model files) and the wheels are zipped as
   ``DIR/challencap_blender-VERSION-BLENDER-PLATFORM.zip`` (``nowheels`` instead of the platform
   with ``--no-wheels``: for a Blender whose Python already has the set). Where a Blender 4.2+
   binary is given or on PATH, ``blender --command extension validate`` checks the zip.

Install: Blender -> Edit -> Preferences -> Get Extensions -> v -> Install from Disk -> the zip.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "challencap_blender"
LOCKS = ROOT / "scripts" / "extension_locks"
#: what the add-on imports at run time (no numpy, bpy: Blender's own), as requirements.txt pins it
RUNTIME = [
    "torch==2.13.0",
    "opencv-python-headless==4.11.0.86",
    "scipy==1.17.1",
    "anny==0.6.2",
    "tqdm",
    "tflite==2.18.0",
    "flatbuffers==26.12.11",
    "c3d==0.6.0",
]
SKIP_WHEELS = ("numpy",)  # Blender's own
NEVER = ("mediapipe",)  # a test oracle only: no zip carries it
EXCLUDE = ("__pycache__", ".pyc", ".ckpt", ".part")


@dataclass(frozen=True)
class BlenderLine:
    """A range of Blender releases that share a Python: its version, the numpy it ships (a
    constraint for the resolve), and the manifest's blender_version_min/max."""

    python: str
    numpy: str
    version_min: str
    version_max: str | None


@dataclass(frozen=True)
class Platform:
    """A target platform: Blender's name for it, uv's --python-platform, and the wheel platform
    tags pip may take for it (most specific first)."""

    uv: str
    tags: tuple[str, ...]
    env: tuple[tuple[str, str], ...] = ()


BLENDERS = {
    "4.2-5.0": BlenderLine("3.11", "numpy==1.26.4", "4.2.0", "5.1.0"),
    "5.1+": BlenderLine("3.13", "numpy>=2.2,<3", "5.1.0", None),
}
#: Blender needs glibc 2.28 on Linux; torch 2.13's macOS wheels need macOS 14 (Sonoma)
_MANYLINUX = tuple(f"manylinux_2_{m}_x86_64" for m in range(28, 4, -1)) + (
    "manylinux2014_x86_64", "manylinux2010_x86_64", "manylinux1_x86_64", "linux_x86_64")  # fmt: skip
_MACOS = tuple(
    f"macosx_{v}_{arch}"
    for v in ("14_0", "13_0", "12_0", "11_0", *(f"10_{m}" for m in range(16, 8, -1)))
    for arch in ("arm64", "universal2")
)
PLATFORMS = {
    "linux-x64": Platform("x86_64-manylinux_2_28", _MANYLINUX),
    "windows-x64": Platform("x86_64-pc-windows-msvc", ("win_amd64",)),
    "macos-arm64": Platform("aarch64-apple-darwin", _MACOS, (("MACOSX_DEPLOYMENT_TARGET", "14.0"),)),
}


def lock_path(blender: str, platform: str) -> Path:
    """scripts/extension_locks/blender-4.2-linux-x64.txt and the like."""
    return LOCKS / f"blender-{blender.split('-')[0].rstrip('+')}-{platform}.txt"


def read_lock(path: Path) -> list[tuple[str, str]]:
    """(name, version) of each pin of a lock file (``name==version`` lines)."""
    pins = re.findall(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)", path.read_text(), re.M)
    return [(n.lower().replace("_", "-"), v) for n, v in pins]


def resolve(blender: str, platform: str) -> Path:
    """Write the target's lock file with uv, under the target's own markers."""
    line, plat = BLENDERS[blender], PLATFORMS[platform]
    LOCKS.mkdir(parents=True, exist_ok=True)
    uv = shutil.which("uv", path=str(Path(sys.executable).parent)) or shutil.which("uv")
    if uv is None:
        raise SystemExit("build_extension: uv is needed to resolve (scripts/setup.sh installs it into .venv)")
    with tempfile.TemporaryDirectory() as tmp:
        req, cons = Path(tmp) / "runtime.in", Path(tmp) / "blender.txt"
        req.write_text("\n".join(RUNTIME) + "\n")
        cons.write_text(line.numpy + "\n")
        out = lock_path(blender, platform)
        cmd = [uv, "pip", "compile", str(req), "-c", str(cons), "--python-version", line.python,
               "--python-platform", plat.uv, "--no-python-downloads", "--quiet", "--no-header",
               "--no-annotate", "--no-emit-package", "numpy", "-o", str(out)]  # fmt: skip
        if (blender, platform) == ("4.2-5.0", "linux-x64") and Path("/opt/wheels").is_dir():
            cmd += ["--find-links", "/opt/wheels"]  # the CPU torch for Linux (PyPI's pulls in CUDA)
        done = subprocess.run(cmd, env={**os.environ, **dict(plat.env)}, capture_output=True, text=True, check=False)
        if done.returncode:
            raise SystemExit(f"build_extension: resolving Blender {blender} {platform} failed: {done.stderr.strip()}")
        body = out.read_text()
        out.write_text(
            f"# Blender {blender} (Python {line.python}), {platform}: scripts/build_extension.py --lock\n" + body
        )
    return out


def wheel_fits(filename: str, python: str, platform: str) -> bool:
    """Whether a wheel file's tags install on CPython ``python`` ('3.13') on ``platform``."""
    from packaging.utils import parse_wheel_filename

    nodot = python.replace(".", "")
    interpreters = {f"cp{nodot}", f"py{nodot[0]}", f"py{nodot}", "py2.py3"}
    ok_platforms = set(PLATFORMS[platform].tags) | {"any"}
    for tag in parse_wheel_filename(filename)[3]:
        abi_ok = tag.abi in ("none", f"cp{nodot}") or (tag.abi == "abi3" and tag.interpreter.startswith("cp3")
                                                      and int(tag.interpreter[3:]) <= int(nodot[1:]))  # fmt: skip
        interp_ok = tag.interpreter in interpreters or tag.interpreter == "py3" or (tag.abi == "abi3" and abi_ok)
        if interp_ok and abi_ok and tag.platform in ok_platforms:
            return True
    return False


def gather_wheels(folder: Path, blender: str, platform: str) -> list[str]:
    """Download the target's locked wheels into ``folder`` (pip, --no-deps, the target's Python
    and platform tags) and check each fits; returns the wheel names. A failed download is one
    line naming the package and the target."""
    line, plat = BLENDERS[blender], PLATFORMS[platform]
    lock = lock_path(blender, platform)
    if not lock.is_file():
        raise SystemExit(f"build_extension: no lock file {lock}: run with --lock first")
    folder.mkdir(parents=True, exist_ok=True)
    base = [sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check", "--no-deps",
            "--only-binary=:all:", "--python-version", line.python, "--implementation", "cp",
            "-d", str(folder)]  # fmt: skip
    for tag in plat.tags:
        base += ["--platform", tag]
    for name, version in read_lock(lock):
        if name in SKIP_WHEELS:
            continue
        if name in NEVER:
            raise SystemExit(f"build_extension: {lock.name} pins {name}, which no zip may carry")
        done = subprocess.run(base + [f"{name}=={version}"], capture_output=True, text=True, check=False)
        if done.returncode:
            why = (done.stderr.strip().splitlines() or ["pip failed"])[-1]
            raise SystemExit(
                f"build_extension: cannot download {name}=={version} for Blender {blender} {platform}: {why}"
            )
    wheels = sorted(w.name for w in folder.glob("*.whl") if not w.name.lower().startswith(SKIP_WHEELS))
    misfits = [w for w in wheels if not wheel_fits(w, line.python, platform)]
    if misfits:
        raise SystemExit(f"build_extension: wheels that do not fit Blender {blender} {platform}: {', '.join(misfits)}")
    return wheels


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


def write_manifest(
    source: Path, target: Path, wheels: list[str], platforms: list[str] | None, blender: str = "4.2-5.0"
) -> dict:
    """blender_manifest.toml (schema 1.0.0) from the source manifest plus the target's Blender
    range (``blender``: a BLENDERS key), platforms and wheels."""
    data = tomllib.loads(source.read_text())
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    plain = {k: v for k, v in data.items() if not isinstance(v, dict)}
    line = BLENDERS[blender]
    plain["blender_version_min"] = line.version_min
    plain.pop("blender_version_max", None)
    if line.version_max:
        plain["blender_version_max"] = line.version_max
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


def build(out: Path, blender: str, platform: str, with_wheels: bool = True, log=print) -> Path:
    """Build the extension zip for a Blender line and a platform into ``out``; returns its path."""
    version = tomllib.loads((ROOT / "addon_manifest.toml").read_text())["version"]
    missing = [p.name for p in (PACKAGE / "models").glob("*.part")]
    if not any((PACKAGE / "models").glob("*.tflite")) or missing:
        raise SystemExit("build_extension: the pinned model files are missing: run scripts/fetch_models.py")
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
            wheels = gather_wheels(stage / "wheels", blender, platform)
            size = sum(p.stat().st_size for p in (stage / "wheels").glob("*.whl")) / 1e6
            log(f"gathered {len(wheels)} wheels ({size:.0f} MB) in {time.perf_counter() - tick:.0f} s")
        manifest = write_manifest(
            ROOT / "addon_manifest.toml",
            stage / "blender_manifest.toml",
            wheels,
            [platform] if with_wheels else None,
            blender,
        )
        shutil.copy(stage / "blender_manifest.toml", PACKAGE / "blender_manifest.toml")
        line = blender.split("-")[0].rstrip("+")
        name = f"{manifest['id']}-{version}-blender{line}-{platform if with_wheels else 'nowheels'}.zip"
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


def bpy_extension_tool() -> Path | None:
    """Blender's own extension command-line tool (the code behind ``blender --command
    extension``) inside the installed bpy module, or None."""
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return None
    root = Path(list(spec.submodule_search_locations)[0])
    found = sorted(root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    return found[-1] if found else None


def validate(zip_path: Path, blender: str | None, tool: Path | None = None) -> None:
    """Blender's ``extension validate`` on the zip: with the Blender 4.2+ given or on PATH, else
    with the same tool from the bpy module (``tool``, default bpy_extension_tool); with neither,
    or only an older Blender (no extensions), skipped with a one-line message."""
    exe = blender or shutil.which("blender")
    version = blender_version(exe) if exe else None
    if exe and version is not None and version >= EXTENSIONS_SINCE:
        subprocess.run([exe, "--command", "extension", "validate", str(zip_path)], check=True)
        return
    tool = tool or bpy_extension_tool()
    if tool is not None:
        subprocess.run([sys.executable, str(tool), "validate", str(zip_path)], check=True)
        print(f"validated with Blender's extension tool from the bpy module ({tool.parts[-6]})")
        return
    if not exe:
        print("no Blender binary on PATH and no bpy module: skipped `extension validate`")
        return
    found = "an unknown version" if version is None else f"Blender {version[0]}.{version[1]}"
    print(f"{exe} is {found}, older than 4.2 (no extensions), and no bpy module: skipped `extension validate`")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="folder for the zip")
    parser.add_argument("--blender", choices=sorted(BLENDERS), default="4.2-5.0", help="the Blender line")
    parser.add_argument("--platform", choices=sorted(PLATFORMS), default="linux-x64")
    parser.add_argument("--no-wheels", action="store_true", help="code only (Blender's Python has the pinned set)")
    parser.add_argument("--validate-with", default=None, metavar="BLENDER", help="a Blender binary to validate with")
    parser.add_argument("--lock", action="store_true", help="re-resolve every target's lock file with uv, then stop")
    args = parser.parse_args()
    if args.lock:
        for blender in BLENDERS:
            for platform in PLATFORMS:
                print(f"resolved {resolve(blender, platform).relative_to(ROOT)}")
        return
    if args.out is None:
        parser.error("--out is required (or --lock)")
    zip_path = build(args.out, args.blender, args.platform, not args.no_wheels)
    validate(zip_path, args.validate_with)


if __name__ == "__main__":
    main()
