"""Where the package's own files and its caches live."""

from __future__ import annotations

import os
from pathlib import Path

#: our trained weights and small fitted models, shipped inside the package
WEIGHTS = Path(__file__).resolve().parents[2] / "weights"


def cache_root() -> Path:
    """The folder for caches that outlive a capture (rigs, training takes, detections):
    ``$CHALLENCAP_CACHE``, else ``~/.cache/challencap``."""
    return Path(os.environ.get("CHALLENCAP_CACHE", Path.home() / ".cache" / "challencap"))


#: pinned third-party model files (the BlazePose tflite networks), put there by
#: scripts/fetch_models.py (setup.sh runs it) and carried by the extension zip
MODELS = Path(__file__).resolve().parents[2] / "models"
