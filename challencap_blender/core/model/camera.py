"""Pinhole cameras: intrinsics from a field of view or Blender's lens/sensor, projection, and
the one conversion between the OpenCV camera frame and Blender's Z-up world.

Camera frame = OpenCV's: x right, y down, z forward (into the scene), metres. Pixels: (u, v),
u to the right, v down, OpenCV's convention (pixel centres at integer coordinates).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: Default horizontal field of view of the image's LONGER side when nothing is known about the
#: lens: 60 deg, i.e. f = 0.866 · max(width, height) px - a phone's or action camera's main
#: (non-ultrawide) lens; in a portrait video that is ~36 deg across the width.
DEFAULT_LONG_SIDE_FOV_DEG = 60.0


@dataclass(eq=False)
class Camera:
    """A calibrated pinhole camera. ``K`` (3, 3) px; ``R`` (3, 3), ``t`` (3,) map world to camera:
    ``x_cam = R · x_world + t`` (identity for the monocular case, where world = camera frame);
    ``dist`` OpenCV distortion coefficients (k1, k2, p1, p2[, k3]) or empty."""

    K: np.ndarray
    width: int
    height: int
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    name: str = ""

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=np.float64)
        self.R = np.asarray(self.R, dtype=np.float64)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.dist = np.asarray(self.dist, dtype=np.float64).ravel()
        if self.K.shape != (3, 3) or self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ValueError(f"K must be a 3x3 intrinsic matrix with positive focal lengths, got {self.K}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def has_distortion(self) -> bool:
        return bool(self.dist.size) and bool(np.any(self.dist != 0))

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> camera-frame points (..., 3)."""
        return points @ self.R.T + self.t

    def project(self, points_world: np.ndarray, distort: bool = False) -> np.ndarray:
        """Project world points (..., 3) to pixels (..., 2); ``distort`` applies ``dist``."""
        return project_points(self.world_to_camera(points_world), self.K, self.dist if distort else None)

    def undistort_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of the distorted image -> ideal pinhole pixels (..., 2)."""
        if not self.has_distortion:
            return np.asarray(pixels, dtype=np.float64)
        import cv2

        p = np.asarray(pixels, dtype=np.float64)
        out = cv2.undistortPoints(p.reshape(-1, 1, 2), self.K, self.dist, P=self.K)
        return out.reshape(p.shape)


def project_points(points_cam: np.ndarray, K: np.ndarray, dist: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame points (..., 3) -> pixels (..., 2). Points at or behind the camera plane are
    clamped to z = 1 mm so the result stays finite."""
    p = np.asarray(points_cam, dtype=np.float64)
    z = np.maximum(p[..., 2:3], 1e-3)
    xy = p[..., :2] / z
    if dist is not None and np.size(dist) and np.any(np.asarray(dist) != 0):
        xy = _distort_normalized(xy, np.asarray(dist, dtype=np.float64))
    return xy * K[[0, 1], [0, 1]] + K[[0, 1], [2, 2]]


def _distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    k1, k2, p1, p2 = (list(dist[:4]) + [0.0] * 4)[:4]
    k3 = dist[4] if dist.size > 4 else 0.0
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def intrinsics_from_fov(width: int, height: int, fov_deg: float | None = None) -> np.ndarray:
    """K (3, 3) for a ``width`` x ``height`` px image whose WIDTH spans ``fov_deg`` degrees
    horizontally; ``None`` uses DEFAULT_LONG_SIDE_FOV_DEG across the longer side. Square pixels,
    principal point at the image centre."""
    if fov_deg is None:
        f = 0.5 * max(width, height) / math.tan(math.radians(DEFAULT_LONG_SIDE_FOV_DEG) / 2)
    else:
        if not 1.0 <= fov_deg <= 179.0:
            raise ValueError(f"field of view must be between 1 and 179 degrees, got {fov_deg}")
        f = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


def intrinsics_from_lens(
    width: int, height: int, focal_mm: float, sensor_mm: float, sensor_fit: str = "AUTO"
) -> np.ndarray:
    """K (3, 3) from Blender's camera convention: lens ``focal_mm`` and sensor ``sensor_mm``;
    ``sensor_fit`` 'AUTO' (Blender's default: the sensor spans the longer image side),
    'HORIZONTAL' (spans the width) or 'VERTICAL' (spans the height)."""
    if focal_mm <= 0 or sensor_mm <= 0:
        raise ValueError(f"focal length and sensor width must be positive, got {focal_mm} mm, {sensor_mm} mm")
    span = {"AUTO": max(width, height), "HORIZONTAL": width, "VERTICAL": height}.get(sensor_fit.upper())
    if span is None:
        raise ValueError(f"sensor_fit must be AUTO, HORIZONTAL or VERTICAL, got {sensor_fit!r}")
    f = focal_mm / sensor_mm * span
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


def lens_from_intrinsics(K: np.ndarray, width: int, height: int, sensor_mm: float = 36.0) -> dict:
    """Blender camera settings reproducing K (3, 3) for a ``width`` x ``height`` image: lens (mm),
    sensor width (mm, sensor_fit AUTO), and shift_x / shift_y for an off-centre principal point
    (Blender shifts are in units of the longer image side; a positive shift moves the frame
    right / up, so the optical axis lands left of / below the image centre)."""
    span = max(width, height)
    return {
        "lens": float(K[0, 0]) / span * sensor_mm,
        "sensor_width": sensor_mm,
        "sensor_fit": "AUTO",
        "shift_x": (width / 2 - float(K[0, 2])) / span,
        "shift_y": (float(K[1, 2]) - height / 2) / span,
        "pixel_aspect_y_over_x": float(K[0, 0]) / float(K[1, 1]),
    }


#: OpenCV camera frame (x right, y down, z forward) -> Blender camera-object local frame
#: (x right, y up, looking down -z).
CV_TO_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0])


def camera_to_blender_world(points_cam: np.ndarray, camera_matrix_world: np.ndarray) -> np.ndarray:
    """The one conversion from the OpenCV camera frame to Blender's Z-up world: points (..., 3)
    in the camera frame -> world, given the Blender camera object's ``matrix_world`` (4, 4)."""
    m = np.asarray(camera_matrix_world, dtype=np.float64)
    local = np.asarray(points_cam, dtype=np.float64) @ CV_TO_BLENDER_CAMERA.T
    return local @ m[:3, :3].T + m[:3, 3]


def parse_intrinsics(text: str, width: int, height: int) -> np.ndarray:
    """'FX,FY,CX,CY' (pixels) -> K (3, 3); raises ValueError with the expected form."""
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--intrinsics must be FX,FY,CX,CY in pixels, got {text!r}") from None
    if fx <= 0 or fy <= 0:
        raise ValueError(f"--intrinsics focal lengths must be positive, got {text!r}")
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def load_qualisys_calibration(path: str | Path) -> dict[str, Camera]:
    """Cameras of a Qualisys ``.qca.txt`` calibration (the pose2sim demo's format), by serial.

    Qualisys stores intrinsics in 1/64 px and the camera-to-world pose in mm with its camera
    looking along -z; this returns OpenCV-convention cameras (world -> camera, metres), as
    pose2sim's own converter does (distortion scaled by 1/64 likewise)."""
    root = ET.parse(Path(path)).getroot()
    cams: dict[str, Camera] = {}
    flip = np.diag([1.0, -1.0, -1.0])  # rotate 180 deg about the camera x axis
    for tag in root.findall("cameras/camera"):
        fov = tag.find("fov_video").attrib
        intr = tag.find("intrinsic").attrib
        tr = tag.find("transform").attrib
        left, top = float(fov["left"]), float(fov["top"])
        width = int(float(fov["right"]) - left + 1)
        height = int(float(fov["bottom"]) - top + 1)
        K = np.array(
            [
                [float(intr["focalLengthU"]) / 64, 0, float(intr["centerPointU"]) / 64 - left],
                [0, float(intr["focalLengthV"]) / 64, float(intr["centerPointV"]) / 64 - top],
                [0, 0, 1.0],
            ]
        )
        dist = (
            np.array(
                [
                    float(intr["radialDistortion1"]),
                    float(intr["radialDistortion2"]),
                    float(intr["tangentalDistortion1"]),
                    float(intr["tangentalDistortion2"]),
                ]
            )
            / 64
        )
        # r11..r33 read row by row is already the world -> camera rotation (Qualisys stores the
        # camera-to-world matrix column by column)
        world_to_cam = np.array([[float(tr[f"r{i}{j}"]) for j in (1, 2, 3)] for i in (1, 2, 3)])
        position = np.array([float(tr["x"]), float(tr["y"]), float(tr["z"])]) / 1000.0
        R = flip @ world_to_cam
        t = -R @ position
        name = tag.attrib.get("serial", f"cam{len(cams) + 1:02d}")
        cams[name] = Camera(K=K, width=width, height=height, R=R, t=t, dist=dist, name=name)
    if not cams:
        raise ValueError(f"{path}: no cameras in this Qualisys calibration")
    return dict(sorted(cams.items()))
