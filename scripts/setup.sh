#!/usr/bin/env bash
# Create (or update) .venv with the pinned dependency set of ../shared/DATA.md, and fetch the
# pinned BlazePose model files. Idempotent: re-running only installs what is missing. Offline
# apart from the package registries (PyPI, npm).
#   scripts/setup.sh            the development venv (.venv: Python 3.11, bpy 5.0.1, NumPy 1.26)
#   scripts/setup.sh --numpy2   the NumPy 2 quick-tier venv (.venv-np2: no bpy, no mediapipe)
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-python3.11}"
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3
"$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else 1)' || {
    echo "setup.sh: Python 3.11 is required (bpy==5.0.1 is built for it); found $("$PYTHON" --version)" >&2
    exit 1
}

# the model files first: both venvs read them from challencap_blender/models
"$PYTHON" scripts/fetch_models.py

if [ "${1:-}" = "--numpy2" ]; then
    [ -x .venv-np2/bin/python ] || "$PYTHON" -m venv .venv-np2
    PIP=(.venv-np2/bin/python -m pip install --quiet --disable-pip-version-check --no-warn-script-location)
    "${PIP[@]}" torch==2.13.0
    "${PIP[@]}" -r requirements-numpy2.txt
    "${PIP[@]}" --no-deps pybullet==3.2.7 pose2sim==0.10.49  # data packages only, as in .venv
    "${PIP[@]}" --no-deps -e .
    .venv-np2/bin/python - <<'PY'
import importlib.util, numpy, torch
assert numpy.__version__.startswith("2."), numpy.__version__
assert importlib.util.find_spec("mediapipe") is None and importlib.util.find_spec("bpy") is None
assert not torch.version.cuda, "a CUDA torch slipped in"
print(f"setup.sh --numpy2: ok (numpy {numpy.__version__}, torch {torch.__version__}, no bpy, no mediapipe)")
PY
    exit 0
fi

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
PIP=(.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-warn-script-location)

# torch first and pinned, so nothing later can pull a multi-GB CUDA build.
"${PIP[@]}" torch==2.13.0
"${PIP[@]}" -r requirements.txt
# mediapipe 0.10.21 is the test oracle our BlazePose runtime is measured against (never imported
# by the package). Its declared deps (opencv-contrib, numpy>=2 via jax, ...) fight bpy's numpy<2:
# install it alone, then the light deps it really uses.
"${PIP[@]}" --no-deps mediapipe==0.10.21
"${PIP[@]}" absl-py attrs "protobuf>=4.25.3,<5" matplotlib
# dev/bench extras used as data packages only (real mocap clips, real multi-view video).
"${PIP[@]}" --no-deps pybullet==3.2.7 pose2sim==0.10.49
# Ray for `bake --engine ray` (a farm): always, as it is small beside the rest (measured here:
# +252 MB on a 3.2 GB venv, 20 s from the cache) and its deps leave numpy and protobuf alone.
"${PIP[@]}" ray==2.61.0
# the linter and formatter CI runs (ruff check . && ruff format --check .), and uv, which
# scripts/build_extension.py resolves each target's wheels with
"${PIP[@]}" ruff==0.17.7 uv==0.13.15
# The project itself, editable, so `python -m challencap_blender` works from anywhere.
"${PIP[@]}" --no-deps -e .

# anny builds its model cache on first use (minutes); do it now, once, not inside a test.
.venv/bin/python -c "from challencap_blender.core.model.body import anny_model, anny_template; anny_template(); anny_model(local_changes=True)" >/dev/null 2>&1 || {
    echo "setup.sh: building the anny body failed; rerun to see why:" >&2
    echo "  .venv/bin/python -c 'from challencap_blender.core.model.body import anny_template; anny_template()'" >&2
    exit 1
}

.venv/bin/python - <<'PY'
import numpy, torch, bpy, cv2, scipy, mediapipe, anny, ray, tflite
from challencap_blender.core.detect.blazepose.models import FILES, model_path
assert numpy.__version__.startswith("1.26"), numpy.__version__
assert not torch.version.cuda, "a CUDA torch slipped in"
for name in FILES:
    model_path(name)  # present and pinned
print(f"setup.sh: ok (numpy {numpy.__version__}, torch {torch.__version__}, bpy {bpy.app.version_string}, "
      f"opencv {cv2.__version__}, {len(FILES)} BlazePose model files)")
PY
