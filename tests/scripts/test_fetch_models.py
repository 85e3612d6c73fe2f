"""scripts/fetch_models.py: the pinned model files are there, and a wrong one is caught."""

import shutil
import subprocess
import sys

from support.paths import ROOT

SCRIPT = ROOT / "scripts" / "fetch_models.py"


def test_every_pinned_model_file_is_present_and_pinned():
    done = subprocess.run([sys.executable, str(SCRIPT), "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_a_changed_model_file_fails_the_check(tmp_path):
    root = tmp_path / "repo"
    (root / "scripts").mkdir(parents=True)
    shutil.copy(SCRIPT, root / "scripts")
    package = ROOT / "challencap_blender"
    for part in ("__init__.py", "_version.py", "core/__init__.py", "core/util/__init__.py", "core/util/paths.py",
                 "core/detect/__init__.py"):  # fmt: skip
        (root / "challencap_blender" / part).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(package / part, root / "challencap_blender" / part)
    shutil.copytree(
        package / "core" / "detect" / "blazepose", root / "challencap_blender" / "core" / "detect" / "blazepose"
    )
    models = root / "challencap_blender" / "models"
    shutil.copytree(ROOT / "challencap_blender" / "models", models)
    (models / "pose_landmark_lite.tflite").write_bytes(b"TFL3 not the pinned file")
    done = subprocess.run([sys.executable, str(root / "scripts" / "fetch_models.py"), "--check"],
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode == 1 and "pose_landmark_lite.tflite" in done.stderr
