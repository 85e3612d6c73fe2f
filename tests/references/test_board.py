"""Calibrating from a checkerboard: synthetic cameras with known intrinsics and poses recovered
from rendered board images; the real demo's board photos give the intrinsics Qualisys measured;
clear errors when the board is not seen."""

import numpy as np
import pytest

from challencap_blender.core.model.camera import Camera
from challencap_blender.core.pipeline.demo import demo_clip
from challencap_blender.references.board import (
    Board,
    calibrate_intrinsics,
    calibrate_with_board,
    parse_board,
    read_images,
)
from challencap_blender.references.calibration import load_calibration

BOARD = Board(6, 9, 0.04)
W, H = 1280, 960


def _board_image(board, px=40, margin=2):
    """The printed board: white margin, black/white squares (px per square)."""
    cols, rows = board.columns + 1, board.rows + 1
    img = np.full(((rows + 2 * margin) * px, (cols + 2 * margin) * px), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                y, x = (r + margin) * px, (c + margin) * px
                img[y : y + px, x : x + px] = 0
    return img, px, margin


def _render(cam: Camera, board: Board):
    """A grey image of the board (its first inner corner at the world origin, on z = 0) seen by ``cam``."""
    import cv2

    img, px, margin = _board_image(board)
    # board-image pixel (u, v) -> board plane metres: the first inner corner is at (margin+1)*px
    S = np.array([[board.square_m / px, 0, -(margin + 1) * board.square_m],
                  [0, board.square_m / px, -(margin + 1) * board.square_m], [0, 0, 1]])  # fmt: skip
    H_ = cam.K @ np.column_stack([cam.R[:, 0], cam.R[:, 1], cam.t]) @ S
    out = cv2.warpPerspective(img, H_, (cam.width, cam.height), flags=cv2.INTER_AREA, borderValue=128)
    return cv2.GaussianBlur(out, (3, 3), 0.6)


def _camera(rng, K, distance=1.0, spread=0.4, roll=0.0):
    """A camera looking at the board's printed side (from -z: OpenCV's board z points away from
    the camera) at its centre from ``distance`` m, tilted at random."""
    import cv2

    centre = np.array([BOARD.columns - 1, BOARD.rows - 1, 0]) * BOARD.square_m / 2
    rvec = rng.uniform(-spread, spread, 3) + [0.0, 0.0, roll]
    R = cv2.Rodrigues(rvec)[0]
    t = np.array([0, 0, distance]) - R @ centre
    return Camera(K=K, width=W, height=H, R=R, t=t)


def test_board_views_recover_known_intrinsics_and_poses(rng):
    K1 = np.array([[1100.0, 0, 650], [0, 1100.0, 470], [0, 0, 1]])
    K2 = np.array([[900.0, 0, 630], [0, 900.0, 490], [0, 0, 1]])
    intrinsic = {n: [_render(_camera(rng, K), BOARD) for _ in range(8)] for n, K in (("a", K1), ("b", K2))}
    truth = {"a": _camera(rng, K1, 1.2, 0.3), "b": _camera(rng, K2, 1.0, 0.3, roll=np.pi)}  # b upside down
    extrinsic = {n: _render(c, BOARD) for n, c in truth.items()}
    cams, error = calibrate_with_board(intrinsic, extrinsic, BOARD)
    assert error < 0.5, error
    for name, cam in truth.items():
        assert abs(cams[name].fx / cam.fx - 1) < 0.01, (cams[name].K, cam.K)
        centre = -cam.R.T @ cam.t
        assert np.linalg.norm(-cams[name].R.T @ cams[name].t - centre) < 0.01  # the camera's position, metres
        angle = np.degrees(np.arccos(np.clip((np.trace(cams[name].R.T @ cam.R) - 1) / 2, -1, 1)))
        assert angle < 0.5, angle


@pytest.mark.slow
def test_the_real_demo_board_photos_give_qualisys_intrinsics():
    """pose2sim's demo ships each camera's photos of its 4x7, 60 mm board: the focal lengths
    come within 1.5 % of the Qualisys calibration's."""
    root = demo_clip()[0].parent.parent / "calibration"
    qualisys = load_calibration(root / "Calib.qca.txt")
    for name, cam in qualisys.items():
        K, _, rms, used = calibrate_intrinsics(read_images(root / "intrinsics" / f"int_{name}_img"),
                                               parse_board("4x7@60"), name)  # fmt: skip
        assert used >= 5 and rms < 1.5, (name, used, rms)
        assert abs(K[0, 0] / cam.fx - 1) < 0.015, (name, K[0, 0], cam.fx)


def test_board_calibration_failures_say_why(rng):
    blank = [np.full((H, W), 200, np.uint8)] * 4
    with pytest.raises(ValueError, match="shows the whole 6x9 board in 0 of 4 images"):
        calibrate_intrinsics(blank, BOARD, "phone2")
    K = np.array([[1000.0, 0, 640], [0, 1000.0, 480], [0, 0, 1]])
    views = [_render(_camera(rng, K), BOARD) for _ in range(4)]
    with pytest.raises(ValueError, match="no image of the board on the floor from a"):
        calibrate_with_board({"a": views}, {}, BOARD)
    with pytest.raises(ValueError, match="does not show the whole board"):
        calibrate_with_board({"a": views}, {"a": blank[0]}, BOARD)
    for bad in ("4x7", "1x7@60", "axb@60", "4x7@-1"):
        with pytest.raises(ValueError, match="--board"):
            parse_board(bad)
