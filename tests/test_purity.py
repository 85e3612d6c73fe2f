"""The layers hold: the pure packages never import Blender, and every import (absolute or
relative) points down the layer table of DESIGN.md."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "challencap_blender"
PURE = ["core", "rigging", "references", "training", "templates", "worker"]
FORBIDDEN = {"bpy", "mathutils", "bmesh", "gpu", "bl_math"}
#: the subpackages of core in the order of the data flow: each may import only those before it
CORE_FLOW = ("util", "model", "detect", "io", "fit", "hybridnet", "optimize", "render", "pipeline")
CORE = {f"core.{sub}" for sub in CORE_FLOW}
#: what each part of the package may import from the package (besides itself and ``_version``):
#: core is the bottom, in the order of CORE_FLOW; blender, batch and cli the top
ALLOWED = {
    **{f"core.{sub}": {f"core.{s}" for s in CORE_FLOW[:i]} for i, sub in enumerate(CORE_FLOW)},
    "core": set(),  # core/__init__.py
    "_version": set(),
    "rigging": CORE,
    "references": CORE,
    "training": CORE | {"references"},
    "templates": CORE | {"rigging"},
    "worker": CORE | {"rigging", "templates"},
    "blender": CORE | {"rigging", "references", "training", "templates", "worker"},  # (References: build, fine-tune)
    "batch": CORE | {"rigging", "references", "templates", "blender"},
    "cli": CORE | {"rigging", "references", "training", "templates", "blender", "batch"},
    "__main__": {"cli"},
    "__init__": {"blender"},
}


def _part(path: Path) -> str:
    """The layer-table entry a file belongs to: 'core.fit.monocular', 'cli', ..."""
    rel = path.relative_to(PACKAGE)
    if rel.parts[0] == "core" and len(rel.parts) > 2:
        return f"core.{rel.parts[1]}"
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _layer(parts: list[str]) -> str:
    """The layer-table entry of an in-package module path ['challencap_blender', 'core', 'fit', ...]."""
    if parts[1] == "core" and len(parts) > 2:
        return f"core.{parts[2]}"
    return parts[1]


def _imports(path: Path):
    """(top-level module, in-package part or None) of every import in a file, relative ones
    resolved against the file's own package."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = list(path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1])
    if path.name == "__init__.py":
        package = list(path.relative_to(PACKAGE.parent).parts[:-1])
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                yield parts[0], _layer(parts) if parts[0] == PACKAGE.name and len(parts) > 1 else None
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                parts = (node.module or "").split(".")
            else:
                base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
                parts = base + (node.module.split(".") if node.module else [])
            if parts[0] != PACKAGE.name:
                yield parts[0], None
            elif len(parts) > 2 or (len(parts) == 2 and parts[1] != "core"):
                yield PACKAGE.name, _layer(parts)
            else:  # "from .. import x" / "from ..core import x": the names are modules or subpackages
                for a in node.names:
                    yield PACKAGE.name, _layer(parts + [a.name])


def _violations(files) -> dict[str, list[str]]:
    out = {}
    for path in files:
        part = _part(path)
        bad = []
        for top, inner in _imports(path):
            if part.split(".")[0] in PURE and top in FORBIDDEN:
                bad.append(top)
            if inner not in (None, part, "_version") and inner not in ALLOWED.get(part, set()):
                bad.append(f"{PACKAGE.name}.{inner}")
        if bad:
            out[str(path.relative_to(PACKAGE))] = sorted(set(bad))
    return out


def test_every_part_of_the_package_is_in_the_layer_table():
    parts = {_part(p) for p in PACKAGE.rglob("*.py")}
    assert parts <= set(ALLOWED), parts - set(ALLOWED)


def test_imports_point_down_the_layer_table():
    violations = _violations(sorted(PACKAGE.rglob("*.py")))
    assert not violations, f"imports against the layer table: {violations}"


@pytest.mark.parametrize(
    "source, part, offender",
    [
        ("from mathutils import Matrix\n", "core", "mathutils"),
        ("import bpy\n", "rigging", "bpy"),
        ("from ..rigging.rig import RiggedScan\n", "core", "challencap_blender.rigging"),
        ("from ..blender.scan_import import read_fbx_mesh\n", "rigging", "challencap_blender.blender"),
        ("from challencap_blender.cli import main\n", "core", "challencap_blender.cli"),
        ("from .. import batch\n", "training", "challencap_blender.batch"),
        ("from ..training import train\n", "references", "challencap_blender.training"),
        ("from ..optimize.refine import refine_motion\n", "core/fit", "challencap_blender.core.optimize"),
        ("from ..render.overlay import fit_within\n", "core/detect", "challencap_blender.core.render"),
        ("from ...core.pipeline import capture\n", "core/util", "challencap_blender.core.pipeline"),
        ("from challencap_blender.core.io.motion import Motion\n", "core/model", "challencap_blender.core.io"),
    ],
)
def test_the_layer_check_catches_a_violation(tmp_path, monkeypatch, source, part, offender):
    fake = tmp_path / PACKAGE.name
    (fake / part).mkdir(parents=True)
    bad = fake / part / "bad.py"
    bad.write_text("import os\n" + source)
    monkeypatch.setattr(__import__(__name__), "PACKAGE", fake)
    assert _violations([bad]) == {f"{part}/bad.py": [offender]}


def test_pure_packages_import_without_blender():
    import subprocess
    import sys

    pure = [
        ".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__")
        for part in ("core", "rigging", "references", "training")
        for p in sorted((PACKAGE / part).rglob("*.py"))
    ]
    code = (
        "import sys; sys.modules['bpy'] = None; sys.modules['mathutils'] = None\n"
        f"import {', '.join(pure)}, challencap_blender.cli, challencap_blender.templates, challencap_blender.batch"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


#: mediapipe is only a test oracle (tests/core/detect/blazepose): no module of the package, nor any
#: script a user or the build runs, imports it; only the benchmarks that measure us against it do
ORACLE_ONLY = {"mediapipe"}
ORACLE_BENCHMARKS = {"blazepose_parity.py", "detection_runtime.py", "speed.py"}


def test_no_code_path_imports_mediapipe():
    scripts = Path(__file__).resolve().parent.parent / "scripts"
    oracle = {scripts / "bench" / name for name in ORACLE_BENCHMARKS}
    files = sorted(PACKAGE.rglob("*.py")) + sorted(p for p in scripts.rglob("*.py") if p not in oracle)
    offenders = [str(p) for p in files if any(top in ORACLE_ONLY for top, _ in _imports(p))]
    assert not offenders, offenders


def test_the_mediapipe_check_catches_an_import(tmp_path, monkeypatch):
    fake = tmp_path / PACKAGE.name
    (fake / "core" / "detect").mkdir(parents=True)
    bad = fake / "core" / "detect" / "bad.py"
    bad.write_text("def f():\n    import mediapipe as mp\n    return mp\n")
    monkeypatch.setattr(__import__(__name__), "PACKAGE", fake)
    assert [top for top, _ in _imports(bad)] == ["mediapipe"]
