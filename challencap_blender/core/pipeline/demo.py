"""The built-in demo clip (pose2sim's Demo_SinglePerson camera 1, calibrated), and a looped copy of
it for long-take tests and benchmarks."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from ..detect.video import iter_frames, probe
from ..model.camera import Camera, load_qualisys_calibration


def demo_clip() -> tuple[Path, Camera]:
    """The built-in demo: pose2sim's Demo_SinglePerson cam01 (real 1080x1920 60 fps video of a
    person doing lunges and arm swings, a bystander behind) and its calibrated camera."""
    spec = importlib.util.find_spec("Pose2Sim")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the demo needs the pose2sim data package: run scripts/setup.sh")
    root = Path(list(spec.submodule_search_locations)[0]) / "Demo_SinglePerson"
    video = root / "videos" / "cam01.mp4"
    calib = root / "calibration" / "Calib.qca.txt"
    if not video.is_file() or not calib.is_file():
        raise FileNotFoundError(f"pose2sim's demo data is incomplete under {root}")
    return video, load_qualisys_calibration(calib)["cam01"]


def looped_demo_clip(out: str | Path, frames: int, scale: float = 1.0) -> Path:
    """The demo clip played forth and back (a continuous motion, real footage) to ``frames``
    frames, written to ``out`` (.mp4): a long take for the benchmarks and the chunked tests.
    ``scale``: each frame resized by it (INTER_AREA; the demo's own camera then needs K scaled
    alike)."""
    import cv2

    from ..render.overlay import VideoWriter

    video, _ = demo_clip()
    info = probe(video)
    size = (round(info.width * scale), round(info.height * scale))
    images = [im if scale == 1.0 else cv2.resize(im, size, interpolation=cv2.INTER_AREA)
              for _, im in iter_frames(video, rgb=False)]  # fmt: skip
    order = list(range(len(images))) + list(range(len(images) - 2, 0, -1))
    writer = VideoWriter(out, info.fps, size)
    for t in range(frames):
        writer.write(images[order[t % len(order)]])
    writer.close()
    return Path(out)
