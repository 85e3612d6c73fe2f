"""truth.npz: a synthetic take's ground truth (``synth``), its writer beside its reader.

Keys: the joints in the camera frame ``joints3d_cam`` (T, 15, 3) m and their ``joint_names``, the
motion ``quats`` (T, 15, 4) wxyz and ``root_t`` (T, 3) m, ``K`` (3, 3), ``fps``, the body's
``phenotype`` and ``rest_joints``, the camera (``camera_R``, ``camera_t``, ``image_size``), the
source frames, the look, and the person's masks (``masks`` (T, h, w) bool at ``mask_scale``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..model.skeleton import JOINT_NAMES
from ..util.files import atomic_write

#: what every truth.npz holds (the scoring needs them)
TRUTH_KEYS = ("joints3d_cam", "joint_names", "quats", "root_t", "K", "fps", "phenotype", "rest_joints")


def save_truth(path: str | Path, truth: dict[str, np.ndarray], masks: np.ndarray, mask_scale: float) -> Path:
    """One compressed .npz, written atomically: ``truth``'s arrays and the masks (T, h, w) bool."""
    path = Path(path)
    with atomic_write(path) as tmp:
        np.savez_compressed(tmp, masks=np.asarray(masks), mask_scale=np.float64(mask_scale), **truth)
    return path


def load_truth(path: str | Path) -> dict[str, np.ndarray]:
    """truth.npz as a dict, checked against its contract (FileNotFoundError, or ValueError naming
    what is missing)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (synth writes DIR/truth.npz)")
    with np.load(path, allow_pickle=False) as data:
        truth = {k: data[k] for k in data.files}
    missing = [k for k in TRUTH_KEYS if k not in truth]
    if missing:
        raise ValueError(f"{path}: not a synth truth file (missing {', '.join(missing)})")
    if list(truth["joint_names"]) != list(JOINT_NAMES):
        raise ValueError(f"{path}: joint_names differ from the capture skeleton's")
    return truth
