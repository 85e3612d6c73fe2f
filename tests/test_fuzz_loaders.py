"""Every loader, fed random bytes and truncations of a real file, says what is wrong with a
ValueError (or FileNotFoundError/OSError) and never hangs or fails otherwise (issue 17)."""

import json
import signal
import zlib
from contextlib import contextmanager

import numpy as np
import pytest

from challencap_blender.core.detect.openpose import load_openpose, save_openpose
from challencap_blender.core.io.motion import Motion
from challencap_blender.references.bvh import load_bvh
from challencap_blender.references.deepmimic import load_clip
from challencap_blender.rigging.bone_map import load_bone_map, preset
from challencap_blender.rigging.scan import load_scan

EXPECTED = (ValueError, FileNotFoundError, OSError)


@contextmanager
def hang_guard(seconds: int = 30):
    """Fail the test instead of hanging CI if a loader never returns."""

    def fail(*_):
        raise TimeoutError(f"a loader ran past {seconds} s")

    old = signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _valid_files(tmp_path) -> dict[str, tuple]:
    """name -> (a valid file's bytes, suffix, loader(path))."""
    from challencap_blender.batch import load_jobs
    from challencap_blender.core.io.detections import RefineInputs
    from challencap_blender.core.model.body import Template
    from challencap_blender.templates import resolve_template

    T = 4
    motion = Motion(quats=np.tile([1.0, 0, 0, 0], (T, 15, 1)), root_t=np.zeros((T, 3)), conf=np.ones((T, 15)),
                    fps=30.0, rest_joints=np.random.default_rng(0).normal(size=(15, 3)))  # fmt: skip
    motion.save(tmp_path / "m.npz")
    preset("mixamo").save(tmp_path / "map.json")
    bvh = (
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation "
        "Yrotation\n JOINT Chest\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n"
        "   OFFSET 0 10 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333\n0 0 0 0 0 0 0 0 0\n1 0 0 0 0 0 0 0 0\n"
    )
    (tmp_path / "a.bvh").write_text(bvh)
    (tmp_path / "jobs.toml").write_text('out = "o"\n[[take]]\nvideo = "v.mp4"\nname = "a"\n')
    (tmp_path / "v.mp4").write_bytes(b"")
    (tmp_path / "mesh.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    (tmp_path / "clip.txt").write_text(json.dumps({"Loop": "wrap", "Frames": [[0.03] + [0.0] * 43] * 3}))
    tpl = Template(np.eye(3), np.array([[0, 1, 2]]), np.zeros((15, 3)) + np.arange(15)[:, None] * 0.1,
                   np.full((3, 15), 1 / 15))  # fmt: skip
    tpl.save(tmp_path / "tpl.npz")

    def openpose(path):
        folder = path.parent / (path.stem + "_op")
        folder.mkdir(exist_ok=True)
        (folder / "frame_000000000000_keypoints.json").write_bytes(path.read_bytes())
        return load_openpose(folder)

    save_openpose(tmp_path / "op", [[(np.ones((15, 2)), np.ones(15))]])
    loaders = {
        "motion.npz": ((tmp_path / "m.npz").read_bytes(), ".npz", Motion.load),
        "bone map": ((tmp_path / "map.json").read_bytes(), ".json", load_bone_map),
        "bvh": ((tmp_path / "a.bvh").read_bytes(), ".bvh", load_bvh),
        "jobs.toml": ((tmp_path / "jobs.toml").read_bytes(), ".toml", load_jobs),
        "obj scan": ((tmp_path / "mesh.obj").read_bytes(), ".obj", lambda p: load_scan(p, units="m", up="y")),
        "deepmimic clip": ((tmp_path / "clip.txt").read_bytes(), ".txt", load_clip),
        "template npz": ((tmp_path / "tpl.npz").read_bytes(), ".npz", lambda p: resolve_template(str(p))),
        "openpose json": (next((tmp_path / "op").glob("*.json")).read_bytes(), ".json", openpose),
        "detections.npz": (b"", ".npz", RefineInputs.load),
    }
    return loaders


@pytest.mark.parametrize(
    "name",
    [
        "motion.npz",
        "bone map",
        "bvh",
        "jobs.toml",
        "obj scan",
        "deepmimic clip",
        "template npz",
        "openpose json",
        "detections.npz",
    ],  # fmt: skip
)
def test_random_bytes_and_truncations_are_clear_errors(tmp_path, name):
    valid, suffix, load = _valid_files(tmp_path)[name]
    rng = np.random.default_rng(zlib.crc32(name.encode()))  # stable across runs
    cases = [rng.bytes(n) for n in (0, 1, 7, 64, 1000, 20000)]
    cases += [valid[: int(len(valid) * f)] for f in (0.1, 0.3, 0.5, 0.8, 0.95)] if valid else []
    flipped = bytearray(valid)
    for i in rng.integers(0, max(len(flipped), 1), 8) if flipped else []:
        flipped[i] ^= 0xFF
    cases.append(bytes(flipped))
    for k, data in enumerate(cases):
        path = tmp_path / f"case{k}{suffix}"
        path.write_bytes(data)
        with hang_guard():
            try:
                load(path)
            except EXPECTED:
                continue
            except Exception as exc:  # anything else is a bug: it would reach the user as a traceback
                pytest.fail(f"{name}, case {k} ({len(data)} bytes): {type(exc).__name__}: {exc}")
