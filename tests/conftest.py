import importlib.util

import numpy as np
import pytest


@pytest.fixture(scope="session")
def template():
    """The default anny body, built once per test session (anny's first build takes minutes)."""
    from challencap_blender.core.model.body import anny_template

    return anny_template()


@pytest.fixture(scope="session")
def skeleton(template):
    return template.skeleton


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """One whole capture of the demo clip's frames 40:50 run as a user runs it, a command in its
    own process with progress bars (every stage, every output file): the completed process,
    whose ``stdout`` and ``stderr`` are what the terminal showed, and ``out``, its folder."""
    import subprocess
    import sys

    from support.paths import ROOT

    out = tmp_path_factory.mktemp("demo")
    blender = [] if importlib.util.find_spec("bpy") else ["--no-blender"]  # the NumPy 2 tier has no bpy
    command = [sys.executable, "-m", "challencap_blender", "capture", "--demo", "--out", str(out), "--frames", "40:50"]
    run = subprocess.run([*command, *blender], capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    run.out = out
    return run


@pytest.fixture(scope="session")
def demo_capture(demo_run):
    """The folder of the demo capture (demo_run), shared by the end-to-end tests that only read
    what it wrote."""
    return demo_run.out


@pytest.fixture(scope="session")
def bad_videos(tmp_path_factory):
    """A folder of broken videos: zero.mp4 (empty), text.mp4, truncated.mp4 (the demo cut at
    20 kB), nobody.mp4 (10 grey frames)."""
    import cv2

    from challencap_blender.core.pipeline.demo import demo_clip

    folder = tmp_path_factory.mktemp("bad")
    (folder / "zero.mp4").write_bytes(b"")
    (folder / "text.mp4").write_text("this is not a video\n")
    demo, _ = demo_clip()
    (folder / "truncated.mp4").write_bytes(demo.read_bytes()[:20000])
    writer = cv2.VideoWriter(str(folder / "nobody.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (320, 240))
    for _ in range(10):
        writer.write(np.full((240, 320, 3), 120, np.uint8))
    writer.release()
    return folder
