import math

import numpy as np
import pytest

from challencap_blender.core.model.camera import (
    DEFAULT_LONG_SIDE_FOV_DEG,
    Camera,
    camera_to_blender_world,
    intrinsics_from_fov,
    intrinsics_from_lens,
    lens_from_intrinsics,
    parse_intrinsics,
    project_points,
)


def test_fov_gives_the_width_field_of_view():
    K = intrinsics_from_fov(1920, 1080, 90.0)
    assert K[0, 0] == pytest.approx(960.0) and K[1, 1] == pytest.approx(960.0)
    assert tuple(K[:2, 2]) == (960.0, 540.0)
    # default: DEFAULT_LONG_SIDE_FOV_DEG across the longer side, whatever the orientation
    for w, h in ((1920, 1080), (1080, 1920)):
        f = intrinsics_from_fov(w, h)[0, 0]
        assert math.degrees(2 * math.atan(max(w, h) / 2 / f)) == pytest.approx(DEFAULT_LONG_SIDE_FOV_DEG)
    with pytest.raises(ValueError, match="between"):
        intrinsics_from_fov(100, 100, 0.0)


def test_blender_lens_convention_round_trips():
    # 50 mm on a 36 mm sensor, landscape: the sensor spans the width
    K = intrinsics_from_lens(1920, 1080, 50.0, 36.0)
    assert K[0, 0] == pytest.approx(50 / 36 * 1920)
    # portrait: Blender's AUTO fit puts the sensor on the longer (vertical) side
    Kp = intrinsics_from_lens(1080, 1920, 50.0, 36.0)
    assert Kp[0, 0] == pytest.approx(50 / 36 * 1920)
    assert intrinsics_from_lens(1080, 1920, 50.0, 36.0, "HORIZONTAL")[0, 0] == pytest.approx(50 / 36 * 1080)
    lens = lens_from_intrinsics(Kp, 1080, 1920, sensor_mm=36.0)
    assert lens["lens"] == pytest.approx(50.0) and lens["shift_x"] == 0 and lens["shift_y"] == 0
    with pytest.raises(ValueError, match="positive"):
        intrinsics_from_lens(100, 100, -1, 36)


def test_projection_and_distortion():
    K = np.array([[1000.0, 0, 500], [0, 1000.0, 400], [0, 0, 1]])
    pts = np.array([[0.0, 0, 2], [0.2, -0.1, 2]])
    np.testing.assert_allclose(project_points(pts, K), [[500, 400], [600, 350]])
    cam = Camera(K=K, width=1000, height=800, dist=np.array([0.1, -0.05, 0.001, 0.002]))
    distorted = cam.project(pts, distort=True)
    np.testing.assert_allclose(cam.undistort_pixels(distorted), project_points(pts, K), atol=1e-4)


def test_parse_intrinsics_errors():
    np.testing.assert_allclose(
        parse_intrinsics("1000,1001,500,400", 1000, 800)[[0, 1, 0, 1], [0, 1, 2, 2]], [1000, 1001, 500, 400]
    )
    with pytest.raises(ValueError, match="FX,FY,CX,CY"):
        parse_intrinsics("1000,500", 1000, 800)


def test_camera_frame_to_blender_world_is_the_one_conversion():
    # a Blender camera at the origin with identity rotation looks down -Z with +Y up
    world = camera_to_blender_world(np.array([[0.0, 0, 5], [1, 0, 5], [0, 1, 5]]), np.eye(4))
    np.testing.assert_allclose(world, [[0, 0, -5], [1, 0, -5], [0, -1, -5]])


def test_demo_calibration_reads_four_cameras_looking_at_the_subject():
    from challencap_blender.core.pipeline.demo import demo_clip

    video, cam = demo_clip()
    assert video.is_file() and cam.name == "cam01"
    assert cam.K[0, 0] == pytest.approx(1681.24, abs=0.1)
    from challencap_blender.core.model.camera import load_qualisys_calibration

    cams = load_qualisys_calibration(video.parent.parent / "calibration" / "Calib.qca.txt")
    assert list(cams) == ["cam01", "cam02", "cam03", "cam04"]
    for c in cams.values():
        centre = c.world_to_camera(np.array([0.0, 0, 1.0]))  # 1 m above the capture volume's origin
        assert centre[2] > 1.0  # in front of every camera
        u, v = c.project(np.array([0.0, 0, 1.0]))
        assert 0 < u < c.width and 0 < v < c.height
        np.testing.assert_allclose(c.R @ c.R.T, np.eye(3), atol=1e-6)
