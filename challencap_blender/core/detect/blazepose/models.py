"""The pinned BlazePose model files (Apache-2.0, Google): where each comes from, its SHA-256,
and the loaded networks, one copy per process and device. ``scripts/fetch_models.py`` fetches
them into ``challencap_blender/models``; nothing here touches the network."""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path

from ...util.paths import MODELS

MEDIAPIPE_WHEEL = "mediapipe==0.10.21"
NPM_POSE = "@mediapipe/pose@0.5.1675469404"


@dataclass(frozen=True)
class ModelFile:
    """A model file: its name in MODELS, SHA-256, and where scripts/fetch_models.py finds it
    (``source``: 'wheel' or 'npm'; ``member``: its path inside that archive)."""

    name: str
    sha256: str
    source: str
    member: str


FILES = {
    f.name: f
    for f in (
        ModelFile("pose_detection.tflite", "9ba9dd3d42efaaba86b4ff0122b06f29c4122e756b329d89dca1e297fd8f866c",
                  "wheel", "mediapipe/modules/pose_detection/pose_detection.tflite"),
        ModelFile("pose_landmark_lite.tflite", "f17bfbecadb61c3be1baa8b8d851cc6619c870a87167b32848ad20db306b9d61",
                  "npm", "package/pose_landmark_lite.tflite"),
        ModelFile("pose_landmark_full.tflite", "e9a5c5cb17f736fafd4c2ec1da3b3d331d6edbe8a0d32395855aeb2cdfd64b9f",
                  "wheel", "mediapipe/modules/pose_landmark/pose_landmark_full.tflite"),
        ModelFile("pose_landmark_heavy.tflite", "59e42d71bcd44cbdbabc419f0ff76686595fd265419566bd4009ef703ea8e1fe",
                  "npm", "package/pose_landmark_heavy.tflite"),
        ModelFile("palm_detection_full.tflite", "1b14e9422c6ad006cde6581a46c8b90dd573c07ab7f3934b5589e7cea3f89a54",
                  "wheel", "mediapipe/modules/palm_detection/palm_detection_full.tflite"),
        ModelFile("hand_landmark_full.tflite", "11c272b891e1a99ab034208e23937a8008388cf11ed2a9d776ed3d01d0ba00e3",
                  "wheel", "mediapipe/modules/hand_landmark/hand_landmark_full.tflite"),
    )
}  # fmt: skip
POSE_MODELS = ("lite", "full", "heavy")
#: the landmark model capture uses unless told otherwise (chosen on training takes: docs/benchmarks.md)
DEFAULT_POSE_MODEL = "full"


class ModelMissingError(FileNotFoundError):
    """A pinned model file is absent or is not the pinned file."""


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@functools.cache
def model_path(name: str, folder: Path = MODELS) -> Path:
    """The verified path of a pinned model file; ModelMissingError (saying how to get it) when
    it is missing or its SHA-256 differs."""
    spec = FILES[name]
    path = Path(folder) / name
    fix = "run scripts/setup.sh (or python scripts/fetch_models.py) to fetch the pinned models"
    if not path.is_file():
        raise ModelMissingError(f"BlazePose model {name} not found in {folder}: {fix}")
    if sha256(path) != spec.sha256:
        raise ModelMissingError(f"{path} is not the pinned file (SHA-256 differs): {fix}")
    return path


def run_network(network, batch: list, device: str) -> list:
    """The network on a batch of (H, W, C) float32 inputs -> its outputs as float32 numpy
    arrays (N, ...), on this process's thread budget (core/util/threads.py; torch's own count
    restored afterwards): its float sums, so its outputs, depend on that count."""
    import numpy as np
    import torch

    from ...util.threads import thread_budget  # here: scripts/fetch_models.py imports this module bare

    threads = thread_budget()
    before = torch.get_num_threads()
    if before != threads:
        torch.set_num_threads(threads)
    try:
        x = torch.from_numpy(np.stack(batch)).to(device)
        return [o.float().cpu().numpy() for o in network(x)]
    finally:
        if before != threads:
            torch.set_num_threads(before)


def default_device() -> str:
    """'cuda' where torch sees a GPU, else 'cpu'."""
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


@functools.cache
def network(name: str, device: str):
    """The tflite file ``name`` as a torch module on ``device`` (loaded once per process)."""
    from .network import TfliteNetwork

    return TfliteNetwork.from_file(model_path(name)).to(device)


def pose_networks(model: str = DEFAULT_POSE_MODEL, device: str | None = None):
    """(detector, landmark network, device) for a pose model 'lite' | 'full' | 'heavy'."""
    if model not in POSE_MODELS:
        raise ValueError(f"pose model {model!r}: choose one of {', '.join(POSE_MODELS)}")
    device = device or default_device()
    return network("pose_detection.tflite", device), network(f"pose_landmark_{model}.tflite", device), device


def hand_networks(device: str | None = None):
    """(palm detector, hand landmark network, device): the Full hand models."""
    device = device or default_device()
    return network("palm_detection_full.tflite", device), network("hand_landmark_full.tflite", device), device
