"""Per-stage checkpoints of a capture, so a crash or a cancel loses only the stage it was in
(``capture --resume``).

A capture writes each finished stage into ``OUT/.challencap-resume/``: every chunk of the
detection pass, the initial fit, HybridNet, the body fit's inputs to the optimization, and the
optimization. Each file is one compressed .npz written atomically, with a ``key``: a digest of
everything its result depends on (the video's path, size and modification time, the frames,
the resolved options, the package version and the HybridNet weights' hash, and for the solving
stages the detections themselves). ``load`` returns a stage only where its key matches, so a
resumed run never mixes results of different inputs or options; a stage whose key differs is
simply computed again. The folder is removed once the capture's outputs are all written.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ..util.files import atomic_write

#: the folder, inside a capture's output folder, holding its checkpoints
CHECKPOINT_FOLDER = ".challencap-resume"
_FORMAT = "challencap-checkpoint/1"


class Checkpoints:
    """The checkpoints in ``folder`` (normally OUT/CHECKPOINT_FOLDER). ``resume``: whether
    ``load`` may return earlier results (False: every stage is computed and saved afresh)."""

    def __init__(self, folder: str | Path, resume: bool = False):
        self.folder = Path(folder)
        self.resume = resume
        self.loaded: list[str] = []  # the stages taken from disk this run, in order

    @classmethod
    def in_output(cls, out_dir: str | Path, resume: bool = False) -> Checkpoints:
        return cls(Path(out_dir) / CHECKPOINT_FOLDER, resume)

    def path(self, stage: str) -> Path:
        return self.folder / f"{stage}.npz"

    def stages(self) -> list[str]:
        """The stages saved in the folder (any key), by name."""
        if not self.folder.is_dir():
            return []
        return sorted(p.stem for p in self.folder.glob("*.npz") if ".part" not in p.name)

    def save(self, stage: str, key: str, arrays: dict[str, Any], meta: dict | None = None) -> None:
        """Save one stage's arrays (None values are left out) under ``key``; JSON ``meta`` beside."""
        record = {"format": _FORMAT, "stage": stage, "key": key, "meta": meta or {}}
        data = {k: np.asarray(v) for k, v in arrays.items() if v is not None}
        with atomic_write(self.path(stage)) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, __checkpoint__=np.array(json.dumps(record)), **data)

    def load(self, stage: str, key: str) -> tuple[dict[str, np.ndarray], dict] | None:
        """(arrays, meta) of a saved stage whose key is ``key``; None when not resuming, or the
        stage is missing, unreadable (a damaged file is computed again) or of other inputs."""
        if not self.resume:
            return None
        import zipfile
        import zlib

        path = self.path(stage)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as d:
                record = json.loads(str(d["__checkpoint__"]))
                if record.get("format") != _FORMAT or record.get("key") != key:
                    return None
                arrays = {k: d[k] for k in d.files if k != "__checkpoint__"}
        except (OSError, KeyError, EOFError, ValueError, zipfile.BadZipFile, zlib.error):
            return None
        self.loaded.append(stage)
        return arrays, record.get("meta", {})

    def discard(self, prefix: str) -> None:
        """Remove the saved stages whose names start with ``prefix`` (superseded by a whole one)."""
        for stage in self.stages():
            if stage.startswith(prefix):
                self.path(stage).unlink(missing_ok=True)

    def clear(self) -> None:
        """Remove the folder and everything in it (the capture is complete, or was a bad input)."""
        shutil.rmtree(self.folder, ignore_errors=True)
