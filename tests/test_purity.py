"""The pure packages never import Blender: they must run (and be tested) without bpy."""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "challencap_blender"
PURE = ["core", "rigging", "references", "training"]
FORBIDDEN = {"bpy", "mathutils", "bmesh", "gpu", "bl_math"}


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0]


def test_pure_packages_do_not_import_blender():
    folders = [PACKAGE / name for name in PURE if (PACKAGE / name).is_dir()]
    assert PACKAGE / "core" in folders
    offenders = {str(p.relative_to(PACKAGE)): sorted(set(_imports(p)) & FORBIDDEN)
                 for folder in folders for p in folder.rglob("*.py") if set(_imports(p)) & FORBIDDEN}
    assert not offenders, f"Blender imports in pure code: {offenders}"


def test_the_purity_check_catches_an_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import os\nfrom mathutils import Matrix\n")
    assert set(_imports(bad)) & FORBIDDEN == {"mathutils"}


def test_core_imports_without_blender():
    import subprocess
    import sys

    code = ("import sys; sys.modules['bpy'] = None; sys.modules['mathutils'] = None\n"
            "import challencap_blender.core.pipeline, challencap_blender.core.fit, challencap_blender.cli")
    subprocess.run([sys.executable, "-c", code], check=True)
