"""pins.json: the poses an animator pinned on a capture, for Refine Again's E_pin.

    {"format": "challencap-pins/1",
     "frames": {"<video frame>": {"quats": [[w, x, y, z] x 15], "root_t": [x, y, z]}, ...}}

Each pin is the capture skeleton's pose on one video frame, in the capture camera's frame
(OpenCV axes, metres): the root's rotation body -> camera and every joint's local rotation, as
motion.npz keeps them. A capture folder refined with pins keeps them as DIR/pins.json, so a
later Refine Again holds them too."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..model.skeleton import NUM_JOINTS
from ..util.files import atomic_write_text

PINS_FORMAT = "challencap-pins/1"
#: the pins a capture folder keeps
PINS_FILE = "pins.json"


def save_pins(path: str | Path, pins: dict[int, tuple[np.ndarray, np.ndarray]]) -> Path:
    """Write {video frame: (quats (15, 4) wxyz, root_t (3,) m)} as pins.json (atomically)."""
    frames = {
        str(int(f)): {"quats": np.asarray(q, float).round(8).tolist(), "root_t": np.asarray(t, float).round(6).tolist()}
        for f, (q, t) in sorted(pins.items())
    }
    return atomic_write_text(path, json.dumps({"format": PINS_FORMAT, "frames": frames}, indent=1) + "\n")


def load_pins(path: str | Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """pins.json as {video frame: (quats (15, 4), root_t (3,))}; FileNotFoundError, or ValueError
    naming what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such pins file")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a pins file ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != PINS_FORMAT or not isinstance(data.get("frames"), dict):
        raise ValueError(f"{path}: not a pins file (format {PINS_FORMAT} with 'frames')")
    pins = {}
    for key, pose in data["frames"].items():
        try:
            frame, quats, root_t = int(key), np.asarray(pose["quats"], float), np.asarray(pose["root_t"], float)
        except (ValueError, TypeError, KeyError):
            raise ValueError(f"{path}: pin {key!r} needs a frame number, 'quats' and 'root_t'") from None
        if (
            quats.shape != (NUM_JOINTS, 4)
            or root_t.shape != (3,)
            or not (np.isfinite(quats).all() and np.isfinite(root_t).all())
        ):
            raise ValueError(f"{path}: pin on frame {key} needs quats (15, 4) and root_t (3,), finite")
        norms = np.linalg.norm(quats, axis=1)
        if (norms < 1e-6).any():
            raise ValueError(f"{path}: pin on frame {key} has a zero quaternion")
        pins[frame] = (quats / norms[:, None], root_t)
    return pins


def pin_arrays(pins: dict[int, tuple[np.ndarray, np.ndarray]], frame_indices: np.ndarray):
    """The pins on a capture's rows: (quats (T, 15, 4), root_t (T, 3)), NaN on the rows not
    pinned; ValueError for a pin on a frame the capture does not have."""
    frame_indices = np.asarray(frame_indices)
    row = {int(f): i for i, f in enumerate(frame_indices)}
    missing = sorted(f for f in pins if f not in row)
    if missing:
        raise ValueError(
            f"pins on frames {', '.join(map(str, missing[:5]))} the capture does not have "
            f"(it has video frames {int(frame_indices[0])}-{int(frame_indices[-1])})"
        )
    quats = np.full((len(frame_indices), NUM_JOINTS, 4), np.nan)
    root_t = np.full((len(frame_indices), 3), np.nan)
    for f, (q, t) in pins.items():
        quats[row[f]], root_t[row[f]] = q, t
    return quats, root_t
