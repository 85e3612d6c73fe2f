"""Run the test suite inside an installed Blender (its Python needs the pinned set + pytest):

    blender -b --factory-startup --python-exit-code 1 -P tests/run_in_blender.py -- [pytest args]

The same tests the README's command runs under pip's bpy; here `import bpy` is the real
Blender's. The exit code is pytest's: the script leaves Blender with it as soon as pytest ends."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.chdir(ROOT)
# the repo's .venv (scripts/setup.sh) where it is built for this Blender's Python: its pinned
# set ahead of the system's packages (a distribution's Blender sees /usr/lib/python3's numpy);
# Blender's own bpy is built in, so the venv's pip bpy is never imported here
_site = ROOT / ".venv" / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
if _site.is_dir():
    sys.path.insert(1, str(_site))

import pytest  # noqa: E402

args = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
code = pytest.main(args or ["-q", "tests"])
# leave now, with pytest's code: Blender 3.4's own teardown (addon_utils.disable_all at quit)
# can crash after tests that enabled and reset add-ons, which would hide the result
sys.stdout.flush()
sys.stderr.flush()
os._exit(int(code))
