"""Pin and re-solve: pins.json, capture --refine-only DIR --pins PINS.json, pins kept for later refines."""

import json
import shutil

import numpy as np
import pytest

from challencap_blender.cli import main
from challencap_blender.core.io.motion import Motion
from challencap_blender.core.io.pins import PINS_FILE, load_pins, pin_arrays, save_pins


def test_pins_round_trip_and_bad_files_say_what_is_wrong(tmp_path, rng):
    q = rng.normal(size=(15, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    path = save_pins(tmp_path / "pins.json", {12: (q, np.array([0.1, 0.2, 3.0]))})
    pins = load_pins(path)
    np.testing.assert_allclose(pins[12][0], q, atol=1e-7)
    quats, root_t = pin_arrays(pins, np.arange(10, 20))
    assert np.isfinite(quats[2]).all() and np.isnan(np.delete(quats, 2, 0)).all() and root_t[2, 2] == 3.0
    with pytest.raises(ValueError, match="frames 12 the capture does not have"):
        pin_arrays(pins, np.arange(0, 5))
    for text, match in (("[]", "not a pins file"), ("{", "not a pins file"),
                        (json.dumps({"format": "challencap-pins/1", "frames": {"3": {"quats": [[1, 0, 0, 0]]}}}),
                         "needs a frame number|quats \\(15, 4\\)")):  # fmt: skip
        (tmp_path / "bad.json").write_text(text)
        with pytest.raises(ValueError, match=match):
            load_pins(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError):
        load_pins(tmp_path / "missing.json")


@pytest.mark.slow
def test_refine_only_holds_the_pins_and_keeps_them_for_the_next_refine(demo_capture, tmp_path, capsys):
    folder = tmp_path / "cap"
    shutil.copytree(demo_capture, folder)
    before = Motion.load(folder / "motion.npz")
    frame = int(before.frame_indices[4])
    quats = before.quats[4].copy()
    quats[0] = [np.cos(0.25), 0.0, np.sin(0.25), 0.0]  # the body turned 29 degrees about the camera's y
    root_t = before.root_t[4] + [0.05, 0.0, 0.0]
    save_pins(tmp_path / "pins.json", {frame: (quats, root_t)})
    argv = ["capture", "--refine-only", str(folder), "--no-blender", "--quiet"]
    assert main([*argv, "--pins", str(tmp_path / "pins.json")]) == 0
    after = Motion.load(folder / "motion.npz")
    pinned = after.skeleton.joints_from_quats(quats[None], root_t[None])[0]
    assert np.linalg.norm(after.joints3d()[4] - pinned, axis=1).mean() < 0.02
    assert np.linalg.norm(before.joints3d()[4] - pinned, axis=1).mean() > 0.05  # the pin moved it
    assert list(after.extras["pinned_frames"]) == [frame] and (folder / PINS_FILE).is_file()
    assert main(argv) == 0  # the next Refine Again holds the same pin
    again = Motion.load(folder / "motion.npz")
    assert np.linalg.norm(again.joints3d()[4] - pinned, axis=1).mean() < 0.02
    capsys.readouterr()
    assert main(["capture", "--demo", "--out", str(tmp_path / "x"), "--pins", str(tmp_path / "pins.json")]) == 2
    assert "--pins goes with --refine-only" in capsys.readouterr().err
