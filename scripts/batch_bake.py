"""Batch capture inside Blender:  blender -b -P scripts/batch_bake.py -- --jobs jobs.toml [--limit N] [--force]

The same as `python -m challencap_blender bake` (challencap_blender/batch.py), run by an
installed Blender's Python (which needs the pinned set). Takes run one after another here
(Blender's Python rarely has room for a process pool); the exit code is 1 if a take failed."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from challencap_blender.batch import main  # noqa: E402

argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
code = main(argv)
if code:
    sys.exit(code)
