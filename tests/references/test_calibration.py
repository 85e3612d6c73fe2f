"""Reading a session's calibration in the formats calibration tools write (pose2sim / anipose /
Caliscope TOML, Qualisys, EasyMocap's OpenCV YAML), round trips, and clear errors."""

import numpy as np
import pytest

from challencap_blender.core.pipeline.demo import demo_clip
from challencap_blender.references.calibration import load_calibration, save_calibration


@pytest.fixture(scope="module")
def qualisys():
    video, _ = demo_clip()
    return video.parent.parent / "calibration" / "Calib.qca.txt"


def _same(a, b, atol=1e-6):
    assert set(a) == set(b)
    for name in a:
        x, y = a[name], b[name]
        np.testing.assert_allclose(x.K, y.K, atol=atol)
        np.testing.assert_allclose(x.R, y.R, atol=atol)
        np.testing.assert_allclose(x.t, y.t, atol=atol)
        np.testing.assert_allclose(x.dist[:4], y.dist[:4], atol=atol)
        assert (x.width, x.height) == (y.width, y.height)


def test_the_real_qualisys_calibration_round_trips_through_pose2sims_toml(qualisys, tmp_path):
    cams = load_calibration(qualisys)
    assert len(cams) == 4
    again = load_calibration(save_calibration(cams, tmp_path / "Calib_board.toml", error_px=0.42))
    _same(cams, again)
    assert "error = 0.42" in (tmp_path / "Calib_board.toml").read_text()


def test_caliscope_style_toml_with_matrix_rotations_and_column_translations(qualisys, tmp_path):
    cams = load_calibration(qualisys)
    lines = ["[charuco]", "columns = 4", ""]
    for i, cam in enumerate(cams.values()):
        rot = ", ".join("[" + ", ".join(f"{v:.12g}" for v in r) + "]" for r in cam.R)
        tr = ", ".join(f"[{v:.12g}]" for v in cam.t)
        K = ", ".join("[" + ", ".join(f"{v:.12g}" for v in r) + "]" for r in cam.K)
        lines += [f"[cam_{i}]", f"port = {i}", f"size = [{cam.width}, {cam.height}]", f"matrix = [{K}]",
                  f"distortions = [{', '.join(f'{v:.12g}' for v in cam.dist)}]", f"rotation = [{rot}]",
                  f"translation = [{tr}]", ""]  # fmt: skip
    (tmp_path / "config.toml").write_text("\n".join(lines))
    read = load_calibration(tmp_path / "config.toml")
    _same({f"cam_{i}": c for i, c in enumerate(cams.values())}, read)


def test_easymocap_intri_and_extri_yaml(qualisys, tmp_path):
    import cv2

    cams = load_calibration(qualisys)
    intri = cv2.FileStorage(str(tmp_path / "intri.yml"), cv2.FILE_STORAGE_WRITE)
    extri = cv2.FileStorage(str(tmp_path / "extri.yml"), cv2.FILE_STORAGE_WRITE)
    intri.write("names", list(cams))
    for name, cam in cams.items():
        intri.write(f"K_{name}", cam.K)
        intri.write(f"dist_{name}", cam.dist[None])
        extri.write(f"R_{name}", cv2.Rodrigues(cam.R)[0])
        extri.write(f"T_{name}", cam.t[:, None])
    intri.release()
    extri.release()
    read = load_calibration(tmp_path / "intri.yml")
    for name, cam in cams.items():
        np.testing.assert_allclose(read[name].K, cam.K, atol=1e-9)
        np.testing.assert_allclose(read[name].R, cam.R, atol=1e-9)
        np.testing.assert_allclose(read[name].t, cam.t, atol=1e-9)


def test_bad_calibration_files_say_what_is_wrong(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_calibration(tmp_path / "none.toml")
    (tmp_path / "a.toml").write_text("[metadata]\nerror = 0\n")
    with pytest.raises(ValueError, match="no camera tables"):
        load_calibration(tmp_path / "a.toml")
    (tmp_path / "b.toml").write_text("[cam")
    with pytest.raises(ValueError, match="not a readable TOML"):
        load_calibration(tmp_path / "b.toml")
    (tmp_path / "c.json").write_text("{}")
    with pytest.raises(ValueError, match="not a calibration format"):
        load_calibration(tmp_path / "c.json")
    (tmp_path / "d.toml").write_text("[cam_1]\nmatrix = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nsize = [10, 10]\n")
    with pytest.raises(ValueError, match="not a readable calibration"):
        load_calibration(tmp_path / "d.toml")


def test_the_median_frame_error_forgives_a_few_disagreeing_frames():
    """A right calibration with a few frames of wrong detections (a flip's swapped labels): the
    RMS grows with them, the median frame's error stays near the rest's."""
    from challencap_blender.core.model.camera import Camera
    from challencap_blender.references.calibration import reprojection_error

    rng = np.random.default_rng(2)
    cams = [Camera(K=np.array([[1000.0, 0, 500], [0, 1000.0, 500], [0, 0, 1]]), width=1000, height=1000,
                   R=np.eye(3), t=np.array([x, 0.0, 4.0])) for x in (-0.5, 0.5)]  # fmt: skip
    points = rng.normal(size=(40, 15, 3)) * 0.3
    pixels = np.stack([c.project(points) for c in cams]) + rng.normal(size=(2, 40, 15, 2))
    pixels[1, :4] += 80.0  # four frames of one view far off
    weights = np.ones((2, 40, 15))
    assert reprojection_error(cams, points, pixels, weights) > 20.0
    assert reprojection_error(cams, points, pixels, weights, statistic="median frame") < 2.0
    with pytest.raises(ValueError, match="statistic must be"):
        reprojection_error(cams, points, pixels, weights, statistic="mean")
