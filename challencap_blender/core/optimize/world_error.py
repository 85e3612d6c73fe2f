"""How wrong BlazePose's world landmarks are, bone by bone: the error model that weighs E_W
(issue 14, lever 1c).

Measured on rendered training takes where the truth is known (``scripts/models/world_landmarks_error.py
--write``): for each of the 14 capture bones and each confidence bin (the lower calibrated
confidence of the bone's two keypoints, bins at the training quartiles), the mean squared chord
between the landmarks' unit bone direction and the true one, a bone and its mirror twin pooled.
A bone's weight is the inverse of that error relative to the error over every bone and bin: 1
for an average bone. On the shipped model's takes the confident forearms and shanks are the
most reliable (weights 2-3) and the unconfident bones of any kind the least (about 0.6).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model.skeleton import LEFT_RIGHT_SWAP
from ..util.paths import WEIGHTS

WORLD_ERROR_MODEL = WEIGHTS / "world_error.json"
FORMAT = "challencap-world-error/1"


@dataclass(frozen=True)
class WorldErrorModel:
    """edges (K + 1,) confidence bin edges; chord2 (14, K) mean squared chord per bone and bin;
    overall: the mean squared chord over every bone and frame."""

    edges: np.ndarray
    chord2: np.ndarray
    overall: float
    meta: dict

    def weights(self, confidence: np.ndarray) -> np.ndarray:
        """Inverse-error weights (T, 14) for the bones' lower end confidences (T, 14)."""
        k = np.clip(
            np.searchsorted(self.edges[1:-1], np.nan_to_num(confidence), side="right"), 0, self.chord2.shape[1] - 1
        )
        return self.overall / self.chord2[np.arange(self.chord2.shape[0]), k]

    def to_json(self) -> dict:
        return {
            "format": FORMAT,
            "edges": self.edges.tolist(),
            "chord2": self.chord2.tolist(),
            "overall": self.overall,
            "meta": self.meta,
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path = WORLD_ERROR_MODEL) -> WorldErrorModel:
        d = json.loads(Path(path).read_text())
        if d.get("format") != FORMAT:
            raise ValueError(f"{path}: not a world-landmark error model ({FORMAT})")
        return cls(np.array(d["edges"], float), np.array(d["chord2"], float), float(d["overall"]), d.get("meta", {}))


def fit_world_error_model(chords: np.ndarray, confidence: np.ndarray, bins: int = 4, meta: dict | None = None):
    """The model from measured chords (N, 14) (NaN where the frame had no landmarks) and the bones'
    lower end confidences (N, 14): bins at the confidence quartiles (``bins``)."""
    ok = np.isfinite(chords)
    edges = np.quantile(confidence[ok], np.linspace(0, 1, bins + 1))
    edges[0], edges[-1] = 0.0, 1.0
    k = np.clip(np.searchsorted(edges[1:-1], confidence, side="right"), 0, bins - 1)
    chord2 = np.zeros((chords.shape[1], bins))
    sq = np.where(ok, chords, 0.0) ** 2
    mirror = LEFT_RIGHT_SWAP[1:] - 1  # bone b ends at joint b + 1; its mirror twin's index
    for b in range(bins):
        inside = ok & (k == b)
        total, count = (sq * inside).sum(0), inside.sum(0)
        # a bone and its mirror twin share their error: the detector has no side
        chord2[:, b] = (total + total[mirror]) / np.maximum(count + count[mirror], 1)
    overall = float(sq[ok].mean())
    return WorldErrorModel(edges, np.maximum(chord2, 1e-6), overall, meta or {})


_SHIPPED: WorldErrorModel | None = None


def shipped_world_error_model() -> WorldErrorModel:
    """The model in weights/world_error.json (loaded once)."""
    global _SHIPPED
    if _SHIPPED is None:
        _SHIPPED = WorldErrorModel.load()
    return _SHIPPED
