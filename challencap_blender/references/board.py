"""Calibrating a session's cameras from a checkerboard filmed by each of them (OpenCV):
intrinsics (K and distortion) from several views of the board per camera, extrinsics from one
image per camera of the board lying still where every camera sees it (the board's plane is
the world: its first inner corner the origin, x along its columns, y along its rows, z = x × y).

Boards are given by their inner corners (``columns`` x ``rows``, as OpenCV and pose2sim count
them) and the square's side in metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.model.camera import Camera

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v")
#: views of the board a camera's intrinsics need
MIN_BOARD_VIEWS = 3
#: the reprojection error (px) over which a board calibration is refused
MAX_BOARD_ERROR_PX = 2.0


@dataclass(frozen=True)
class Board:
    """A checkerboard: ``columns`` x ``rows`` inner corners, squares ``square_m`` metres."""

    columns: int
    rows: int
    square_m: float

    def points(self) -> np.ndarray:
        """(columns * rows, 3) float32 the inner corners on the board's plane, metres, OpenCV's order."""
        grid = np.zeros((self.columns * self.rows, 3), np.float32)
        grid[:, :2] = np.mgrid[0 : self.columns, 0 : self.rows].T.reshape(-1, 2) * self.square_m
        return grid


def parse_board(text: str) -> Board:
    """'COLSxROWS@SQUARE_MM' (inner corners; e.g. '4x7@60') -> Board; ValueError otherwise."""
    try:
        size, square = text.lower().split("@")
        columns, rows = (int(v) for v in size.split("x"))
        board = Board(columns, rows, float(square) / 1000.0)
    except ValueError:
        raise ValueError(f"--board is COLSxROWS@SQUARE_MM (inner corners, e.g. 4x7@60), got {text!r}") from None
    if min(columns, rows) < 2 or board.square_m <= 0:
        raise ValueError(f"--board needs at least 2x2 inner corners and a positive square, got {text!r}")
    return board


def read_images(path: str | Path, every_seconds: float = 1.0) -> list[np.ndarray]:
    """Grey images (H, W) uint8 of a folder of images (sorted by name), one image file, or a
    video (a frame every ``every_seconds``)."""
    import cv2

    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        return [img for img in (cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in files) if img is not None]
    if path.suffix.lower() in IMAGE_SUFFIXES:
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        return [] if img is None else [img]
    if path.suffix.lower() in VIDEO_SUFFIXES:
        cap = cv2.VideoCapture(str(path))
        step = max(1, int(round(every_seconds * (cap.get(cv2.CAP_PROP_FPS) or 30.0))))
        out, k = [], 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if k % step == 0:
                out.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
            k += 1
        cap.release()
        return out
    raise ValueError(f"{path}: not a folder of images, an image or a video")


def find_corners(image: np.ndarray, board: Board) -> np.ndarray | None:
    """(N, 2) float32 the board's inner corners in a grey image, refined to sub-pixel; None if
    the whole board is not found."""
    import cv2

    found, corners = cv2.findChessboardCorners(image, (board.columns, board.rows))
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    corners = cv2.cornerSubPix(image, corners, (11, 11), (-1, -1), criteria).reshape(-1, 2)
    return corners  # (OpenCV orders a board of odd x even squares from the same end in every view)


def calibrate_intrinsics(images: list[np.ndarray], board: Board, name: str = "camera"):
    """(K (3, 3), dist (5,), RMS reprojection error px, views used) from grey images of the
    board; ValueError when fewer than MIN_BOARD_VIEWS show it whole."""
    import cv2

    if not images:
        raise ValueError(f"calibration failed: no board images for {name}")
    found = [c for c in (find_corners(img, board) for img in images) if c is not None]
    if len(found) < MIN_BOARD_VIEWS:
        raise ValueError(f"calibration failed: {name} shows the whole {board.columns}x{board.rows} board in "
                         f"{len(found)} of {len(images)} images (need {MIN_BOARD_VIEWS})")  # fmt: skip
    h, w = images[0].shape[:2]
    rms, K, dist, _, _ = cv2.calibrateCamera([board.points()] * len(found), found, (w, h), None, None)
    return K, dist.ravel(), float(rms), len(found)


def calibrate_with_board(intrinsic_images: dict[str, list[np.ndarray]], extrinsic_images: dict[str, np.ndarray],
                         board: Board) -> tuple[dict[str, Camera], float]:  # fmt: skip
    """Cameras (world = the board lying where ``extrinsic_images`` show it, one image per
    camera, all of the same moment) and the RMS reprojection error (px) over every board view.
    ValueError naming the camera, and the error where it is over MAX_BOARD_ERROR_PX."""
    import cv2

    cams, squares, count = {}, 0.0, 0
    for name, images in intrinsic_images.items():
        K, dist, rms, used = calibrate_intrinsics(images, board, name)
        if name not in extrinsic_images:
            raise ValueError(f"calibration failed: no image of the board on the floor from {name}")
        corners = find_corners(extrinsic_images[name], board)
        if corners is None:
            raise ValueError(f"calibration failed: {name}'s extrinsics image does not show the whole board")
        ok, rvec, tvec = cv2.solvePnP(board.points(), corners, K, dist)
        if not ok:
            raise ValueError(f"calibration failed: the board's pose in {name} cannot be solved")
        R = cv2.Rodrigues(rvec)[0]
        seen = cv2.projectPoints(board.points(), rvec, tvec, K, dist)[0].reshape(-1, 2)
        pnp = float(np.sqrt(((seen - corners) ** 2).sum(1).mean()))
        squares += rms**2 * used + pnp**2
        count += used + 1
        h, w = extrinsic_images[name].shape[:2]
        cams[name] = Camera(K=K, width=w, height=h, R=R, t=tvec.ravel(), dist=dist, name=name)
    error = float(np.sqrt(squares / max(count, 1)))
    if error > MAX_BOARD_ERROR_PX:
        raise ValueError(f"calibration failed: reprojection error {error:.2f} px (over {MAX_BOARD_ERROR_PX} px)")
    return cams, error
